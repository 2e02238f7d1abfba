"""hil.sitl.merge: telemetry onto a hand-made truth with known answers."""
import math

import numpy as np
import pytest

from autopilot.control.path_controller import controller_config
from hil.scenario import Scenario
from hil.sitl.errors import SitlError
from hil.sitl.merge import cross_track_m, merge_track, rate_limited_rows, read_truth
from hil.sitl.telemetry import Telemetry
from hil.track import TRACK_COLUMNS, true_disturbance

SC = Scenario(name="two legs", vessel="x.yaml", waypoints=((0.0, 0.0), (1000.0, 0.0), (1000.0, 1000.0)))
CFG = controller_config({})


def truth(n: int = 101, north: float = 1010.0) -> dict[str, np.ndarray]:
    """n rows 0.1 s apart: the ship at (north, 10 m east), yaw rate and rudder ramps."""
    t = np.arange(n) * 0.1
    return {"t_s": t, "north_m": np.full(n, north), "east_m": np.full(n, 10.0), "psi_rad": np.full(n, 0.5),
            "u_mps": np.full(n, 7.0), "v_mps": np.zeros(n), "r_rad_s": 1e-3 * t, "rudder_rad": 0.01 * t,
            "rudder_cmd_rad": np.zeros(n), "sog_mps": np.full(n, 7.0), "cog_rad": np.full(n, 0.5),
            "yaw_accel_rad_s2": np.full(n, 1e-3)}


def telemetry() -> Telemetry:
    tel = Telemetry()
    tel.nvf = {0.0: {"psi_d_deg": 179.0, "r_hat_dps": 0.0, "f_hat_dps2": 0.0},
               10.0: {"psi_d_deg": -179.0, "r_hat_dps": 1.0, "f_hat_dps2": 2.0}}
    tel.current = [(0.0, 2), (5.0, 3)]                      # leg 1, then leg 2 from t = 5 s
    tel.xtrack = [(0.0, 2.0, 2), (4.0, 6.0, 2)]             # leg 1 only
    return tel


def test_controller_values_are_interpolated_across_the_wrap():
    track, _ = merge_track(truth(), telemetry(), SC, CFG)
    assert set(track) == set(TRACK_COLUMNS)
    t = track["t_s"]
    # psi_d 179 -> -179 deg over 10 s goes through 180, not through 0
    assert abs(track["psi_d_deg"][np.isclose(t, 5.0)][0]) == pytest.approx(180.0)
    assert track["psi_d_deg"][np.isclose(t, 2.5)][0] == pytest.approx(179.5)
    assert track["psi_d_deg"][np.isclose(t, 7.5)][0] == pytest.approx(-179.5)
    assert track["r_hat_deg_s"][np.isclose(t, 2.5)][0] == pytest.approx(0.25)
    assert track["f_hat_rad_s2"][np.isclose(t, 5.0)][0] == pytest.approx(math.radians(1.0))


def test_active_leg_and_cross_track_per_leg():
    track, _ = merge_track(truth(), telemetry(), SC, CFG)
    t, active, y_e = track["t_s"], track["active_index"], track["y_e_m"]
    assert set(active[t < 5.0 - 1e-9]) == {1.0} and set(active[t >= 5.0 - 1e-9]) == {2.0}
    assert y_e[np.isclose(t, 2.0)][0] == pytest.approx(4.0)               # between leg 1's samples
    assert y_e[np.isclose(t, 4.5)][0] == pytest.approx(6.0)               # held after its last
    # leg 2 (eastward) has no sample: the ship's true distance, 10 m on its left = -10 m
    assert np.all(y_e[t >= 5.0 - 1e-9] == pytest.approx(-10.0))
    assert cross_track_m(np.array([1010.0]), np.array([10.0]), (1000.0, 0.0), (1000.0, 1000.0))[0] == -10.0


def test_after_the_mission_y_e_is_the_true_distance_from_the_last_leg():
    tel = telemetry()
    tel.xtrack.append((6.0, 99.0, 3))                       # a leg-2 sample, then the mission completes
    tel.complete_t_s = 7.0
    track, _ = merge_track(truth(), tel, SC, CFG)
    t, y_e = track["t_s"], track["y_e_m"]
    assert y_e[np.isclose(t, 6.5)][0] == pytest.approx(99.0)
    assert np.all(y_e[t > 7.0 + 1e-9] == pytest.approx(-10.0))


def test_true_f_and_truth_columns():
    tr = truth()
    track, _ = merge_track(tr, telemetry(), SC, CFG)
    h = CFG.heading
    f = true_disturbance(tr["yaw_accel_rad_s2"], tr["r_rad_s"], tr["rudder_rad"],
                         gain_per_s=h.nomoto_gain_per_s, time_constant_s=h.nomoto_time_constant_s)
    assert np.array_equal(track["f_rad_s2"], f)
    assert np.allclose(track["rudder_deg"], np.degrees(tr["rudder_rad"]))
    assert np.allclose(track["heading_deg"], math.degrees(0.5))


def test_rate_limited_rows_closed_form():
    # 5 deg/s limit; the command steps 0 -> 0.5 deg in 0.1 s (at the limit), holds, then 0.1 deg in 0.1 s
    t = np.arange(8) * 0.1
    cmd = np.array([0.0, 0.5, 0.5, 0.5, 0.6, 0.6, 35.0, 35.0])
    rows = rate_limited_rows(t, cmd, rate_max_deg_s=5.0, angle_max_deg=35.0)
    # row 1 (0.5 deg in 0.1 s), rows 5-6 (34.4 deg in 0.2 s), rows 6-7 at the angle limit
    assert rows.tolist() == [False, True, False, False, False, True, True, True]


def test_no_controller_telemetry_and_an_empty_truth_are_errors(tmp_path):
    with pytest.raises(SitlError, match="NAMED_VALUE_FLOAT"):
        merge_track(truth(), Telemetry(), SC, CFG)
    empty = tmp_path / "truth.csv"
    empty.write_text("t_s,north_m\n")
    with pytest.raises(SitlError, match="no rows"):
        read_truth(empty)
    full = tmp_path / "full.csv"
    full.write_text("t_s,north_m\n0.0,1.5\n0.1,2.5\n")
    assert read_truth(full)["north_m"].tolist() == [1.5, 2.5]


def test_the_control_log_replaces_the_telemetry_samples():
    # one row per control step, stamped like time_boot_ms (a lockstep run: one period on)
    tel = telemetry()
    tel.time_offset_s = 0.1
    rows = 101
    control = {"t_s": [0.1 * (k + 1) for k in range(rows)], "psi_d_deg": [10.0 + 0.1 * k for k in range(rows)],
               "r_hat_deg_s": [0.01 * k for k in range(rows)], "f_hat_rad_s2": [1e-5 * k for k in range(rows)]}
    track, _ = merge_track(truth(), tel, SC, CFG, control)
    t = track["t_s"]
    k = int(np.flatnonzero(np.isclose(t, 2.5))[0])
    assert track["psi_d_deg"][k] == pytest.approx(12.5)      # not the telemetry's 179.5
    assert track["r_hat_deg_s"][k] == pytest.approx(0.25)
    assert track["f_hat_rad_s2"][k] == pytest.approx(2.5e-4)
    # an empty log (the controller never ran) falls back to the telemetry
    empty = {"t_s": [], "psi_d_deg": [], "r_hat_deg_s": [], "f_hat_rad_s2": []}
    track, _ = merge_track(truth(), telemetry(), SC, CFG, empty)
    assert track["psi_d_deg"][k] == pytest.approx(179.5)
