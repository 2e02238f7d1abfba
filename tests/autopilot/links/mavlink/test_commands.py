"""Commands (links/mavlink/commands.py): the table, one ACK per command, retransmissions, modes."""
from __future__ import annotations

import math

import pytest
from mavlink_bench import GCS, Bench, of_type

from autopilot.links.mavlink.commands import COMMANDS, CommandService
from autopilot.mavlink_wire import dialect as M
from autopilot.modes.base import AUTO, GUIDED, HOLD, MANUAL, RTL

DOCUMENTED_COMMANDS = {400, 176, 300, 224, 512, 511, 510, 520, 410, 20, 192, 193, 179, 178}

# (command, params, expected MAV_RESULT, message that must follow the ACK or None)
COMMAND_CASES = [
    (400, (1,), 0, None),                               # arm (position known)
    (400, (0,), 0, None),                               # disarm
    (400, (7,), 2, None),                               # neither
    (176, (1, MANUAL), 0, None),
    (176, (0, MANUAL), 2, None),                        # no custom-mode flag
    (176, (1, 99), 3, None),                            # no such mode
    (300, (), 0, None),                                 # MISSION_START -> AUTO
    (300, (9,), 2, None),                               # first item does not exist
    (224, (2,), 0, "MISSION_CURRENT"),
    (224, (50,), 2, None),
    (512, (148,), 0, "AUTOPILOT_VERSION"),
    (512, (242,), 0, "HOME_POSITION"),
    (512, (0,), 0, "HEARTBEAT"),
    (512, (99999,), 3, None),
    (512, (math.nan,), 3, None),                        # NaN is never int()ed
    (511, (30, 50_000), 0, None),
    (511, (99999, 50_000), 3, None),
    (510, (30,), 0, "MESSAGE_INTERVAL"),
    (510, (99999,), 3, None),
    (520, (1,), 0, "AUTOPILOT_VERSION"),
    (410, (), 0, "HOME_POSITION"),
    (20, (), 0, None),                                  # RTL (home and position known)
    (192, (-1, 1, 0, 0, 59.91, 10.71), 0, None),        # DO_REPOSITION with change-mode bit
    (192, (-1, 0, 0, 0, 59.91, 10.71), 2, None),        # outside GUIDED, no change-mode bit
    (192, (-1, 1, 0, 0, 0.0, 0.0), 2, None),            # (0, 0) is not a position
    (193, (0,), 0, None),                               # pause -> HOLD
    (179, (1,), 0, "HOME_POSITION"),                    # home = here
    (179, (0, 0, 0, 0, 95.0, 10.0), 2, None),           # latitude out of range
    (179, (0, 0, 0, 0, 10.0, 10.7), 2, None),           # 5,540 km away: beyond the local frame
    (192, (-1, 1, 0, 0, 40.0, 10.7), 2, None),          # 2,200 km away: beyond the local frame
    (178, (1, 3.0), 0, None),
    (178, (1, -5.0), 2, None),
    (31999, (), 3, None),                               # unknown
]


def test_dispatch_table_is_the_documented_set():
    assert set(COMMANDS) == DOCUMENTED_COMMANDS
    assert all(callable(h) for h in COMMANDS.values())


def test_command_service_handles_both_command_messages_and_set_mode(bench):
    assert set(CommandService(bench.vehicle, bench.vehicle.links).handlers()) == {
        M.MAVLINK_MSG_ID_COMMAND_LONG, M.MAVLINK_MSG_ID_COMMAND_INT, M.MAVLINK_MSG_ID_SET_MODE}


@pytest.mark.parametrize("command, params, result, follow", COMMAND_CASES)
def test_every_command_gets_exactly_one_ack_addressed_to_sender(bench, command, params, result, follow):
    p = list(params) + [0.0] * (7 - len(params))
    bench.gcs.command_long_send(1, 1, command, 0, *p)
    msgs = bench.service()
    acks = of_type(msgs, "COMMAND_ACK")
    assert [(a.command, a.result, a.target_system, a.target_component) for a in acks] == \
        [(command, result, *GCS)]
    if follow is not None:
        types = [m.get_type() for m in msgs]
        assert follow in types[types.index("COMMAND_ACK") + 1:], types     # after the ACK
    assert bench.vehicle.links[0].stats.commands == 1
    assert bench.vehicle.links[0].stats.commands_unsupported == (1 if command == 31999 else 0)


@pytest.mark.parametrize("command, params, result, follow", COMMAND_CASES)
def test_command_int_is_answered_like_command_long(bench, command, params, result, follow):
    p = list(params) + [0.0] * (7 - len(params))
    x, y = int(round(p[4] * 1e7)), int(round(p[5] * 1e7))
    if command not in (192, 179):                # only these carry a position in x/y
        x, y = int(p[4]) if math.isfinite(p[4]) else 0, int(p[5])
    bench.gcs.command_int_send(1, 1, 6, command, 0, 0, *p[:4], x, y, p[6])
    acks = of_type(bench.service(), "COMMAND_ACK")
    assert [(a.command, a.result, a.target_system, a.target_component) for a in acks] == \
        [(command, result, *GCS)]


def test_command_int_reposition_in_a_local_frame_is_unsupported_frame(bench):
    bench.gcs.command_int_send(1, 1, M.MAV_FRAME_LOCAL_NED, 192, 0, 0, -1, 1, 0, 0, 100, 200, 0)
    (ack,) = of_type(bench.service(), "COMMAND_ACK")
    assert (ack.command, ack.result) == (192, 9)
    assert bench.manager.mode.number == HOLD


