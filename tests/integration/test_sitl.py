"""Cross-process SITL (hil/sitl/): the autopilot and `sim-bridge sitl` as two processes.

The module's runs are links-lockstep (`hil run --links-lockstep`): the simulator steps only
when the autopilot's command for the sample has arrived over CAN, so the result does not
depend on the machine's load and is compared with the in-process lockstep run of the same
scenario (docs/sitl.md, "Lockstep over the links"). A third party on the run's CAN bus
decodes every ArrayCommand the autopilot sends. Ports and the CAN group come from
hil.sitl.allocate_ports (unique per call). One free-running run (at 15x) checks the
paced mode's start and stop.
"""
from __future__ import annotations

import math
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from autopilot import dronecan_wire as wire
from hil.lockstep import run_lockstep
from hil.metrics import score
from hil.report import write_run
from hil.scenario import load_scenario
from hil.sitl import SitlError, allocate_ports, run_sitl

pytestmark = pytest.mark.timeout(420)      # a lockstep run is load-independent in result, not in wall time

REPO = Path(__file__).resolve().parents[2]
SCENARIO = REPO / "configs" / "scenarios" / "paper_prediction.yaml"
TWO_LEGS = [("waypoints", [[0.0, 0.0], [1000.0, 0.0], [3000.0, 2000.0]]), ("duration_s", 900.0)]
# a short two-leg mission for the lockstep comparison (finish at ~565 s, then after_finish_s;
# 700 s leaves room for the turn design of the default preset, 1719 m turns since 2026-12-22)
SHORT = [("waypoints", [[0.0, 0.0], [600.0, 0.0], [1400.0, 800.0]]), ("duration_s", 700.0)]
SPEED = 15.0
AUTOPILOT_NODE_ID = 10


class ArrayCommandSniffer(threading.Thread):
    """Every ArrayCommand value the autopilot puts on the run's bus (unitless -1..1)."""

    def __init__(self, group: str, port: int) -> None:
        super().__init__(daemon=True)
        self.bus = wire.open_can_bus("udp_multicast", group, port, hop_limit=0)
        self.counters = wire.RxCounters()
        self.rx = wire.Receiver(0, lambda cid: (not cid.service and cid.source_node_id == AUTOPILOT_NODE_ID
                                                and cid.data_type_id == wire.DTID_ARRAY_COMMAND),
                                self.counters)
        self.values: list[tuple[int, float]] = []     # (command_type, value)
        self._halt = threading.Event()

    def run(self) -> None:
        while not self._halt.is_set():
            msg = self.bus.recv(0.05)
            if msg is None:
                continue
            got = self.rx.feed(msg, time.monotonic())
            if got is not None:
                self.values += [(c, v) for _a, c, v in wire.array_command_entries(got.payload)]

    def stop(self) -> None:
        self._halt.set()
        self.join(2.0)
        self.bus.close()


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """(links-lockstep result, its metrics, lockstep metrics, sniffer, out, lockstep result)
    of the short two-leg mission."""
    scenario = load_scenario(SCENARIO, SHORT)
    out = tmp_path_factory.mktemp("sitl")
    ports = allocate_ports()
    sniffer = ArrayCommandSniffer(ports.can_group, ports.can_port)
    sniffer.start()
    try:
        result = run_sitl(scenario, out, ports=ports, lockstep=True)
    finally:
        sniffer.stop()
    metrics = score(result)
    metrics["sitl"] = result.sitl
    write_run(result, metrics, out)
    lock_result = run_lockstep(scenario)
    return result, metrics, score(lock_result), sniffer, out, lock_result


def test_both_processes_start_and_stop_cleanly(runs):
    result, _m, _l, _s, out, _lr = runs
    s = result.sitl
    assert s["mode"] == "lockstep"
    assert s["exit_codes"] == {"autopilot": 0, "simulator": 0}
    assert (out / "autopilot.log").stat().st_size > 0 and (out / "sim.log").stat().st_size > 0
    ctl = s["autopilot_control"]                     # the autopilot's shutdown line was written
    loop = s["simulator_loop"]
    assert ctl is not None and ctl["late"] == 0 and ctl["gaps"] == 0, ctl   # lockstep: no step skipped
    # every sample on the control grid got its own command, none timed out
    # (the last sample may go out as the run is stopped, unanswered)
    assert loop["samples"] - 1 <= loop["answered"] <= loop["awaited"] == loop["samples"], loop
    assert loop["answered"] > 2500 and loop["missed"] == 0, loop
    assert s["nav_send_errors"] == 0
    assert s["servo_node"]["commands_rejected"] == 0 and s["servo_node"]["timeouts"] == 0
    tlog = out / s["tlog"]
    assert tlog.stat().st_size > 50_000               # every message in and out


