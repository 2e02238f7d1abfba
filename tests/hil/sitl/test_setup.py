"""hil.sitl.setup: ports, the autopilot's config, the simulator's scenario file, the mission."""
import math
import socket
from pathlib import Path

import pytest
import yaml

from autopilot.configio import load_yaml
from autopilot.geo import LocalFrame
from autopilot.mavlink_wire import dialect as M
from hil.scenario import load_scenario
from hil.sitl.setup import (BASE_CONFIG, allocate_ports, autopilot_config, effective_controller, mission_items,
                            scenario_mapping)
from sim_bridge.scenario import SimScenario, load_sim_scenario

PRED = Path(__file__).resolve().parents[3] / "configs" / "scenarios" / "paper_prediction.yaml"


def test_ports_are_distinct_free_and_the_group_is_interface_local():
    a, b = allocate_ports(), allocate_ports()
    ports = [a.gcs_port, a.gcs2_port, a.nav_port, a.can_port]
    assert len(set(ports)) == 4
    for p in ports[:3]:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", p))                     # still free
    assert a.can_group.startswith("ff01::5349:544c:") and a.can_group != b.can_group


def test_controller_section_lays_scenario_then_overrides_over_the_base():
    sc = load_scenario(PRED, [("controller.guidance.prediction_steps", 7)])
    base = {"controller": {"preset": "default", "guidance": {"gain_per_m": 0.01}}}
    ctl = effective_controller(sc, base, {"heading": {"kp_per_s2": 0.2}})
    assert ctl["preset"] == "default" and ctl["guidance"]["gain_per_m"] == 0.01
    assert ctl["guidance"]["prediction_steps"] == 7 and ctl["heading"]["kp_per_s2"] == 0.2
    assert base == {"controller": {"preset": "default", "guidance": {"gain_per_m": 0.01}}}


def test_autopilot_config_carries_the_runs_links_origin_bus_and_dirs(tmp_path):
    sc = load_scenario(PRED)
    ports = allocate_ports()
    base = load_yaml(BASE_CONFIG)
    cfg = autopilot_config(sc, ports, tmp_path, {"preset": "paper"}, base)
    assert cfg["mavlink"]["links"] == [f"udpout:127.0.0.1:{ports.gcs_port}", f"udpin:127.0.0.1:{ports.gcs2_port}"]
    assert cfg["nav"]["url"] == f"udpin:127.0.0.1:{ports.nav_port}" and cfg["nav"]["clock"] == "sim"
    assert (cfg["nav"]["origin_lat_deg"], cfg["nav"]["origin_lon_deg"]) == (sc.origin.lat_deg, sc.origin.lon_deg)
    assert cfg["can"] == {"interface": "udp_multicast", "channel": ports.can_group, "port": ports.can_port,
                          "hop_limit": 0}
    assert cfg["controller"] == {"preset": "paper"} and cfg["state_dir"] == str(tmp_path / "state")
    assert base["mavlink"]["links"][0] == "udpout:127.0.0.1:14550"      # the base is not modified


def test_the_scenario_file_reads_back_in_the_simulator_unchanged(tmp_path):
    sc = load_scenario(PRED, [("seed", 4), ("environment.wind.speed_mps", 3.0)])
    path = tmp_path / "scenario.yaml"
    path.write_text(yaml.safe_dump(scenario_mapping(sc), sort_keys=False))
    sim = load_sim_scenario(path)
    for f in SimScenario.__dataclass_fields__:
        if f not in ("base_dir", "vessel"):          # the file names the vessel absolutely
            assert getattr(sim, f) == getattr(sc, f), f
    assert sim.vessel_path == sc.vessel_path


