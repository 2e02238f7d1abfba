"""Vessel files: strict loading, servo section shape, self-propulsion closed form."""
from __future__ import annotations

import math
from pathlib import Path

import pytest
import yaml

from autopilot.configio import ConfigError, load_dataclass
from autopilot.types import ServoLimits
from sim_bridge.vessel import load_vessel, self_propulsion_rps, with_changes

ROOT = Path(__file__).resolve().parents[2]
VESSELS = ROOT / "configs" / "vessels"


def test_unknown_key_names_file_and_key(tmp_path):
    data = yaml.safe_load((VESSELS / "kvlcc2.yaml").read_text())
    data["hull"]["n_rr_typo"] = 0.1
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError) as err:
        load_vessel(path)
    msg = str(err.value)
    assert str(path) in msg
    assert "hull.n_rr_typo" in msg
    assert "unknown key" in msg


def test_unknown_top_level_section(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("name: x\nhul: {}\n")
    with pytest.raises(ConfigError, match=r"bad\.yaml.*hul: unknown key"):
        load_vessel(path)


@pytest.mark.parametrize("name, angle_deg, rate_deg_s", [("kvlcc2", 35.0, 15.68), ("yupeng", 35.0, 5.0)])
def test_servo_section_loads_alone(name, angle_deg, rate_deg_s):
    lim = load_dataclass(ServoLimits, VESSELS / f"{name}.yaml", "servo")
    assert lim.angle_max_deg == pytest.approx(angle_deg, abs=1e-12)
    assert lim.rate_max_deg_s == pytest.approx(rate_deg_s, abs=1e-12)
    assert load_vessel(VESSELS / f"{name}.yaml").servo == lim


def test_kvlcc2_self_propulsion_rps():
    """docs/vessels.md, KVLCC2: n_P = 11.852 rps at 1.179 m/s (self-propulsion)."""
    assert load_vessel(VESSELS / "kvlcc2.yaml").propeller_rps == pytest.approx(11.852, abs=0.002)


def test_self_propulsion_balances_resistance():
    p = load_vessel(VESSELS / "kvlcc2.yaml")
    u = 1.5
    n = self_propulsion_rps(p, u)
    pp, pr = p.propeller, p.principal
    j = u * (1 - pp.w_p0) / (n * pp.diameter_m)
    thrust = pr.rho_kg_m3 * n ** 2 * pp.diameter_m ** 4 * (pp.k_0 + pp.k_1 * j + pp.k_2 * j * j)
    resistance = 0.5 * pr.rho_kg_m3 * pr.length_m * pr.draft_m * u * u * p.hull.r_0
    assert (1 - pp.t_p) * thrust == pytest.approx(resistance, rel=1e-9)


def test_configured_revolutions_override():
    p = load_vessel(VESSELS / "kvlcc2.yaml")
    q = with_changes(p, propeller={"revolutions_rps": 17.95})
    assert q.propeller_rps == pytest.approx(17.95, abs=1e-12)
    assert math.isclose(p.mass_kg, 1025.0 * 3.27)


def test_range_check_names_key(tmp_path):
    path = tmp_path / "neg.yaml"
    path.write_text("principal: {length_m: -1.0}\n")
    with pytest.raises(ConfigError, match="length_m"):
        load_vessel(path)
