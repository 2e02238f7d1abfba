"""autopilot.control_log: one row per controller output, read back, a torn last row."""
import math

import pytest

from autopilot.control.path_controller import ControlOutput
from autopilot.control_log import COLUMNS, ControlLog, read_control_log


def output(psi_d_deg: float, index: int = 2) -> ControlOutput:
    return ControlOutput(rudder_cmd_rad=0.1, psi_d_rad=math.radians(psi_d_deg), cross_track_m=3.5,
                         leg_angle_rad=0.0, sideslip_rad=0.01, active_index=index, reached=(),
                         finished=False, wp_dist_m=100.0, target_bearing_rad=0.0, r_hat_rad_s=math.radians(0.2),
                         f_hat_rad_s2=-1.5e-4, saturated=True, track_error_m=-2.0)


def test_one_row_per_new_output_with_its_values(tmp_path):
    log = ControlLog(tmp_path / "logs" / "control.csv")
    a, b = output(10.0), output(11.0, 3)
    log.record(0.1, "AUTO", a, math.radians(5.0))
    log.record(0.2, "AUTO", a, math.radians(5.0))     # the same output again (a HOLD step): no row
    log.record(0.3, "HOLD", None, 0.0)                # no controller output: no row
    log.record(0.4, "RTL", b, math.radians(-2.0))
    log.close()
    log.record(0.5, "RTL", output(12.0), 0.0)         # after close: ignored, no error
    got = read_control_log(tmp_path / "logs" / "control.csv")
    assert set(got) == set(COLUMNS) and log.rows == 2
    assert got["t_s"] == [0.1, 0.4] and got["mode"] == ["AUTO", "RTL"]
    assert got["psi_d_deg"] == pytest.approx([10.0, 11.0])
    assert got["r_hat_deg_s"] == pytest.approx([0.2, 0.2]) and got["f_hat_rad_s2"] == [-1.5e-4, -1.5e-4]
    assert got["active_index"] == [2.0, 3.0] and got["saturated"] == [1.0, 1.0]
    assert got["rudder_cmd_deg"] == pytest.approx([5.0, -2.0])
    assert got["cross_track_m"] == [3.5, 3.5] and got["track_error_m"] == [-2.0, -2.0]


def test_a_torn_last_row_is_left_out(tmp_path):
    path = tmp_path / "control.csv"
    log = ControlLog(path)
    log.record(0.1, "AUTO", output(10.0), 0.0)
    log.close()
    with path.open("a") as fh:
        fh.write("0.2,AUTO,10.5,0.1")                # killed mid-write
    got = read_control_log(path)
    assert got["t_s"] == [0.1]
