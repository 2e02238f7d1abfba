"""MAVProxy, a real ground station, against the autopilot process over loopback UDP.

MAVProxy runs as a child process reading its commands from a stdin pipe; each command
is typed when its output says the step before is done (`--cmd` runs before a vehicle is
known, `--non-interactive` reads no commands: observed with MAVProxy 1.8.75). Only the `wp`, `param` and `mode` modules are loaded (no `terrain` downloads, no
GUI), with `--no-state` and HOME in tmp_path so no `~/.mavinit.scr` runs.

An independent pymavlink client on a third vehicle link checks what the vehicle holds;
the kinematic feeder of vehicle_harness gives it a position (home = first fix = the
file's home line), which AUTO needs. Real time, bounded by pytest-timeout.
"""
from __future__ import annotations

import math
import os
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))   # --import-mode=importlib: helpers beside the tests
from vehicle_harness import HOME, Client, Feeder, VehicleProcess, free_udp_port, offset  # noqa: E402

pytestmark = pytest.mark.timeout(90)

try:
    import MAVProxy  # noqa: F401
    MAVPROXY_MISSING: str | None = None
except ImportError as _err:   # only this skips; anything else MAVProxy does wrong fails
    MAVPROXY_MISSING = f"MAVProxy cannot be imported ({_err}); pip install MAVProxy"

MAV_CMD_NAV_WAYPOINT = 16
MAV_CMD_NAV_RETURN_TO_LAUNCH = 20
MAV_CMD_DO_CHANGE_SPEED = 178


class Mavproxy:
    """`python -m MAVProxy.mavproxy` as a child process driven through its stdin pipe.

    Args:
        port: UDP port MAVProxy listens on (the vehicle's `udpout:` link sends there).
        tmp: folder for HOME and the working directory.
    """

    def __init__(self, port: int, tmp: Path) -> None:
        home = tmp / "mavproxy-home"
        home.mkdir(exist_ok=True)
        env = dict(os.environ, HOME=str(home), PYTHONUNBUFFERED="1", MAVLINK20="1")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "MAVProxy.mavproxy", f"--master=udpin:127.0.0.1:{port}",
             "--no-state", "--default-modules=wp,param,mode"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            cwd=home, env=env)
        self.lines: list[str] = []
        self._mark = 0                        # expect() searches lines from here on
        self._sent = 0                        # first line printed after the last send()
        self._cond = threading.Condition()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            with self._cond:
                self.lines.append(line.rstrip("\n"))
                self._cond.notify_all()
        with self._cond:
            self._cond.notify_all()

    def send(self, command: str) -> None:
        """Type one command; later expect() calls only see output printed after it."""
        with self._cond:
            self._mark = self._sent = len(self.lines)
        assert self.proc.stdin is not None
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()

    def expect(self, pattern: str, timeout_s: float = 10.0, since_send: bool = False) -> re.Match:
        """Wait for a line matching pattern (searched: prompts stay in the lines).

        Args:
            pattern: regular expression. timeout_s: real-time limit [s].
            since_send: search from the last send() instead of after the previous match
                (for lines whose order against other output is not fixed).
        Raises:
            AssertionError: not seen in time (the message shows MAVProxy's output).
        """
        rx = re.compile(pattern)
        end = time.monotonic() + timeout_s
        with self._cond:
            if since_send:
                self._mark = self._sent
            while True:
                for i in range(self._mark, len(self.lines)):
                    m = rx.search(self.lines[i])
                    if m is not None:
                        self._mark = i + 1
                        return m
                self._mark = len(self.lines)
                left = end - time.monotonic()
                if left <= 0 or self.proc.poll() is not None:
                    raise AssertionError(f"MAVProxy never printed /{pattern}/; its output:\n"
                                         + "\n".join(self.lines[-40:]))
                self._cond.wait(min(left, 0.2))

    def output(self) -> str:
        with self._cond:
            return "\n".join(self.lines)

    def close(self) -> int:
        """Close stdin (MAVProxy then exits with code 1, its normal end) and wait."""
        if self.proc.poll() is None:
            try:
                assert self.proc.stdin is not None
                self.proc.stdin.close()
                self.proc.wait(10)
            except (OSError, subprocess.TimeoutExpired):
                self.proc.kill()
                self.proc.wait(5)
        self._reader.join(2.0)
        return self.proc.returncode