def test_reposition_in_guided_moves_the_target_without_a_mode_change(bench):
    bench.gcs.command_long_send(1, 1, 192, 0, -1, 1, 0, 0, 59.91, 10.71, 0)
    bench.service()
    assert bench.manager.mode.number == GUIDED
    changes = bench.manager.mode_changes
    bench.gcs.command_long_send(1, 1, 192, 0, -1, 0, 0, 0, 59.92, 10.72, 0)   # no change-mode bit needed
    (ack,) = of_type(bench.service(), "COMMAND_ACK")
    assert ack.result == 0 and bench.manager.mode_changes == changes
    assert bench.ctx.guided_target == pytest.approx((59.92, 10.72), abs=1e-5)   # float32 params


def test_change_speed_sets_and_resets_the_target_speed(bench):
    bench.gcs.command_long_send(1, 1, 178, 0, 1, 3.0, -1, 0, 0, 0, 0)
    bench.service()
    assert bench.manager.target_speed_mps == 3.0
    bench.gcs.command_long_send(1, 1, 178, 0, 1, -1.0, -1, 0, 0, 0, 0)      # -1: no change
    bench.service()
    assert bench.manager.target_speed_mps == 3.0
    bench.gcs.command_long_send(1, 1, 178, 0, 1, -2.0, -1, 0, 0, 0, 0)      # -2: the default
    bench.service()
    assert bench.manager.target_speed_mps == bench.ctx.config.cruise_speed_mps == 5.0


def test_retransmission_is_answered_from_cache_not_executed_again(bench):
    bench.gcs.command_long_send(1, 1, 176, 0, 1, MANUAL, 0, 0, 0, 0, 0)
    assert [a.result for a in of_type(bench.service(), "COMMAND_ACK")] == [0]
    changes = bench.manager.mode_changes
    bench.manager.set_mode(HOLD, bench.nav.state)            # someone else switched meanwhile
    bench.gcs.command_long_send(1, 1, 176, 1, 1, MANUAL, 0, 0, 0, 0, 0)   # confirmation 1: a resend
    assert [a.result for a in of_type(bench.service(), "COMMAND_ACK")] == [0]
    assert bench.manager.mode.number == HOLD and bench.manager.mode_changes == changes + 1


def test_commands_for_other_systems_or_components_are_not_answered(bench):
    bench.gcs.command_long_send(7, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    bench.gcs.command_long_send(1, 154, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    assert of_type(bench.service(), "COMMAND_ACK") == []
    assert bench.vehicle.links[0].stats.not_for_us == 2 and not bench.manager.armed
    bench.gcs.command_long_send(0, 0, 400, 0, 1, 0, 0, 0, 0, 0, 0)      # broadcast: for us
    assert [a.result for a in of_type(bench.service(), "COMMAND_ACK")] == [0] and bench.manager.armed


def test_arm_disarm_with_nan_param1_does_nothing(bench):
    """NaN marks an unused param: it must neither arm nor disarm (it used to disarm)."""
    bench.gcs.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    bench.gcs.command_long_send(1, 1, 400, 0, math.nan, 0, 0, 0, 0, 0, 0)
    bench.gcs.command_int_send(1, 1, 6, 400, 0, 0, math.nan, 0, 0, 0, 0, 0, 0)
    assert [a.result for a in of_type(bench.service(), "COMMAND_ACK")] == [0, 2, 2]
    assert bench.manager.armed


def test_arm_without_position_needs_force_magic():
    b = Bench()
    b.nav.state = None
    b.gcs.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    b.gcs.command_long_send(1, 1, 400, 0, 1, 21196, 0, 0, 0, 0, 0)
    assert [a.result for a in of_type(b.service(), "COMMAND_ACK")] == [2, 0]
    assert b.manager.armed


def test_a_failing_command_handler_is_answered_failed_and_counted(bench, monkeypatch):
    def broken(vehicle, command):
        raise RuntimeError("boom")

    monkeypatch.setitem(COMMANDS, 400, broken)
    bench.gcs.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    (ack,) = of_type(bench.service(), "COMMAND_ACK")
    assert (ack.command, ack.result) == (400, M.MAV_RESULT_FAILED)
    assert bench.vehicle.links[0].stats.handler_errors == 1 and not bench.manager.armed


def test_set_mode_message_is_acked_as_command_11(bench):
    bench.gcs.set_mode_send(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MANUAL)
    bench.gcs.set_mode_send(1, 0, HOLD)                          # no custom-mode flag
    acks = of_type(bench.service(), "COMMAND_ACK")
    assert [(a.command, a.result, a.target_system) for a in acks] == [(11, 0, 255), (11, 2, 255)]
    assert bench.manager.mode.number == MANUAL


@pytest.mark.parametrize("mode", [MANUAL, HOLD, AUTO, GUIDED, RTL])
def test_do_set_mode_reaches_every_rover_mode_number(bench, mode):
    bench.gcs.command_long_send(1, 1, 176, 0, 1, mode, 0, 0, 0, 0, 0)
    bench.service()
    bench.clock.advance(1.0)
    (hb,) = of_type(bench.service(), "HEARTBEAT")
    assert hb.custom_mode == mode == bench.manager.mode.number


def test_modes_needing_position_are_refused_without_it_and_say_why():
    b = Bench()
    b.nav.state = None
    for mode in (AUTO, GUIDED, RTL):
        b.gcs.command_long_send(1, 1, 176, 0, 1, mode, 0, 0, 0, 0, 0)
    msgs = b.service()
    assert [a.result for a in of_type(msgs, "COMMAND_ACK")] == [2, 2, 2]
    assert b.manager.mode.number == HOLD
    assert len([t for t in of_type(msgs, "STATUSTEXT") if "position" in t.text]) == 3