def test_boat_follows_the_mission(runs):
    # was xfail on main: the reached count was taken from a free-running run at 15x, where on a
    # loaded host the servo failsafe (Status judged on the lagging control clock: 'moved 2 deg
    # in 0.1 s') put AUTO to HOLD before the waypoints (docs/sitl.md, "Limits"); in lockstep
    # every MISSION_ITEM_REACHED comes at the sample's time
    result, m, lock, _s, _out, _lr = runs
    assert m["waypoints_reached"] == m["waypoints_total"] == lock["waypoints_reached"] == 2 and m["finished"]
    assert result.sitl["reached"].keys() >= {"1", "2", "3"}
    assert m["straight_legs_scored"] == lock["straight_legs_scored"]
    # the run ends after_finish_s after the last waypoint, on the simulator's time base
    t = result.track["t_s"]
    finish = result.sitl["finish_t_s"]
    assert t[-1] == pytest.approx(finish + result.scenario.after_finish_s, abs=0.3)
    # the finish (the final waypoint's normal line crossed) is the same instant within a few
    # seconds: measured 543.5 vs 544.1 s after the planned-track scoring merge (design then
    # 1432 m), 563.2 vs 564.7 s with the 1719 m design and 0.1 rad/s heading loop (2026-12-22)
    assert m["sim_time_s"] == pytest.approx(lock["sim_time_s"], abs=2.5)


def test_rudder_over_can_never_beyond_35_deg(runs):
    result, _m, _l, sniffer, _out, _lr = runs
    values = [v for c, v in sniffer.values if c == wire.COMMAND_TYPE_UNITLESS]
    # on_step: one command per control step (and amidships at the end), never a periodic one
    steps = result.sitl["simulator_loop"]["answered"]
    assert steps <= len(values) <= steps + 40
    assert all(math.isfinite(v) for v in values)
    peak_deg = max(abs(v) for v in values) * 35.0     # unitless: fraction of the 35 deg full angle
    assert peak_deg <= 35.0 + 1e-9
    assert peak_deg > 20.0                            # the turns drive it hard: a real check
    assert max(abs(result.track["rudder_deg"])) <= 35.0 + 1e-9
    assert sniffer.counters.malformed == 0


def test_each_sample_gets_the_command_computed_from_it(runs):
    # an off-by-one match (the command of sample k-1 applied after sample k) would lag the
    # command ramp out of the start by a step, 0.4-0.5 deg in the first second; the wire's
    # quantisation (float16 rudder, cm/s velocities in the sideslip, 1e-7 deg positions)
    # moves the command by 0.02-0.05 deg there (the arranged transient passes psi_d's small
    # differences to the rudder at Kp / b0 = 19 deg per deg, where the rate limit hid them)
    result, _m, _l, _s, _out, lock_result = runs
    t, cmd, lock_cmd = result.track["t_s"], result.track["rudder_cmd_deg"], lock_result.track["rudder_cmd_deg"]
    early = t < 1.0
    assert early.sum() == 10
    aligned = abs(cmd[early] - lock_cmd[:10])
    shifted = abs(cmd[early][1:] - lock_cmd[:9])      # as if matched to the sample before
    assert aligned.max() < 0.1
    assert shifted.min() > 0.3
    assert max(abs(result.track["north_m"][early] - lock_result.track["north_m"][:10])) < 1e-3


@pytest.mark.parametrize("key, rel", [
    # measured |links-lockstep - lockstep| on this mission and the two-leg one (docs/sitl.md):
    # float16 command and Status, MAVLink's 1e-7 deg positions, cm/s velocities; y_e from
    # telemetry sampled at 50 Hz of wall time (psi_d, r_hat, f_hat from the control log);
    # bounds about twice that
    ("max_overshoot_m", 0.02),
    ("xte_rms_m", 0.03),
    ("xte_max_m", 0.02),
    ("rudder_rms_deg", 0.01),
    ("teef", 0.05),
    # TEER: r_hat from the autopilot's control log, one row per control step (before it,
    # telemetry at 50 Hz of wall time gave +52 %, and the run-out item reached early sent
    # the autopilot to HOLD for the last 50 s): measured -2.8 %
    ("teer", 0.06),
    ("track.turn_dev_max_m", 0.02),    # the planned track's scores (hil.track_metrics)
    ("track.corner_cut_max_m", 0.02),
])
def test_links_lockstep_agrees_with_lockstep(runs, key, rel):
    _r, m, lock, _s, _out, _lr = runs
    if key.startswith("track."):
        key, m, lock = key[len("track."):], m["track"], lock["track"]
    if lock[key] is None:          # a metric the mission has no samples for (no straight left
        assert m[key] is None      # between two planned turns): both runners say so
        return
    assert m[key] == pytest.approx(lock[key], rel=rel), (key, m[key], lock[key])


