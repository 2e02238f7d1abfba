"""The mission micro-service: upload, download, clear, set-current and MISSION_CURRENT.

Upload is transactional (autopilot.mission.MissionUpload stages the items; the stored
mission is replaced only after the last one), with vehicle-side re-requests on silence
timed by the link clock. Download is stateless per item. Only the MISSION type is stored;
fence and rally are answered empty / UNSUPPORTED. The mission store holds the items; mode
consequences (AUTO restarts on a new mission, leaves on a clear) go through ModeControl.
"""
from __future__ import annotations

from typing import Any, Callable

from autopilot.clock import Clock
from autopilot.links.mavlink.link import Handler, Link, LinkSet, MavlinkConfig
from autopilot.links.mavlink.mode_control import ModeControl
from autopilot.links.mavlink.telemetry import INT32, VehicleView, mission_current, sat_int
from autopilot.mavlink_wire import dialect as M
from autopilot.mission import (GLOBAL_FRAMES, MISSION_ACCEPTED, MISSION_DENIED, MISSION_ERROR,
                               MISSION_INVALID_SEQUENCE, MISSION_NO_SPACE, MISSION_UNSUPPORTED,
                               SUPPORTED_COMMANDS, MissionItem, MissionStore, MissionUpload, UploadStep,
                               validate_item)
from autopilot.modes.base import AUTO, SEV_INFO, SEV_WARNING

Sender = tuple[int, int, int]            # link index, sysid, compid
# MISSION_ITEM(_INT).current outside an upload (ArduPilot / QGC conventions)
CURRENT_GUIDED_GOTO = 2                  # "go to here": a GUIDED target
CURRENT_ALTITUDE_CHANGE = 3              # nothing to do for a boat; acknowledged


def mission_state(total: int, complete: bool, mode: int, armed: bool, current_seq: int) -> int:
    """MISSION_STATE from the store and the modes.

    Args:
        total: real items (home excluded). complete: the mission was flown to its end.
        mode: current custom_mode. armed: armed state. current_seq: the current item.
    """
    if total == 0:
        return M.MISSION_STATE_NO_MISSION
    if complete:
        return M.MISSION_STATE_COMPLETE
    if mode == AUTO:
        return M.MISSION_STATE_ACTIVE if armed else M.MISSION_STATE_PAUSED
    return M.MISSION_STATE_NOT_STARTED if current_seq <= 1 else M.MISSION_STATE_PAUSED


def item_from(msg: Any) -> MissionItem:
    """A MISSION_ITEM_INT (or legacy float MISSION_ITEM) as our MissionItem, fields as sent."""
    if msg.get_type() == "MISSION_ITEM":             # legacy float lat/lon
        scale = 1e7 if msg.frame in GLOBAL_FRAMES else 1.0
        # saturated into int32: a non-finite or huge value becomes one validation refuses (not a raise)
        x, y = sat_int(msg.x * scale, INT32, nan=INT32[0]), sat_int(msg.y * scale, INT32, nan=INT32[0])
    else:
        x, y = int(msg.x), int(msg.y)
    return MissionItem(int(msg.command), int(msg.frame), float(msg.param1), float(msg.param2),
                       float(msg.param3), float(msg.param4), x, y, float(msg.z), int(msg.autocontinue))


def _sender(link: Link, msg: Any) -> Sender:
    return (link.index, msg.get_srcSystem(), msg.get_srcComponent())