def test_mission_is_home_the_waypoints_and_a_run_out_beyond_reach():
    sc = load_scenario(PRED)
    frame = LocalFrame(sc.origin.lat_deg, sc.origin.lon_deg)
    items = mission_items(sc, frame, acceptance_radius_m=750.0)
    n = len(sc.waypoints)
    assert len(items) == 1 + n + 1
    home, first = items[0], items[1]
    assert (home.command, home.frame, home.z) == (M.MAV_CMD_NAV_WAYPOINT, M.MAV_FRAME_GLOBAL, 0.0)
    assert (home.x, home.y) == (first.x, first.y)                 # home = the path start
    local = [frame.to_local(it.x * 1e-7, it.y * 1e-7) for it in items[1:]]
    for (n_m, e_m), (wn, we) in zip(local, sc.waypoints):
        assert math.hypot(n_m - wn, e_m - we) < 0.02                  # degE7 ~ 1 cm
    ini = sc.initial
    start_gap = math.hypot(ini.north_m - sc.waypoints[0][0], ini.east_m - sc.waypoints[0][1])
    assert first.param2 == pytest.approx(max(1.2 * start_gap, 10.0)) and first.param2 > start_gap
    assert all(it.param2 == 0.0 and math.isnan(it.param4) for it in items[2:])
    # the run-out lies on the last leg's extension, farther than the ship gets in after_finish_s
    (n0, e0), (n1, e1) = sc.waypoints[-2], sc.waypoints[-1]
    rn, re = local[-1]
    along = ((rn - n1) * (n1 - n0) + (re - e1) * (e1 - e0)) / math.hypot(n1 - n0, e1 - e0)
    assert along > 750.0 + sc.after_finish_s * (ini.u_mps + 2.0)
    assert abs((rn - n1) * (e1 - e0) - (re - e1) * (n1 - n0)) / math.hypot(n1 - n0, e1 - e0) < 0.05


def test_no_run_out_when_the_run_ends_at_the_last_waypoint():
    sc = load_scenario(PRED, [("after_finish_s", 0.0)])
    items = mission_items(sc, LocalFrame(sc.origin.lat_deg, sc.origin.lon_deg), 750.0)
    assert len(items) == 1 + len(sc.waypoints)


def test_lockstep_and_hardware_in_the_loop_configs():
    from hil.scenario import load_scenario
    from hil.sitl.setup import BASE_CONFIG, allocate_ports, autopilot_config
    from autopilot.configio import load_yaml
    from pathlib import Path as _P
    sc = load_scenario(_P(__file__).resolve().parents[3] / "configs/scenarios/paper_prediction.yaml")
    base = load_yaml(BASE_CONFIG)
    ports = allocate_ports()
    free = autopilot_config(sc, ports, _P("/tmp/x"), {}, base)
    assert free.get("can_servo", {}).get("command_timing", "periodic") == "periodic"
    assert free["can"]["interface"] == "udp_multicast" and free["can"]["port"] == ports.can_port
    lock = autopilot_config(sc, ports, _P("/tmp/x"), {}, base, lockstep=True)
    assert lock["can_servo"]["command_timing"] == "on_step"
    hil = autopilot_config(sc, ports, _P("/tmp/x"), {}, base, hil_can="can0")
    assert hil["can"] == {"interface": "socketcan", "channel": "can0"}
    from autopilot.config import config_from_mapping
    assert config_from_mapping(lock, "lock").can_servo.command_timing == "on_step"


def test_a_held_start_does_not_go_stale_during_the_set_up():
    from hil.scenario import load_scenario
    from hil.sitl.setup import BASE_CONFIG, HELD_STALE_AFTER_S, allocate_ports, autopilot_config
    from autopilot.configio import load_yaml
    from pathlib import Path as _P
    sc = load_scenario(_P(__file__).resolve().parents[3] / "configs/scenarios/paper_prediction.yaml")
    base = load_yaml(BASE_CONFIG)
    assert base["nav"]["stale_after_s"] < HELD_STALE_AFTER_S
    assert autopilot_config(sc, allocate_ports(), _P("/tmp/x"), {}, base)["nav"]["stale_after_s"] == HELD_STALE_AFTER_S


def test_the_run_out_lies_beyond_a_last_turn_that_overshoots_and_rejoins():
    # a 45 deg turn after a 600 m leg does not fit at the least radius: the planned track
    # overshoots and rejoins the last leg kilometres beyond its waypoint, so a run-out placed
    # along the leg alone was passed 8 s after the final waypoint (the autopilot went to HOLD)
    from autopilot.control.path_controller import controller_config, planned_track
    from autopilot.types import Waypoint
    sc = load_scenario(PRED, [("waypoints", [[0.0, 0.0], [600.0, 0.0], [1400.0, 800.0]])])
    frame = LocalFrame(sc.origin.lat_deg, sc.origin.lon_deg)
    cfg = controller_config({"preset": "default"})

    def track_s(points):
        return planned_track(cfg, [Waypoint(n, e) for n, e in points]).waypoint_s

    plain = mission_items(sc, frame, 650.0)
    items = mission_items(sc, frame, 650.0, track_s)
    need = 650.0 + 2.0 * sc.after_finish_s * (sc.initial.u_mps + 2.0) + 100.0
    for its, enough in ((plain, False), (items, True)):
        pts = [frame.to_local(it.x * 1e-7, it.y * 1e-7) for it in its[1:]]
        s = track_s(pts)
        assert (s[-1] - s[-2] >= need - 1.0) is enough