def test_a_run_that_ends_at_duration_s_stops_cleanly(tmp_path):
    # the simulator ends by itself at duration_s; the run waits for that instead of
    # interrupting its exit (which used to end it with -2, "did not stop cleanly")
    scenario = load_scenario(SCENARIO, TWO_LEGS + [("duration_s", 60.0)])
    result = run_sitl(scenario, tmp_path, speed=SPEED)
    assert result.sitl["exit_codes"] == {"autopilot": 0, "simulator": 0}
    assert not result.finished and result.sitl["finish_t_s"] is None
    assert result.track["t_s"][-1] == pytest.approx(60.0, abs=0.3)


def test_a_dying_simulator_is_named_with_its_log(tmp_path):
    # an environment key the simulator does not know: it exits 2 at start-up
    scenario = load_scenario(SCENARIO, TWO_LEGS + [("environment.wind.no_such_key", 1.0)])
    with pytest.raises(SitlError, match=r"simulator exited with code 2.*sim\.log"):
        run_sitl(scenario, tmp_path, speed=SPEED, startup_timeout_s=20.0)


def _children_with(marker: str) -> list[int]:
    """pids of processes whose command line names marker (this test's own out dir)."""
    pids = []
    for proc in Path("/proc").iterdir():
        if proc.name.isdigit():
            try:
                if marker in (proc / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace"):
                    pids.append(int(proc.name))
            except OSError:
                continue
    return pids


def test_a_dead_autopilot_is_reported_and_the_run_stops(tmp_path):
    # issue 9, defect 3: the orchestrator names the dead child and stops the other one
    import os
    import signal

    out = tmp_path / "run"
    marker = str(out / "autopilot.yaml")
    killed: list[float] = []

    def kill_autopilot_when_sailing() -> None:
        end = time.monotonic() + 60.0
        while time.monotonic() < end and not killed:
            time.sleep(0.2)
            if (out / "autopilot.log").exists() and "mode AUTO" in (out / "autopilot.log").read_text(errors="replace"):
                time.sleep(1.0)
                for pid in _children_with(marker):          # the run's own autopilot child
                    os.kill(pid, signal.SIGKILL)
                    killed.append(time.monotonic())

    scenario = load_scenario(SCENARIO, TWO_LEGS)
    killer = threading.Thread(target=kill_autopilot_when_sailing, daemon=True)
    killer.start()
    with pytest.raises(SitlError, match=r"autopilot exited with code -9.*autopilot\.log"):
        run_sitl(scenario, out, speed=SPEED, startup_timeout_s=30.0)
    t_raised = time.monotonic()
    killer.join(5.0)
    assert killed and t_raised - killed[0] < 3.0                 # seen within the 1 s check
    assert _children_with(str(out)) == []                        # the simulator was stopped too


def test_hil_sitl_waits_for_a_ground_station_that_uploads_arms_and_sees_the_ship_move(tmp_path):
    # section 3 of issue 10: `hil sitl` keeps both processes up for a ground station of one's
    # own; here the project's pymavlink client plays it over the real ports
    import signal
    import subprocess
    import sys

    from autopilot.geo import LocalFrame
    from autopilot.mavlink_wire import dialect as M
    from hil.gcs import GroundStation, home_item, mission_item, e7

    port = allocate_ports().gcs_port
    proc = subprocess.Popen([sys.executable, "-m", "hil.cli", "sitl", "--scenario", str(SCENARIO),
                             "--speed", "20", "--gcs-port", str(port), "--out", str(tmp_path / "live")],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    positions: list[tuple[int, int, int]] = []

    def record(msg, _wall):
        if msg.get_type() == "GLOBAL_POSITION_INT" and msg.get_srcSystem() == 1:
            positions.append((msg.time_boot_ms, msg.lat, msg.lon))

    try:
        with GroundStation(f"udpin:127.0.0.1:{port}", target_sysid=1, on_message=record) as gcs:
            assert gcs.wait_heartbeat(40.0) is not None
            gcs.pump(3.0)
            held = {(lat, lon) for _t, lat, lon in positions}
            assert len(held) == 1                                           # held at its initial state
            assert positions[-1][0] - positions[0][0] > 1000                # on a live clock
            frame = LocalFrame(38.60, 121.90)                                # the scenario's origin
            a, b = frame.to_geodetic(0.0, 0.0), frame.to_geodetic(2000.0, 0.0)
            items = [home_item(*a)] + [mission_item(M.MAV_CMD_NAV_WAYPOINT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                                                    (0.0, r, 0.0, float("nan")), e7(lat), e7(lon), 0.0)
                                       for (lat, lon), r in ((a, 150.0), (b, 0.0))]
            assert gcs.upload_mission(items) == M.MAV_MISSION_ACCEPTED
            gcs.arm()
            gcs.set_mode("AUTO")
            n0 = len(positions)
            gcs.pump(8.0)                                                    # ~160 s of ship time at 20x
            t, lat, lon = positions[-1]
            assert len(positions) > n0 and t - positions[n0][0] > 20_000
            north, _east = frame.to_local(lat * 1e-7, lon * 1e-7)
            assert north > 150.0                                             # 7.2 m/s northward
    finally:
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=30)
    assert proc.returncode == 0, out
    assert f"udp 127.0.0.1:{port}" in out and "38.600000 121.900000" in out and "mavproxy.py" in out
    assert "armed in AUTO: time runs" in out


def test_the_autopilot_logs_every_control_step(runs):
    # autopilot/control_log.py: one row per AUTO step on the control grid, what the scoring
    # takes psi_d, r_hat and f_hat from (hil.sitl.merge)
    from autopilot.control_log import read_control_log
    result, _m, _l, _s, out, _lr = runs
    (path,) = out.glob("control-*.csv")
    log = read_control_log(path)
    t = np.array(log["t_s"])
    assert set(log["mode"]) == {"AUTO"}
    assert np.allclose(np.diff(t), 0.1)
    assert t[-1] - 0.1 >= result.track["t_s"][-1] - 1e-6      # covers the scored span


def test_rudder_reserve_replans_over_the_links_as_in_one_process(tmp_path):
    """The autopilot process re-plans the same turn as the in-process lockstep (heavy_weather,
    the harder sea, seed 5 mission 2: tests/hil/test_track_metrics.py), logs it, and the
    SITL scoring replays it: the same re-plan and track metrics within a few per cent."""
    from autopilot.configio import parse_sets
    from hil.missions import MissionSetParams, generate_missions, mission_overrides

    m = generate_missions(MissionSetParams(count=3, seed=5, legs_min=2, legs_max=3))[2]
    scenario = load_scenario(REPO / "configs" / "scenarios" / "track_hard.yaml",
                             parse_sets(mission_overrides(m) + ["controller.preset=heavy_weather"]))
    result = run_sitl(scenario, tmp_path / "out", lockstep=True)
    lock = run_lockstep(scenario)
    assert "turn re-plan: " in (tmp_path / "out" / "autopilot.log").read_text()
    assert [(r.index, round(r.scale, 2)) for r in result.turn_replans] == \
        [(r.index, round(r.scale, 2)) for r in lock.turn_replans] != []
    for a, b in zip(result.turn_replans, lock.turn_replans):
        assert a.s_m == pytest.approx(b.s_m, abs=20.0)
    # the ground station was told, naming the mission item and the radii: item k + 1 is the
    # scenario's waypoint k (item 0 is home), the controller's path index k
    texts = [text for _t, sev, text in result.sitl["statustexts"] if sev == 5]
    assert texts == [f"Turn #{r.index + 1} widened R{r.before_radius_m:.0f}->{r.radius_m:.0f}m: rudder reserve"
                     for r in result.turn_replans]
    ms, ml = score(result)["track"], score(lock)["track"]
    assert ms["passed_in_order"] and ml["passed_in_order"]
    assert ms["mission_time_s"] == pytest.approx(ml["mission_time_s"], rel=0.01)
    assert ms["turn_dev_max_m"] == pytest.approx(ml["turn_dev_max_m"], rel=0.05, abs=1.0)
