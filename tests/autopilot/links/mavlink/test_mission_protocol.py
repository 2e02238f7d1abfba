"""The mission protocol (links/mavlink/mission_protocol.py): upload, retries, download, clear."""
from __future__ import annotations

import math

import pytest
from mavlink_bench import T0_S, Bench, Sink, of_type, send_item, waypoint

from autopilot.links.mavlink.mission_protocol import mission_state
from autopilot.mavlink_wire import dialect as M
from autopilot.mission import MissionItem
from autopilot.modes.base import AUTO, GUIDED, HOLD


def test_upload_requests_go_to_the_uploader_and_replace_on_last_item():
    b = Bench(mission=False)
    new = (waypoint(0, 0), waypoint(100, 0), waypoint(200, 50))
    mavproxy = M.MAVLink(Sink(b.pipes[0].to_vehicle), srcSystem=255, srcComponent=230)
    mavproxy.mission_count_send(1, 1, len(new), 0)
    requested, acks = [], []
    for _ in range(5):
        msgs = b.service()
        acks += of_type(msgs, "MISSION_ACK")
        for r in of_type(msgs, "MISSION_REQUEST_INT"):
            requested.append((r.seq, r.target_system, r.target_component, r.mission_type))
            assert b.mission.count == 0                    # nothing replaced before the last item
            send_item(mavproxy, r.seq, new[r.seq])
    # MAVProxy ignores requests not addressed to exactly 255/230 (reference 3.3)
    assert requested == [(0, 255, 230, 0), (1, 255, 230, 0), (2, 255, 230, 0)]
    assert [(a.type, a.target_system, a.target_component) for a in acks] == [(0, 255, 230)]
    assert b.mission.count == 3 and all(a.same_as(c) for a, c in zip(b.mission.items, new))
    assert (b.mission.current_seq, b.mission.stats.uploads_completed) == (1, 1)


def test_interrupted_upload_retries_on_link_time_then_cancels_keeping_old_mission():
    b = Bench(mission_item_timeout_s=0.5, mission_max_retries=5)
    old = b.mission.items
    b.gcs.mission_count_send(1, 1, 3, 0)
    (req,) = of_type(b.service(), "MISSION_REQUEST_INT")
    send_item(b.gcs, 0, waypoint(0, 0))
    msgs = b.run(4.0)
    requests = [(t - T0_S, m.seq) for t, m in msgs if m.get_type() == "MISSION_REQUEST_INT"]
    assert requests == [(0.0, 1), (0.5, 1), (1.0, 1), (1.5, 1), (2.0, 1), (2.5, 1)]
    acks = [(t - T0_S, m.type) for t, m in msgs if m.get_type() == "MISSION_ACK"]
    assert acks == [(3.0, M.MAV_MISSION_OPERATION_CANCELLED)]
    assert b.mission.items == old and b.mission.stats.uploads_failed == 1


def test_second_uploader_is_denied_while_an_upload_runs():
    b = Bench()
    other = M.MAVLink(Sink(b.pipes[0].to_vehicle), srcSystem=254, srcComponent=190)
    b.gcs.mission_count_send(1, 1, 2, 0)
    other.mission_count_send(1, 1, 5, 0)
    msgs = b.service()
    assert [(r.seq, r.target_system) for r in of_type(msgs, "MISSION_REQUEST_INT")] == [(0, 255)]
    assert [(a.type, a.target_system) for a in of_type(msgs, "MISSION_ACK")] == [(M.MAV_MISSION_DENIED, 254)]