class MissionProtocol:
    """Serves the mission protocol on every link (one upload at a time, from one sender).

    Args:
        cfg: the `mavlink:` section (item timeout, retries, max items).
        links: the link set. mission: the store. modes: the door to the mode manager.
        clock: link clock for upload re-requests. view: a VehicleView of now (MISSION_CURRENT).
    """

    def __init__(self, cfg: MavlinkConfig, links: LinkSet, mission: MissionStore, modes: ModeControl,
                 clock: Clock, view: Callable[[], VehicleView]) -> None:
        self.cfg = cfg
        self._links = links
        self.mission = mission
        self._modes = modes
        self._clock = clock
        self._view = view
        self._upload: MissionUpload | None = None
        self._last_upload: tuple[Sender, int] | None = None     # sender, count of the last success
        self._sent_current: tuple[int, int, int] | None = None   # seq, total, state last sent

    def handlers(self) -> dict[int, Handler]:
        return {
            M.MAVLINK_MSG_ID_MISSION_COUNT: self.on_count,
            M.MAVLINK_MSG_ID_MISSION_ITEM_INT: self.on_item,
            M.MAVLINK_MSG_ID_MISSION_ITEM: self.on_item,
            M.MAVLINK_MSG_ID_MISSION_REQUEST_LIST: self.on_request_list,
            M.MAVLINK_MSG_ID_MISSION_REQUEST_INT: self.on_request,
            M.MAVLINK_MSG_ID_MISSION_REQUEST: self.on_request,
            M.MAVLINK_MSG_ID_MISSION_CLEAR_ALL: self.on_clear,
            M.MAVLINK_MSG_ID_MISSION_SET_CURRENT: self.on_set_current,
            M.MAVLINK_MSG_ID_MISSION_ACK: lambda link, msg: None,   # the GCS's answer to a download
        }

    # -- MISSION_CURRENT ---------------------------------------------------------------------
    def send_current(self) -> None:
        """Broadcast MISSION_CURRENT now (after a change the GCS must see at once)."""
        view = self._view()
        self._sent_current = (view.mission_seq, view.mission_total, view.mission_state)
        for msg in mission_current(view):
            self._links.broadcast(msg)

    def send_current_if_changed(self, seq: int, total: int, state: int) -> None:
        if (seq, total, state) != self._sent_current:
            self.send_current()

    def set_current(self, seq: int) -> bool:
        """Make seq the current item (AUTO re-plans from it); a missing item is said and refused."""
        if not self._modes.set_mission_current(seq):
            self._links.statustext(SEV_WARNING, f"Mission item {seq} does not exist")
            return False
        return True

    # -- upload ------------------------------------------------------------------------------------
    def poll(self, now_s: float) -> None:
        """Re-request on silence, cancel after the retries (link clock [s])."""
        if self._upload is None:
            return
        step = self._upload.poll(now_s)
        if step is not None:
            self._apply(step)

    def _ack(self, link: Link, msg: Any, result: int, mission_type: int = 0) -> None:
        self._links.send(link, M.MAVLink_mission_ack_message(msg.get_srcSystem(), msg.get_srcComponent(),
                                                             result, mission_type))

    def _apply(self, step: UploadStep) -> None:
        up = self._upload
        if up is None:
            return
        link = self._links[up.sender[0]]
        _, sysid, compid = up.sender
        if step.request_seq is not None:
            self._links.send(link, M.MAVLink_mission_request_int_message(sysid, compid, step.request_seq, 0))
        if step.ack is None:
            return
        self._upload = None
        if step.ack == MISSION_ACCEPTED and step.items is not None:
            self._commit(step.items)
            self._last_upload = (up.sender, up.count)
            self.mission.stats.uploads_completed += 1
        else:
            self.mission.stats.uploads_failed += 1
            self._links.statustext(SEV_WARNING, f"Mission upload failed ({step.ack}); old mission kept")
        self._links.send(link, M.MAVLink_mission_ack_message(sysid, compid, step.ack, 0))
        if step.ack == MISSION_ACCEPTED:
            self.send_current()

    def _commit(self, items: tuple[MissionItem, ...]) -> None:
        self._modes.replace_mission(items)      # AUTO restarts on the new mission (or HOLDs)
        skipped = [i for i, it in enumerate(items) if i > 0 and it.command not in SUPPORTED_COMMANDS]
        self._links.statustext(SEV_INFO, f"Mission received: {max(len(items) - 1, 0)} items")
        if skipped:
            self._links.statustext(SEV_WARNING, f"Items {skipped[:8]} unsupported: will be skipped"[:50])
        for text in self._modes.track_warnings(items):   # turns the planned track cannot fit
            self._links.statustext(SEV_WARNING, text)

    def on_count(self, link: Link, msg: Any) -> None:
        """MISSION_COUNT: start an upload (0 = clear), or refuse it."""
        mtype = getattr(msg, "mission_type", 0)
        if mtype != M.MAV_MISSION_TYPE_MISSION:
            self._ack(link, msg, MISSION_UNSUPPORTED, mtype)
            return
        sender = _sender(link, msg)
        if self._upload is not None and self._upload.sender != sender:
            self._ack(link, msg, MISSION_DENIED)
            return
        if msg.count == 0:
            self._upload = None
            self._commit(())
            self._ack(link, msg, MISSION_ACCEPTED)
            self.send_current()
            return
        if msg.count > self.cfg.max_mission_items:
            self._upload = None
            self._ack(link, msg, MISSION_NO_SPACE)
            return
        self._upload = MissionUpload(sender, msg.count, self._clock.now(),
                                     self.cfg.mission_item_timeout_s, self.cfg.mission_max_retries)
        self._apply(self._upload.first_step())

    def on_item(self, link: Link, msg: Any) -> None:
        """MISSION_ITEM(_INT): the next upload item, or outside an upload a go-to / a late resend."""
        mtype = getattr(msg, "mission_type", 0)
        sender = _sender(link, msg)
        if self._upload is None:
            if msg.current == CURRENT_GUIDED_GOTO:
                ok = self._guided_here(item_from(msg))
                self._ack(link, msg, MISSION_ACCEPTED if ok else MISSION_ERROR, mtype)
            elif msg.current == CURRENT_ALTITUDE_CHANGE:
                self._ack(link, msg, MISSION_ACCEPTED, mtype)
            elif self._last_upload == (sender, msg.seq + 1):
                self._ack(link, msg, MISSION_ACCEPTED, mtype)   # our final ACK was lost
            else:
                link.stats.ignored += 1
            return
        if sender != self._upload.sender:
            self._ack(link, msg, MISSION_DENIED, mtype)
            return
        if mtype != M.MAV_MISSION_TYPE_MISSION:
            link.stats.ignored += 1
            return
        self._apply(self._upload.on_item(msg.seq, item_from(msg), self._clock.now()))

    def _guided_here(self, item: MissionItem) -> bool:
        if not item.is_global or validate_item(1, item) != MISSION_ACCEPTED:
            return False
        return self._modes.go_to(item.lat_deg, item.lon_deg) == M.MAV_RESULT_ACCEPTED

    # -- download, clear, set current ----------------------------------------------------------------
    def on_request_list(self, link: Link, msg: Any) -> None:
        mtype = getattr(msg, "mission_type", 0)
        if mtype != M.MAV_MISSION_TYPE_MISSION:
            count = 0                                     # no fence / rally stored
        else:
            if self._upload is not None:
                self._ack(link, msg, MISSION_DENIED, mtype)
                return
            count = self.mission.count
        self._links.send(link, M.MAVLink_mission_count_message(msg.get_srcSystem(), msg.get_srcComponent(),
                                                               count, mtype))

    def on_request(self, link: Link, msg: Any) -> None:
        """MISSION_REQUEST_INT / legacy MISSION_REQUEST: answered with MISSION_ITEM_INT."""
        mtype = getattr(msg, "mission_type", 0)
        item = self.mission.item_for_download(msg.seq) if mtype == M.MAV_MISSION_TYPE_MISSION else None
        if item is None:
            self._ack(link, msg, MISSION_INVALID_SEQUENCE, mtype)
            return
        current = 1 if msg.seq == self.mission.current_seq else 0
        self._links.send(link, M.MAVLink_mission_item_int_message(
            msg.get_srcSystem(), msg.get_srcComponent(), msg.seq, item.frame, item.command, current,
            item.autocontinue, item.param1, item.param2, item.param3, item.param4, item.x, item.y,
            item.z, mtype))

    def on_clear(self, link: Link, msg: Any) -> None:
        mtype = getattr(msg, "mission_type", 0)
        if mtype in (M.MAV_MISSION_TYPE_MISSION, M.MAV_MISSION_TYPE_ALL):
            self._upload = None
            self._modes.clear_mission()
            self.send_current()
        self._ack(link, msg, MISSION_ACCEPTED, mtype)

    def on_set_current(self, link: Link, msg: Any) -> None:
        if self.set_current(msg.seq):
            self.send_current()
