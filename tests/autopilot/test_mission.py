"""Mission store: validation, transactional upload, atomic persistence, home as item 0."""
from __future__ import annotations

import json
import math

import pytest

from autopilot.mission import (CMD_DO_CHANGE_SPEED, CMD_NAV_RETURN_TO_LAUNCH, CMD_NAV_WAYPOINT,
                               MISSION_ACCEPTED, MISSION_INVALID_PARAM2, MISSION_INVALID_PARAM5_X,
                               MISSION_OPERATION_CANCELLED, MISSION_UNSUPPORTED_FRAME, POSITIONAL_COMMANDS,
                               SUPPORTED_COMMANDS, MissionItem, MissionStore, MissionUpload, validate_item)


def wp(lat=59.9, lon=10.7, frame=3, p2=0.0, p4=math.nan, command=16) -> MissionItem:
    return MissionItem(command, frame, 0.0, p2, 0.0, p4, int(round(lat * 1e7)), int(round(lon * 1e7)), 10.0, 1)


@pytest.mark.parametrize("seq, item, expected", [
    (1, wp(), MISSION_ACCEPTED),
    (1, wp(frame=6), MISSION_ACCEPTED),
    (1, wp(frame=1), MISSION_UNSUPPORTED_FRAME),          # local NED: not for a waypoint
    (1, wp(frame=2), MISSION_UNSUPPORTED_FRAME),          # MISSION frame carries no position
    (1, wp(lat=0.0, lon=0.0), MISSION_INVALID_PARAM5_X),  # (0, 0) = unset
    (1, wp(lat=95.0), MISSION_INVALID_PARAM5_X),
    (1, wp(p2=-1.0), MISSION_INVALID_PARAM2),
    (0, wp(lat=0.0, lon=0.0), MISSION_ACCEPTED),          # home slot: MAVSDK's clear dummy
    (1, MissionItem(178, 2, 1.0, 3.0), MISSION_ACCEPTED),  # DO_CHANGE_SPEED
    (1, MissionItem(22, 3, x=0, y=0), MISSION_INVALID_PARAM5_X),  # a takeoff at (0,0) is still checked
    (1, wp(command=31337), MISSION_ACCEPTED),             # unknown: kept, skipped at run time
])
def test_validate_item(seq, item, expected):
    assert validate_item(seq, item) == expected


def test_upload_commits_only_when_complete_and_reorders():
    items = [wp(), wp(59.91), wp(59.92)]
    up = MissionUpload((0, 255, 190), 3, now_s=0.0)
    assert up.first_step().request_seq == 0
    assert up.on_item(0, items[0], 0.1).request_seq == 1
    assert up.on_item(2, items[2], 0.2).request_seq == 1      # out of order: re-request, dropped
    assert up.on_item(1, items[1], 0.3).request_seq == 2
    step = up.on_item(2, items[2], 0.4)
    assert step.ack == MISSION_ACCEPTED and step.items == tuple(items)


def test_upload_retries_then_cancels():
    up = MissionUpload((0, 255, 190), 3, now_s=0.0, item_timeout_s=0.5, max_retries=3)
    assert up.poll(0.4) is None
    requests = [up.poll(t).request_seq for t in (0.5, 1.0, 1.5)]
    assert requests == [0, 0, 0]
    assert up.poll(2.0).ack == MISSION_OPERATION_CANCELLED


def test_invalid_item_aborts_upload():
    up = MissionUpload((0, 255, 190), 2, now_s=0.0)
    up.on_item(0, wp(), 0.0)
    assert up.on_item(1, wp(frame=1), 0.1).ack == MISSION_UNSUPPORTED_FRAME


def test_store_persists_atomically_and_reloads(tmp_path):
    path = tmp_path / "m" / "mission.json"
    store = MissionStore(path)
    items = (wp(), wp(59.91, p4=math.nan), wp(59.92))
    store.replace(items)
    store.set_current(2)
    store.set_home(59.9, 10.7, 1.5)
    assert not [p for p in path.parent.iterdir() if p.name != "mission.json"]   # no temp left over
    again = MissionStore(path)
    assert again.load()
    assert again.current_seq == 2 and again.total == 2 and again.home == (59.9, 10.7, 1.5)
    assert all(a.same_as(b) for a, b in zip(again.items, items))
    assert math.isnan(again.items[1].param4)
    assert again.opaque_id == store.opaque_id != 0


def test_corrupt_file_is_counted_not_raised(tmp_path):
    path = tmp_path / "mission.json"
    path.write_text("{not json")
    store = MissionStore(path)
    assert not store.load()
    assert store.stats.load_errors == 1 and store.count == 0


def test_download_item0_reports_home_position(tmp_path):
    store = MissionStore(None)
    store.replace((wp(10.0, 20.0, frame=0), wp()))
    assert store.item_for_download(0).x == 100_000_000
    store.set_home(59.5, 10.5, 0.0)
    home = store.item_for_download(0)
    assert (home.x, home.y, home.frame) == (595_000_000, 105_000_000, 0)
    assert store.item_for_download(2) is None
    assert not store.set_current(0) and not store.set_current(2) and store.set_current(1)


def test_item_json_round_trip():
    item = wp(p4=math.nan)
    data = json.loads(json.dumps(item.to_json()))
    assert data["param4"] is None
    assert MissionItem.from_json(data).same_as(item)


def test_core_command_numbers_are_the_dialects():
    """The core's own mission command numbers (mission.py) equal MAV_CMD of the link's dialect."""
    from autopilot.mavlink_wire import dialect as M

    assert (CMD_NAV_WAYPOINT, CMD_NAV_RETURN_TO_LAUNCH, CMD_DO_CHANGE_SPEED) == \
        (M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_RETURN_TO_LAUNCH, M.MAV_CMD_DO_CHANGE_SPEED)
    assert SUPPORTED_COMMANDS == {M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_RETURN_TO_LAUNCH,
                                  M.MAV_CMD_DO_CHANGE_SPEED}
    assert POSITIONAL_COMMANDS == {M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_LOITER_UNLIM, M.MAV_CMD_NAV_LOITER_TURNS,
                                   M.MAV_CMD_NAV_LOITER_TIME, M.MAV_CMD_NAV_LAND, M.MAV_CMD_NAV_TAKEOFF,
                                   M.MAV_CMD_NAV_LOITER_TO_ALT, M.MAV_CMD_NAV_SPLINE_WAYPOINT}
    assert (MISSION_ACCEPTED, MISSION_INVALID_PARAM2, MISSION_INVALID_PARAM5_X, MISSION_OPERATION_CANCELLED,
            MISSION_UNSUPPORTED_FRAME) == (M.MAV_MISSION_ACCEPTED, M.MAV_MISSION_INVALID_PARAM2,
                                           M.MAV_MISSION_INVALID_PARAM5_X, M.MAV_MISSION_OPERATION_CANCELLED,
                                           M.MAV_MISSION_UNSUPPORTED_FRAME)
