"""hil.sitl.telemetry: what the run records, fed real MAVLink 2 frames (packed, then parsed)."""
from autopilot.mavlink_wire import dialect as M
from hil.sitl.telemetry import Telemetry


def wire(sysid: int, compid: int, *msgs):
    """Pack msgs as sysid/compid and parse them back: messages with real headers."""
    mav = M.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    data = b"".join(m.pack(mav) for m in msgs)
    return M.MAVLink(None).parse_buffer(data)


def feed(tel: Telemetry, sysid: int, *msgs, compid: int = 1, wall_s: float = 0.0) -> None:
    for m in wire(sysid, compid, *msgs):
        tel.feed(m, wall_s)


def nvf(t_ms: int, name: str, value: float):
    return M.MAVLink_named_value_float_message(t_ms, name.encode(), value)


def test_heartbeat_mode_arming_and_others_ignored():
    tel = Telemetry()
    armed = M.MAV_MODE_FLAG_SAFETY_ARMED | M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    feed(tel, 1, M.MAVLink_heartbeat_message(11, 3, armed, 10, 4, 3), wall_s=12.5)
    feed(tel, 250, M.MAVLink_heartbeat_message(11, 3, 0, 4, 3, 3))          # the simulator's sysid
    feed(tel, 1, M.MAVLink_heartbeat_message(11, 3, 0, 4, 3, 3), compid=190)  # another component
    assert (tel.heartbeats, tel.armed, tel.mode, tel.last_heartbeat_wall_s) == (1, True, 10, 12.5)
    assert tel.messages == 2


def test_stamps_samples_legs_and_the_finish():
    tel = Telemetry()
    feed(tel, 1, nvf(1000, "psi_d_deg", 10.0), nvf(1000, "r_hat_dps", 0.125),
         M.MAVLink_nav_controller_output_message(0, 0, 10, 10, 100, 0, 0, 5.0),
         M.MAVLink_mission_current_message(2, 3, M.MISSION_STATE_ACTIVE, 1),
         M.MAVLink_nav_controller_output_message(0, 0, 10, 10, 100, 0, 0, -2.0),
         M.MAVLink_global_position_int_message(1500, 0, 0, 0, 0, 0, 0, 0, 0),
         M.MAVLink_mission_item_reached_message(2),
         M.MAVLink_global_position_int_message(1200, 0, 0, 0, 0, 0, 0, 0, 0),    # older: time never goes back
         M.MAVLink_mission_current_message(3, 3, M.MISSION_STATE_COMPLETE, 1),
         M.MAVLink_mission_item_reached_message(2))                              # a repeat keeps the first
    assert tel.nvf == {1.0: {"psi_d_deg": 10.0, "r_hat_dps": 0.125}}   # float32-exact values
    # a cross-track sample belongs to the leg announced before it, stamped with the newest time
    assert tel.xtrack == [(1.0, 5.0, 1), (1.0, -2.0, 2)]
    assert tel.current == [(1.0, 2), (1.5, 3)] and tel.last_t_s == 1.5 and tel.position_seen
    assert tel.reached == {2: 1.5} and tel.complete_t_s == 1.5
