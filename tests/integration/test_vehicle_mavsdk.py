"""The autopilot process against MAVSDK-Python (its own C++ MAVLink stack) over loopback UDP.

MAVSDK uploads a 6-waypoint QGroundControl .plan (its importer prepends the planned home
as item 0 for an ArduPilot vehicle), downloads it back identical, arms, starts the
mission and sees every item reached; it reads and sets parameters (float and int).
Position comes from the kinematic feeder of vehicle_harness (straight to the current
item; not a ship model) at 10x real time. MAVSDK calls block without a deadline, so
each runs in a worker thread with one.
"""
from __future__ import annotations

import concurrent.futures
import json
import math
import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))   # --import-mode=importlib: helpers beside the tests
from vehicle_harness import HOME, Feeder, VehicleProcess, mission_items, write_plan  # noqa: E402

mavsdk = pytest.importorskip("mavsdk")
from autopilot.control.path_controller import controller_config  # noqa: E402
from mavsdk import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.plugins.action import Action  # noqa: E402
from mavsdk.plugins.mission_raw import MissionRaw  # noqa: E402
from mavsdk.plugins.param import Param  # noqa: E402

pytestmark = pytest.mark.timeout(90)

_pool = concurrent.futures.ThreadPoolExecutor(max_workers=2)


def call(fn, *args, timeout_s: float = 15.0):
    """Run a blocking MAVSDK call with a deadline."""
    return _pool.submit(fn, *args).result(timeout=timeout_s)


def same(a, b) -> bool:
    def feq(x, y):
        return (math.isnan(x) and math.isnan(y)) or x == y
    return (a.seq == b.seq and a.command == b.command and a.frame == b.frame and a.x == b.x and a.y == b.y
            and feq(a.z, b.z) and a.autocontinue == b.autocontinue and a.mission_type == b.mission_type
            and all(feq(getattr(a, f"param{i}"), getattr(b, f"param{i}")) for i in range(1, 5)))


def test_mavsdk_plan_upload_download_start_params(tmp_path):
    v = VehicleProcess(tmp_path).start()
    items = mission_items(6)
    feeder = Feeder(v.nav_port, v.gcs2_port, start=HOME, speed_mps=20.0, sim_dt_s=0.5, real_dt_s=0.025)
    feeder.waypoints = {i: (it["lat"], it["lon"]) for i, it in enumerate(items)}
    feeder.start()
    mavsdk.log_subscribe(lambda *a: None)
    drone = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        drone.add_any_connection(f"udpin://127.0.0.1:{v.gcs_port}")
        system = call(drone.first_autopilot, 15.0, timeout_s=20.0)
        assert system is not None, "MAVSDK found no autopilot"
        mission = MissionRaw(system)
        param = Param(system)
        action = Action(system)
        time.sleep(1.0)                  # AUTOPILOT_VERSION exchange, home from the first fix

        plan = write_plan(tmp_path / "six.plan", items)
        imported = call(mission.import_qgroundcontrol_mission, str(plan))
        up = imported.mission_items
        assert len(up) == 7, "MAVSDK prepends home for an ArduPilot vehicle"
        call(mission.upload_mission, up)
        down = call(mission.download_mission)
        assert len(down) == 7
        mismatch = [(str(a), str(b)) for a, b in zip(up, down) if not same(a, b)]
        assert not mismatch, mismatch

        # parameters: float and int (ArduPilot dialect: C-cast integers)
        default_radius = controller_config({}).guidance.acceptance_radius_m
        assert call(param.get_param_float, "WP_RADIUS") == pytest.approx(default_radius)
        call(param.set_param_float, "WP_RADIUS", 600.0)
        assert call(param.get_param_float, "WP_RADIUS") == pytest.approx(600.0)
        n = call(param.get_param_int, "GUID_PRED_N")
        call(param.set_param_int, "GUID_PRED_N", n + 1)
        assert call(param.get_param_int, "GUID_PRED_N") == n + 1

        progress: list[tuple[int, int]] = []
        mission.subscribe_mission_progress(lambda p, *_: progress.append((p.current, p.total)))
        call(action.arm)
        call(mission.start_mission)
        end = time.monotonic() + 40
        while time.monotonic() < end and feeder.reached[-1:] != [6]:
            time.sleep(0.1)
        assert feeder.reached == [1, 2, 3, 4, 5, 6], (feeder.reached, feeder.texts)
        time.sleep(0.5)
        assert progress and progress[-1][0] >= 6, progress
    finally:
        drone.destroy()
        feeder.stop()
        rc = v.stop()
    assert rc == 0, v.log_text()[-3000:]
    assert (tmp_path / "state" / "params.json").exists()
    saved = json.loads((tmp_path / "state" / "params.json").read_text())
    assert saved["WP_RADIUS"] == pytest.approx(600.0)