@pytest.mark.parametrize("item, code", [
    (MissionItem(16, 1, 0, 0, 0, 0, 10, 10, 0, 1), M.MAV_MISSION_UNSUPPORTED_FRAME),
    (waypoint(10, 10, radius_m=-3.0), M.MAV_MISSION_INVALID_PARAM2),
    (MissionItem(16, 3, 0, 0, 0, 0, 0, 0, 0, 1), M.MAV_MISSION_INVALID_PARAM5_X),
    (MissionItem(16, 3, 0, 0, 0, 0, 950_000_000, 100_000_000, 0, 1), M.MAV_MISSION_INVALID_PARAM5_X),
])
def test_invalid_item_ends_upload_with_its_code(item, code):
    b = Bench()
    old = b.mission.items
    b.gcs.mission_count_send(1, 1, 2, 0)
    b.service()
    send_item(b.gcs, 0, waypoint(0, 0))
    b.service()
    send_item(b.gcs, 1, item)
    (ack,) = of_type(b.service(), "MISSION_ACK")
    assert ack.type == code and b.mission.items == old


def test_upload_in_auto_restarts_auto_on_the_new_mission(bench):
    assert bench.manager.set_mode(AUTO, bench.nav.state)[0]
    bench.mission.set_current(3)
    new = (waypoint(0, 0), waypoint(300, 0), waypoint(300, 300))
    bench.gcs.mission_count_send(1, 1, len(new), 0)
    for _ in range(4):
        for r in of_type(bench.service(), "MISSION_REQUEST_INT"):
            send_item(bench.gcs, r.seq, new[r.seq])
    assert bench.manager.mode.number == AUTO and bench.mission.current_seq == 1
    assert bench.mission.items[1].same_as(new[1])


def test_empty_upload_in_auto_gives_way_to_hold(bench):
    assert bench.manager.set_mode(AUTO, bench.nav.state)[0]
    bench.gcs.mission_count_send(1, 1, 0, 0)
    msgs = bench.service()
    assert [a.type for a in of_type(msgs, "MISSION_ACK")] == [M.MAV_MISSION_ACCEPTED]
    assert bench.manager.mode.number == HOLD and bench.mission.count == 0
    assert [m.total for m in of_type(msgs, "MISSION_CURRENT")][-1] == 65535


def test_lost_final_ack_is_sent_again_when_the_last_item_is_resent():
    b = Bench(mission=False)
    new = (waypoint(0, 0), waypoint(100, 0))
    b.gcs.mission_count_send(1, 1, 2, 0)
    for _ in range(3):
        for r in of_type(b.service(), "MISSION_REQUEST_INT"):
            send_item(b.gcs, r.seq, new[r.seq])
    send_item(b.gcs, 1, new[1])                        # the GCS did not hear our ACK
    assert [a.type for a in of_type(b.service(), "MISSION_ACK")] == [M.MAV_MISSION_ACCEPTED]
    assert b.mission.stats.uploads_completed == 1


def test_item_with_current_2_is_a_guided_go_to(bench):
    target = waypoint(300, 300)
    bench.gcs.mission_item_int_send(1, 1, 0, target.frame, 16, 2, 1, 0, 0, 0, 0, target.x, target.y, 0, 0)
    (ack,) = of_type(bench.service(), "MISSION_ACK")
    assert ack.type == M.MAV_MISSION_ACCEPTED and bench.manager.mode.number == GUIDED
    assert bench.ctx.guided_target == pytest.approx((target.lat_deg, target.lon_deg))
    bench.gcs.mission_item_int_send(1, 1, 0, target.frame, 16, 2, 1, 0, 0, 0, 0, 0, 0, 0, 0)   # (0, 0)
    (ack,) = of_type(bench.service(), "MISSION_ACK")
    assert ack.type == M.MAV_MISSION_ERROR


def test_download_returns_items_as_stored_with_home_in_slot_0(bench):
    bench.mission.set_home(59.95, 10.75, 3.0)
    bench.gcs.mission_request_list_send(1, 1, 0)
    (cnt,) = of_type(bench.service(), "MISSION_COUNT")
    assert (cnt.count, cnt.target_system, cnt.target_component, cnt.mission_type) == (4, 255, 190, 0)
    got = []
    for seq in range(cnt.count):
        bench.gcs.mission_request_int_send(1, 1, seq, 0)
        got += of_type(bench.service(), "MISSION_ITEM_INT")
    assert [m.seq for m in got] == [0, 1, 2, 3] and [m.current for m in got] == [0, 1, 0, 0]
    assert (got[0].x, got[0].y) == (599_500_000, 107_500_000)
    for m, it in zip(got[1:], bench.mission.items[1:]):
        assert (m.x, m.y, m.frame, m.command, m.param2, m.z) == (it.x, it.y, 3, 16, 20.0, 5.0)
        assert math.isnan(m.param4)
    bench.gcs.mission_request_int_send(1, 1, 4, 0)
    (ack,) = of_type(bench.service(), "MISSION_ACK")
    assert ack.type == M.MAV_MISSION_INVALID_SEQUENCE


