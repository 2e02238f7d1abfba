"""ModeControl (links/mavlink/mode_control.py): steering inputs and go-to targets via the manager."""
from __future__ import annotations

import pytest
from mavlink_bench import FRAME, T0_S, of_type

from autopilot.modes.base import GUIDED, HOLD


@pytest.mark.parametrize("y, pwm, expected", [(500, None, 0.5), (-1000, None, -1.0), (None, 1250, -0.5),
                                              (None, 2000, 1.0), (None, 2200, 1.0), (None, 800, -1.0),
                                              (None, 2001, 1.0)])
def test_manual_control_and_rc_override_set_the_manual_input(bench, y, pwm, expected):
    bench.control_clock.advance(7.0)
    if y is not None:
        bench.gcs.manual_control_send(1, 0, y, 0, 0, 0)
    else:
        bench.gcs.rc_channels_override_send(1, 1, pwm, 0, 0, 0, 0, 0, 0, 0)
    bench.service()
    assert bench.ctx.manual is not None
    assert (bench.ctx.manual.steer, bench.ctx.manual.stamp_s) == (pytest.approx(expected), T0_S + 7.0)


@pytest.mark.parametrize("y, pwm", [(1001, None), (None, 0), (None, 65535), (None, 700)])
def test_out_of_range_or_no_change_steering_is_not_used(bench, y, pwm):
    if y is not None:
        bench.gcs.manual_control_send(1, 0, y, 0, 0, 0)
    else:
        bench.gcs.rc_channels_override_send(1, 1, pwm, 0, 0, 0, 0, 0, 0, 0)
    bench.service()
    assert bench.ctx.manual is None
    assert bench.vehicle.links[0].stats.ignored == (1 if y is not None else 0)


def test_position_target_moves_guided_only(bench):
    lat, lon = FRAME.to_geodetic(400.0, 100.0)
    lat_e7, lon_e7 = int(round(lat * 1e7)), int(round(lon * 1e7))
    bench.gcs.set_position_target_global_int_send(0, 1, 1, 6, 0b110111111000, lat_e7, lon_e7, 0,
                                                  0, 0, 0, 0, 0, 0, 0, 0)
    bench.service()
    assert bench.manager.mode.number == HOLD and bench.ctx.guided_target is None   # not in GUIDED
    assert bench.manager.set_mode(GUIDED, bench.nav.state)[0]
    bench.gcs.set_position_target_global_int_send(0, 1, 1, 6, 0b110111111011, lat_e7, lon_e7, 0,
                                                  0, 0, 0, 0, 0, 0, 0, 0)   # x/y ignored: no target
    bench.service()
    assert bench.ctx.guided_target is None
    bench.gcs.set_position_target_global_int_send(0, 1, 1, 6, 0b110111111000, lat_e7, lon_e7, 0,
                                                  0, 0, 0, 0, 0, 0, 0, 0)
    bench.service()
    assert bench.ctx.guided_target == pytest.approx((lat, lon), abs=1e-7)
    assert bench.manager.mode.number == GUIDED


def test_refused_mode_change_is_said_once(bench):
    bench.nav.state = None
    assert bench.vehicle.modes.go_to(*FRAME.to_geodetic(100.0, 0.0)) == 2     # DENIED: no position
    texts = [t.text for t in of_type(bench.pipes[0].received(), "STATUSTEXT")]
    assert texts == ["GUIDED: no position"]
