"""Closed-loop checks of the paper's mission in lockstep (vessel + controller, manual clock)."""
import json
from pathlib import Path

import numpy as np
import pytest

from autopilot.configio import ConfigError
from hil.cli import main as hil_main
from hil.lockstep import run_lockstep
from hil.metrics import score
from hil.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[2]
PRED = ROOT / "configs/scenarios/paper_prediction.yaml"
# The paper's method as the default preset ran it before the planned track (docs/results.md,
# "today's polyline default"); the planned default is checked in tests/hil/test_track_metrics.py
POLYLINE = [("controller.guidance.track", "polyline"), ("controller.guidance.weight_future", 0.1),
            ("controller.guidance.sideslip_filter_s", 30.0), ("controller.heading.kp_per_s2", 0.005),
            ("controller.heading.kd_per_s", 0.1414), ("controller.heading.reference_rudder_deg", 0.0)]


@pytest.fixture(scope="module")
def default_run():
    res = run_lockstep(load_scenario(PRED, POLYLINE))
    return res, score(res)


def test_polyline_default_meets_the_targets_on_the_paper_mission(default_run):
    _, m = default_run
    assert m["waypoints_reached"] == m["waypoints_total"] == 5
    assert m["max_overshoot_m"] <= 30.0
    assert m["xte_rms_m"] is not None and m["xte_rms_m"] <= 10.0
    assert m["straight_legs_scored"] >= 3
    assert m["rudder_saturated_fraction"] == 0.0


def test_prediction_n40_is_no_worse_than_n0_under_the_same_switching(default_run):
    _, m40 = default_run
    m0 = score(run_lockstep(load_scenario(PRED, POLYLINE + [("controller.guidance.prediction_steps", 0)])))
    assert m0["prediction_steps"] == 0
    assert m40["max_overshoot_m"] <= m0["max_overshoot_m"]


def test_rudder_never_beyond_its_limits_even_with_the_saturating_paper_gains():
    res = run_lockstep(load_scenario(PRED, [("controller.preset", "paper"), ("duration_s", 1500.0)]))
    tr = res.track
    assert np.abs(tr["rudder_deg"]).max() <= 35.0 + 1e-9
    assert np.abs(tr["rudder_cmd_deg"]).max() <= 35.0 + 1e-9
    assert np.abs(np.diff(tr["rudder_deg"])).max() <= 5.0 * 0.1 + 1e-9
    # the printed gains keep the rudder hard over much of the time (docs/results.md, Experiment 1)
    assert np.mean(np.abs(tr["rudder_deg"]) >= 34.9) > 0.2


def test_observer_tracks_the_true_disturbance_with_the_default_preset(default_run):
    res, m = default_run
    f = res.track["f_rad_s2"]
    assert m["teef"] < 0.2 * np.mean(np.abs(f))      # error well below the signal
    assert m["teer"] < 0.01                          # deg/s


def test_run_command_writes_metrics_track_and_report(tmp_path):
    out = tmp_path / "run"
    rc = hil_main(["run", str(PRED), "--lockstep", "--out", str(out), "--set", "duration_s=300"])
    assert rc == 0
    metrics = json.loads((out / "metrics.json").read_text())
    for key in ("max_overshoot_m", "overshoot_per_turn", "xte_rms_m", "xte_max_m",
                "rudder_saturated_fraction", "teef", "teer", "rudder_rms_deg",
                "waypoints_reached", "waypoints_total", "sim_time_s", "wall_time_s"):
        assert key in metrics
    assert metrics["sim_time_s"] == pytest.approx(300.0, abs=0.2)
    header = (out / "track.csv").read_text().splitlines()[0].split(",")
    assert {"psi_d_deg", "r_hat_deg_s", "f_rad_s2", "f_hat_rad_s2", "rudder_cmd_deg"} <= set(header)
    assert (out / "report.png").stat().st_size > 10_000


def test_unknown_scenario_key_is_an_error_naming_file_and_key(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(PRED.read_text() + "\nwind_speed: 3\n")
    with pytest.raises(ConfigError, match=r"bad.yaml.*wind_speed"):
        load_scenario(bad)
    assert hil_main(["run", str(bad), "--lockstep", "--out", str(tmp_path / "x")]) == 2


def test_compare_prints_one_table_and_writes_a_combined_plot(tmp_path, capsys):
    rc = hil_main(["compare", str(PRED), "--set", "duration_s=400", "--out", str(tmp_path),
                   "--variant", "n40", "--variant", "n0:controller.guidance.prediction_steps=0"])
    assert rc == 0
    lines = [ln for ln in capsys.readouterr().out.splitlines() if ln.strip()]
    assert lines[0].split()[:2] == ["variant", "max_overshoot_m"]
    assert [ln.split()[0] for ln in lines[1:3]] == ["n40", "n0"]
    data = json.loads((tmp_path / "compare.json").read_text())
    assert data["n40"]["prediction_steps"] == 40 and data["n0"]["prediction_steps"] == 0
    assert (tmp_path / "compare.png").stat().st_size > 10_000


def test_the_end_of_run_conversions_give_the_per_sample_numbers():
    """run_lockstep collects radians and r_dot and converts the columns once with numpy: the
    conversions must equal math.degrees, wrap_pi and true_disturbance sample by sample."""
    import math

    from autopilot.units import wrap_pi
    from hil.track import true_disturbance

    rng = np.random.default_rng(8)
    x = np.concatenate([rng.normal(0.0, 3.0, 20000), rng.normal(0.0, 300.0, 20000),
                        [0.0, -0.0, math.pi, -math.pi, 2 * math.pi, -3 * math.pi, 1e-300, 1e6]])
    assert np.degrees(x).tolist() == [math.degrees(v) for v in x.tolist()]
    wrapped = np.degrees((x + math.pi) % (2.0 * math.pi) - math.pi)
    assert wrapped.tolist() == [math.degrees(wrap_pi(v)) for v in x.tolist()]
    ra, r, d = rng.normal(0, 1e-3, 5000), rng.normal(0, 1e-2, 5000), rng.normal(0, 0.3, 5000)
    f = true_disturbance(ra, r, d, gain_per_s=0.048, time_constant_s=92.3)
    assert f.tolist() == [true_disturbance(a, b, c, gain_per_s=0.048, time_constant_s=92.3)
                          for a, b, c in zip(ra.tolist(), r.tolist(), d.tolist())]