def write_wpl(path: Path) -> list[tuple]:
    """A QGC WPL 110 mission: home line, 6 waypoints, DO_CHANGE_SPEED, RTL.

    Returns the rows (seq, current, frame, command, p1..p4, lat, lon, alt, autocontinue)
    as written. Waypoint 3 has yaw NaN (must survive), waypoint 2 its own radius.
    """
    rows: list[tuple] = [(0, 1, 0, MAV_CMD_NAV_WAYPOINT, 0.0, 0.0, 0.0, 0.0, HOME[0], HOME[1], 0.0, 1)]
    for i in range(1, 7):
        lat, lon = offset(HOME[0], HOME[1], 250.0 * i, 150.0 * (i % 2))
        radius = 35.0 if i == 2 else 0.0
        yaw = math.nan if i == 3 else 0.0
        rows.append((i, 0, 3, MAV_CMD_NAV_WAYPOINT, 0.0, radius, 0.0, yaw, round(lat, 8), round(lon, 8),
                     5.0 + i, 1))
    rows.append((7, 0, 2, MAV_CMD_DO_CHANGE_SPEED, 1.0, 3.5, -1.0, 0.0, 0.0, 0.0, 0.0, 1))
    rows.append((8, 0, 2, MAV_CMD_NAV_RETURN_TO_LAUNCH, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1))
    text = ["QGC WPL 110"]
    for r in rows:
        seq, cur, frame, cmd, p1, p2, p3, p4, lat, lon, alt, auto = r
        text.append("\t".join([str(seq), str(cur), str(frame), str(cmd)]
                              + [f"{v:.8f}" for v in (p1, p2, p3, p4, lat, lon)] + [f"{alt:.6f}", str(auto)]))
    path.write_text("\n".join(text) + "\n")
    return rows


def read_wpl(path: Path) -> list[list[float]]:
    """The numeric columns of a QGC WPL 110 file (header checked)."""
    lines = path.read_text().splitlines()
    assert lines[0].strip() == "QGC WPL 110", lines[0]
    return [[float(v) for v in line.split()] for line in lines[1:] if line.strip()]


def same(a: float, b: float, tol: float = 0.0) -> bool:
    return (math.isnan(a) and math.isnan(b)) or abs(a - b) <= tol


@pytest.fixture
def station(tmp_path):
    """Vehicle (links: MAVProxy, feeder monitor, checker), feeder, checker client, MAVProxy."""
    if MAVPROXY_MISSING:
        print(f"skipping: {MAVPROXY_MISSING}")
        pytest.skip(MAVPROXY_MISSING)
    v = VehicleProcess(tmp_path)
    checker_port = free_udp_port()
    v.extra = {"mavlink": {"links": [f"udpout:127.0.0.1:{v.gcs_port}", f"udpin:127.0.0.1:{v.gcs2_port}",
                                     f"udpout:127.0.0.1:{checker_port}"]}}
    checker = Client(checker_port)
    mavproxy = Mavproxy(v.gcs_port, tmp_path)     # bound before the vehicle's first heartbeat
    v.start()
    feeder = Feeder(v.nav_port, v.gcs2_port, speed_mps=20.0, sim_dt_s=0.5, real_dt_s=0.05)
    feeder.start()
    try:
        mavproxy.expect(r"online system 1\b", 20.0)
        checker.wait_heartbeat()                  # udpin: learns the vehicle's address
        yield v, mavproxy, checker, feeder
    finally:
        rc_mavproxy = mavproxy.close()
        checker.close()
        feeder.stop()
        rc = v.stop()
    assert rc_mavproxy == 1, mavproxy.output()[-3000:]   # closing stdin: MAVProxy's normal exit
    assert rc == 0, v.log_text()[-3000:]


def test_wp_load_gives_vehicle_exactly_the_file(station, tmp_path):
    v, mavproxy, checker, _feeder = station
    rows = write_wpl(tmp_path / "mission.waypoints")
    mavproxy.send(f"wp load {tmp_path / 'mission.waypoints'}")
    mavproxy.expect(r"Loaded 9 waypoints from")
    mavproxy.expect(r"Sent all 9 waypoints", 15.0)
    mavproxy.expect(r"Got MISSION_ACK: TYPE_MISSION: ACCEPTED", 5.0)

    # the vehicle, asked by an independent client, holds exactly what MAVProxy sent:
    # lat/lon as int(deg * 1e7) (MAVProxy truncates), frames, params (NaN yaw), z, autocontinue
    got = checker.download_mission()
    assert len(got) == len(rows) == 9
    for r, m in zip(rows, got):
        seq, _cur, frame, cmd, p1, p2, p3, p4, lat, lon, alt, auto = r
        sent_x = int(lat * 1e7) if cmd == MAV_CMD_NAV_WAYPOINT else int(lat)
        sent_y = int(lon * 1e7) if cmd == MAV_CMD_NAV_WAYPOINT else int(lon)
        assert (m.seq, m.frame, m.command, m.x, m.y, m.autocontinue) == \
            (seq, frame, cmd, sent_x, sent_y, auto), m
        assert abs(m.x - round(lat * 1e7)) <= 1 and abs(m.y - round(lon * 1e7)) <= 1
        assert all(same(a, b) for a, b in zip((m.param1, m.param2, m.param3, m.param4, m.z),
                                               (p1, p2, p3, p4, alt))), m
        assert m.mission_type == 0
    assert math.isnan(got[3].param4) and got[2].param2 == 35.0
    assert [m.current for m in got] == [0, 1, 0, 0, 0, 0, 0, 0, 0]       # current item 1
    mc = checker.recv("MISSION_CURRENT", 3.0)
    assert mc is not None and (mc.seq, mc.total) == (1, 8)                # total excludes home

    # MAVProxy's own download (`wp save` lists and writes the file) gives the file back
    mavproxy.send(f"wp save {tmp_path / 'back.waypoints'}")
    mavproxy.expect(r"Saved 9 waypoints to", 15.0)
    back = read_wpl(tmp_path / "back.waypoints")
    assert len(back) == 9
    for r, b in zip(rows, back):
        assert b[0] == r[0] and b[2:4] == [r[2], r[3]] and b[11] == r[11], (r, b)
        assert all(same(x, y) for x, y in zip(b[4:8], r[4:8])), (r, b)           # params exactly
        # pymavlink's mavwp writer prints "%f" (6 decimals): 0.5e-6 deg rounding + 1e-7 truncation
        assert same(b[8], r[8], 6e-7) and same(b[9], r[9], 6e-7), (r, b)
        assert b[10] == pytest.approx(r[10]), (r, b)
    assert "Mission received: 8 items" in " ".join(m.text for m in checker.seen
                                                    if m.get_type() == "STATUSTEXT")