def test_fence_and_rally_are_empty_and_refused(bench):
    bench.gcs.mission_request_list_send(1, 1, M.MAV_MISSION_TYPE_FENCE)
    bench.gcs.mission_count_send(1, 1, 3, M.MAV_MISSION_TYPE_RALLY)
    msgs = bench.service()
    assert [(c.count, c.mission_type) for c in of_type(msgs, "MISSION_COUNT")] == [(0, 1)]
    acks = of_type(msgs, "MISSION_ACK")
    assert [(a.type, a.mission_type) for a in acks] == [(M.MAV_MISSION_UNSUPPORTED, 2)]


def test_clear_all_in_auto_holds_and_empties_the_store(bench):
    assert bench.manager.set_mode(AUTO, bench.nav.state)[0]
    bench.gcs.mission_clear_all_send(1, 1, 0)
    msgs = bench.service()
    assert [a.type for a in of_type(msgs, "MISSION_ACK")] == [M.MAV_MISSION_ACCEPTED]
    assert bench.manager.mode.number == HOLD and bench.mission.count == 0
    assert of_type(msgs, "MISSION_CURRENT")[0].mission_state == M.MISSION_STATE_NO_MISSION


def test_set_current_message_and_a_missing_item(bench):
    bench.service()                                  # the first streams, including MISSION_CURRENT
    bench.gcs.mission_set_current_send(1, 1, 3)
    bench.gcs.mission_set_current_send(1, 1, 9)
    msgs = bench.service()
    assert bench.mission.current_seq == 3
    assert [m.seq for m in of_type(msgs, "MISSION_CURRENT")] == [3]
    assert [t.text for t in of_type(msgs, "STATUSTEXT")] == ["Mission item 9 does not exist"]


@pytest.mark.parametrize("total, complete, mode, armed, seq, state", [
    (0, False, AUTO, True, 0, M.MISSION_STATE_NO_MISSION),
    (3, True, AUTO, True, 3, M.MISSION_STATE_COMPLETE),
    (3, False, AUTO, True, 2, M.MISSION_STATE_ACTIVE),
    (3, False, AUTO, False, 2, M.MISSION_STATE_PAUSED),
    (3, False, HOLD, False, 1, M.MISSION_STATE_NOT_STARTED),
    (3, False, HOLD, True, 2, M.MISSION_STATE_PAUSED),
])
def test_mission_state(total, complete, mode, armed, seq, state):
    assert mission_state(total, complete, mode, armed, seq) == state


@pytest.mark.parametrize("x", [math.inf, -math.inf, math.nan, 1e30])
def test_a_legacy_item_with_a_non_finite_position_is_refused_not_raised(bench, x):
    # found by the fuzz suite (docs/reliability.md): int(round(inf * 1e7)) raised in the handler
    bench.service()
    bench.gcs.mission_count_send(1, 1, 2, 0)
    bench.service()
    bench.gcs.mission_item_send(1, 1, 0, 0, 16, 0, 1, 0, 0, 0, 0, 59.9, 10.7, 0)
    bench.service()
    bench.gcs.mission_item_send(1, 1, 1, 3, 16, 0, 1, 0, 0, 0, 0, x, 10.7, 0)
    acks = of_type(bench.service(), "MISSION_ACK")
    assert bench.vehicle.links[0].stats.handler_errors == 0
    assert acks and acks[-1].type == M.MAV_MISSION_INVALID_PARAM5_X
