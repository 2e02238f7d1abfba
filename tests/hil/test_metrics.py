"""Scoring against hand-made tracks with known answers."""
import numpy as np
import pytest

from autopilot.control.path_controller import controller_config
from hil.track import TRACK_COLUMNS, RunResult
from hil.metrics import score
from hil.scenario import Scenario


def synthetic(y_e, active, north, east, f=None, f_hat=None):
    n = len(y_e)
    tr = {c: np.zeros(n) for c in TRACK_COLUMNS}
    tr["t_s"] = np.arange(n) * 1.0
    tr["y_e_m"] = np.asarray(y_e, float)
    tr["active_index"] = np.asarray(active, float)
    tr["north_m"], tr["east_m"] = np.asarray(north, float), np.asarray(east, float)
    tr["sog_mps"] = np.full(n, 5.0)
    if f is not None:
        tr["f_rad_s2"], tr["f_hat_rad_s2"] = np.asarray(f, float), np.asarray(f_hat, float)
    sc = Scenario(name="synthetic", vessel="x.yaml",
                  waypoints=((0.0, 0.0), (1000.0, 0.0), (1000.0, 5000.0)))
    cfg = controller_config({"guidance": {"track": "polyline", "prediction_steps": 0,
                                          "acceptance_radius_m": 100.0}})
    return score(RunResult(sc, cfg, tr, 1.0, 2, True, 100.0, 0.0))


def test_overshoot_is_the_excursion_outside_a_starboard_turn():
    # starboard turn at (1000, 0) onto an eastward leg: outside = left of the leg = y_e < 0
    y_e = [0.0] * 10 + [300.0, 100.0, 0.0, -12.5, -4.0, 0.0, 3.0]
    active = [1] * 10 + [2] * 7
    m = synthetic(y_e, active, [500.0] * 17, [0.0] * 17)
    assert m["max_overshoot_m"] == pytest.approx(12.5)
    assert m["overshoot_per_turn"] == [{"waypoint": 1, "overshoot_m": 12.5}]


def test_no_crossing_means_no_overshoot():
    y_e = [0.0] * 5 + [300.0, 100.0, 10.0, 1.0]
    m = synthetic(y_e, [1] * 5 + [2] * 4, [500.0] * 9, [0.0] * 9)
    assert m["max_overshoot_m"] == 0.0


def test_straight_rms_after_acquisition_and_teef():
    # last leg: acquired at sample 2 (|y_e| < 20), then +-3 m: rms 3
    y_e = [300.0, 50.0] + [3.0, -3.0] * 200
    n = len(y_e)
    f = np.full(n, 1e-4)
    m = synthetic(y_e, [2] * n, [1000.0] * n, np.linspace(0, 4000, n), f=f, f_hat=f + 2e-5)
    assert m["xte_rms_m"] == pytest.approx(3.0)
    assert m["xte_max_m"] == pytest.approx(3.0)
    assert m["teef"] == pytest.approx(2e-5)
