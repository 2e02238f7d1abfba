"""Manoeuvre indices against the reproduction targets of mmg.md 4.1 and the issue's Yupeng targets."""
from __future__ import annotations

from pathlib import Path

import pytest

from sim_bridge.maneuvers import turning_circle, zigzag
from sim_bridge.vessel import load_vessel

ROOT = Path(__file__).resolve().parents[2]
KVLCC2 = ROOT / "configs" / "vessels" / "kvlcc2.yaml"
YUPENG = ROOT / "configs" / "vessels" / "yupeng.yaml"


@pytest.fixture(scope="module")
def kvlcc2():
    return load_vessel(KVLCC2)


@pytest.fixture(scope="module")
def yupeng():
    return load_vessel(YUPENG)


def conformity(sim: float, real: float) -> float:
    """Paper Eq. 4: 1 - |sim - real| / real."""
    return 1.0 - abs(sim - real) / real


def test_kvlcc2_turning_starboard(kvlcc2):
    res = turning_circle(kvlcc2, 35.0, "starboard", dt_s=0.02)
    assert res.advance_over_L == pytest.approx(3.08, abs=0.1)
    assert res.tactical_diameter_over_L == pytest.approx(3.12, abs=0.1)
    # mmg.md 4.1 reproduction values (tighter, equation-for-equation check)
    assert res.advance_over_L == pytest.approx(3.08, abs=0.02)
    assert res.transfer_over_L == pytest.approx(1.33, abs=0.02)
    assert res.tactical_diameter_over_L == pytest.approx(3.12, abs=0.02)
    assert res.steady_radius_over_L == pytest.approx(1.16, abs=0.03)
    assert res.speed_ratio == pytest.approx(0.38, abs=0.01)
    assert res.steady_drift_deg == pytest.approx(19.0, abs=0.5)


def test_kvlcc2_turning_port(kvlcc2):
    res = turning_circle(kvlcc2, 35.0, "port", dt_s=0.02)
    assert res.advance_over_L == pytest.approx(3.09, abs=0.02)
    assert res.tactical_diameter_over_L == pytest.approx(3.10, abs=0.02)


@pytest.mark.parametrize("angle, side, expected", [
    (10.0, "starboard", (4.9, 13.6, 9.4)),
    (10.0, "port", (7.0, 8.8, 14.2)),
    (20.0, "starboard", (10.5, 15.7, 11.0)),
])
def test_kvlcc2_zigzag(kvlcc2, angle, side, expected):
    res = zigzag(kvlcc2, angle, side, dt_s=0.02, executions=3)
    assert res.first_overshoot_deg == pytest.approx(expected[0], abs=0.3)
    assert res.second_overshoot_deg == pytest.approx(expected[1], abs=0.3)
    assert res.third_overshoot_deg == pytest.approx(expected[2], abs=0.3)


def test_kvlcc2_zigzag_issue_tolerance(kvlcc2):
    """Issue 2, section 4: 10/10 starboard first within 1 deg of 4.9 / 13.6 deg."""
    res = zigzag(kvlcc2, 10.0, "starboard", dt_s=0.02, executions=2)
    assert abs(res.first_overshoot_deg - 4.9) < 1.0
    assert abs(res.second_overshoot_deg - 13.6) < 1.0
    assert res.first_extreme_t_s * 1.179 / 7.0 == pytest.approx(2.92, abs=0.05)


def test_kvlcc2_coarse_step_agrees(kvlcc2):
    """dt U/L = 0.017 (mmg.md 8.1) stays within 0.01 L of the fine-step advance."""
    res = turning_circle(kvlcc2, 35.0, "starboard", dt_s=0.1, heading_change_deg=200.0)
    assert res.advance_over_L == pytest.approx(3.08, abs=0.01)


@pytest.mark.parametrize("dt_s", [0.1, 0.25])
def test_yupeng_zigzag_conformity(yupeng, dt_s):
    """Issue 2: 10/10 overshoot conformity (paper Eq. 4) >= 90 % against 4.3 / 8.9 deg."""
    res = zigzag(yupeng, 10.0, "starboard", dt_s=dt_s, executions=2)
    assert conformity(res.first_overshoot_deg, 4.3) >= 0.90
    assert conformity(res.second_overshoot_deg, 8.9) >= 0.90
    assert res.first_overshoot_deg == pytest.approx(4.59, abs=0.05)   # docs/vessels.md value


def test_yupeng_tactical_diameter_in_band(yupeng):
    res = turning_circle(yupeng, 35.0, "starboard", dt_s=0.25, heading_change_deg=360.0)
    assert 2.5 < res.tactical_diameter_over_L < 4.5
    assert res.tactical_diameter_over_L == pytest.approx(4.05, abs=0.05)
    assert res.advance_over_L < 4.5                                      # IMO MSC.137(76)


def test_yupeng_port_starboard_symmetry(yupeng):
    """Yupeng uses the symmetric exp wake and one gamma_R: mirror-image turns in calm water."""
    stbd = turning_circle(yupeng, 35.0, "starboard", dt_s=0.5, heading_change_deg=200.0)
    port = turning_circle(yupeng, 35.0, "port", dt_s=0.5, heading_change_deg=200.0)
    assert stbd.tactical_diameter_over_L == pytest.approx(port.tactical_diameter_over_L, abs=1e-9)
    assert stbd.transfer_over_L == pytest.approx(port.transfer_over_L, abs=1e-9)