def test_param_set_and_fetch(station):
    _v, mavproxy, checker, _feeder = station
    mavproxy.expect(r"Received \d+ parameters", 15.0)          # MAVProxy fetches the list itself
    mavproxy.send("param fetch WP_RADIUS")
    old = float(mavproxy.expect(r"WP_RADIUS = ([-0-9.]+)").group(1))
    new = old + 111.0
    checker.drain()
    mavproxy.send(f"param set WP_RADIUS {new:g}")
    # the vehicle broadcasts the value in effect on every link: the checker sees the new one
    pv = checker.recv("PARAM_VALUE", 5.0, lambda m: m.param_id == "WP_RADIUS")
    assert pv is not None and pv.param_value == pytest.approx(new) and pv.param_type == 9
    mavproxy.send("param fetch WP_RADIUS")
    assert float(mavproxy.expect(r"WP_RADIUS = ([-0-9.]+)").group(1)) == pytest.approx(new)

    # an INT32 parameter: MAVProxy sends a plain float for an ArduPilot vehicle; C-cast back
    mavproxy.send("param fetch GUID_PRED_N")
    n_old = float(mavproxy.expect(r"GUID_PRED_N = ([-0-9.]+)").group(1))
    n_new = 3 if n_old != 3 else 4
    mavproxy.send(f"param set GUID_PRED_N {n_new}")
    pv = checker.recv("PARAM_VALUE", 5.0, lambda m: m.param_id == "GUID_PRED_N")
    assert pv is not None and (pv.param_value, pv.param_type) == (float(n_new), 6)
    mavproxy.send("param fetch GUID_PRED_N")
    assert float(mavproxy.expect(r"GUID_PRED_N = ([-0-9.]+)").group(1)) == n_new

    # a value the config refuses: MAVProxy reports the failure, the old value stays
    mavproxy.send("param set WP_RADIUS -5")
    mavproxy.expect(r"Failed to set WP_RADIUS to -5", 10.0)
    assert checker.param_get("WP_RADIUS") == pytest.approx(new)


def test_mode_hold_and_auto(station, tmp_path):
    _v, mavproxy, checker, _feeder = station
    write_wpl(tmp_path / "mission.waypoints")
    mavproxy.send(f"wp load {tmp_path / 'mission.waypoints'}")
    mavproxy.expect(r"Got MISSION_ACK: TYPE_MISSION: ACCEPTED", 15.0)
    end = time.monotonic() + 10.0                 # AUTO needs a position: wait for the feeder's
    while time.monotonic() < end and checker.recv("GLOBAL_POSITION_INT", 0.5) is None:
        pass

    def heartbeat_mode(expected: int) -> int:
        hb = checker.recv("HEARTBEAT", 3.0, lambda m: m.get_srcComponent() == 1 and m.custom_mode == expected)
        return -1 if hb is None else hb.custom_mode

    mavproxy.send("mode AUTO")
    mavproxy.expect(r"Got COMMAND_ACK: DO_SET_MODE: ACCEPTED")
    assert heartbeat_mode(10) == 10
    mavproxy.expect(r"Mode AUTO", 5.0, since_send=True)   # named from the heartbeat (Rover table)
    mc = checker.recv("MISSION_CURRENT", 3.0, lambda m: m.mission_mode == 1)
    assert mc is not None and (mc.seq, mc.total) == (1, 8)

    mavproxy.send("mode HOLD")
    mavproxy.expect(r"Got COMMAND_ACK: DO_SET_MODE: ACCEPTED")
    assert heartbeat_mode(4) == 4
    mavproxy.expect(r"Mode HOLD", 5.0, since_send=True)

    mavproxy.send("mode MANUAL")
    mavproxy.expect(r"Got COMMAND_ACK: DO_SET_MODE: ACCEPTED")
    assert heartbeat_mode(0) == 0
    mavproxy.expect(r"Mode MANUAL", 5.0, since_send=True)
