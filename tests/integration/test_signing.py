"""MAVLink 2 signing over the real links (issue 9 section 3; docs/mavlink.md "Signing").

The autopilot process has `mavlink.signing: {key_file, required: true}`. The key holder is
the project's ground-station client with pymavlink signing on (vehicle_harness.Client on the
first link, link id 1), or MAVProxy after `signing setup PASSPHRASE`. The attacker sends
raw datagrams to the vehicle's second link (`udpin`) as the key holder's sysid/compid:
unsigned MAVLink 2, MAVLink 1, signed with the wrong key, a captured frame replayed (also
right after a SIGKILL and restart), and a poisoned timestamp. The vehicle's answer is read
by the key holder (HEARTBEAT mode and armed flag, mission download, parameter read) and
from the signing counters it logs at exit. Real time, bounded by pytest-timeout.
"""
from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from autopilot.links.mavlink.signing import TIMESTAMP_MAX, passphrase_key, wall_timestamp
from autopilot.mavlink_wire import dialect as M

sys.path.insert(0, str(Path(__file__).parent))   # --import-mode=importlib: helpers beside the tests
from vehicle_harness import Client, VehicleProcess, as_mission, free_udp_port, mission_items  # noqa: E402

pytestmark = pytest.mark.timeout(120)

PASSPHRASE = "sea-trials-2025"     # one word: MAVProxy splits its command line at spaces
KEY = passphrase_key(PASSPHRASE)
WRONG_KEY = passphrase_key("guessed")
GCS = (255, 190)
LINK_ID = 1                   # the key holder's signing link id
HOLD, MANUAL = 4, 0
ARMED = M.MAV_MODE_FLAG_SAFETY_ARMED


class Sink:
    def __init__(self) -> None:
        self.frames: list[bytes] = []

    def write(self, buf: bytes) -> None:
        self.frames.append(bytes(buf))


def packer(key: bytes | None, timestamp: int | None = None, link_id: int = LINK_ID) -> tuple[M.MAVLink, Sink]:
    """A MAVLink encoder as the key holder's sysid/compid (signing with `key`, if given)."""
    sink = Sink()
    mav = M.MAVLink(sink, srcSystem=GCS[0], srcComponent=GCS[1])
    if key is not None:
        mav.signing.secret_key, mav.signing.sign_outgoing, mav.signing.link_id = key, True, link_id
        mav.signing.timestamp = wall_timestamp(time.time()) if timestamp is None else timestamp
    return mav, sink


class Attacker:
    """Raw datagrams to the vehicle's udpin link; keeps what the vehicle sends back."""

    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.dest = ("127.0.0.1", port)
        self.parser = M.MAVLink(None)
        self.parser.robust_parsing = True
        self.received: list = []

    def send(self, frame: bytes) -> None:
        self.sock.sendto(frame, self.dest)

    def collect(self, seconds: float) -> list:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                data = self.sock.recv(65536)
            except BlockingIOError:
                time.sleep(0.02)
                continue
            self.received += [m for m in (self.parser.parse_buffer(data) or []) if m.get_type() != "BAD_DATA"]
        return self.received

    def close(self) -> None:
        self.sock.close()


def forged(what: str, how: str) -> bytes:
    """One forged state change as bytes: `how` in unsigned, mavlink1, wrong_key."""
    msgs = {
        "set_mode": M.MAVLink_set_mode_message(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MANUAL),
        "do_set_mode": M.MAVLink_command_long_message(1, 1, 176, 0, 1, MANUAL, 0, 0, 0, 0, 0),
        "disarm": M.MAVLink_command_long_message(1, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0),
        "mission_clear": M.MAVLink_mission_clear_all_message(1, 1, 0),
        "mission_upload": M.MAVLink_mission_count_message(1, 1, 2, 0),
        "mission_current": M.MAVLink_mission_set_current_message(1, 1, 3),
        "param_set": M.MAVLink_param_set_message(1, 1, b"WP_RADIUS", 99.0, M.MAV_PARAM_TYPE_REAL32),
    }
    mav, sink = packer(WRONG_KEY if how == "wrong_key" else None)
    mav.send(msgs[what], force_mavlink1=how == "mavlink1")
    return sink.frames[0]


STATE_CHANGES = ["set_mode", "do_set_mode", "disarm", "mission_clear", "mission_upload", "mission_current",
                 "param_set"]
HOWS = ["unsigned", "mavlink1", "wrong_key"]


def write_key(tmp_path: Path) -> Path:
    path = tmp_path / "signing.key"
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(KEY.hex() + "\n")
    return path


def signed_vehicle(tmp_path: Path, required: bool = True) -> VehicleProcess:
    v = VehicleProcess(tmp_path, servo=False)
    v.extra = {"nav": {"clock": "monotonic"},
               "mavlink": {"signing": {"key_file": str(write_key(tmp_path)), "required": required}}}
    return v


def key_holder(port: int) -> Client:
    c = Client(port)
    c.conn.setup_signing(KEY, sign_outgoing=True, link_id=LINK_ID,
                         initial_timestamp=wall_timestamp(time.time()))
    return c


def state(c: Client) -> tuple:
    hb = c.recv("HEARTBEAT", 3.0, lambda m: m.get_srcComponent() == 1)
    assert hb is not None and hb.get_signed(), "no signed vehicle heartbeat"
    items = c.download_mission()
    return hb.custom_mode, bool(hb.base_mode & ARMED), len(items), [m.current for m in items], \
        c.param_get("WP_RADIUS")


def signing_counters(v: VehicleProcess) -> dict:
    lines = [ln for ln in v.log_text().splitlines() if "mavlink signing: {" in ln]
    assert lines, v.log_text()[-2000:]
    return json.loads(lines[-1].split("mavlink signing: ", 1)[1])


def test_forged_state_changes_are_all_rejected(tmp_path):
    v = signed_vehicle(tmp_path).start()
    c = key_holder(v.gcs_port)
    attacker = Attacker(v.gcs2_port)
    try:
        c.wait_heartbeat()
        assert c.upload_mission(as_mission(mission_items(4))) == 0
        assert c.command(400, 1, 21196).result == 0                  # armed in HOLD (no position here)
        before = state(c)
        assert before[:3] == (HOLD, True, 5)
        t0 = time.monotonic()
        for what in STATE_CHANGES:
            for how in HOWS:
                attacker.send(forged(what, how))
                time.sleep(0.05)
        replies = attacker.collect(2.0)
        after = state(c)
        assert after == before
        answered = [m.get_type() for m in replies
                    if m.get_type() in ("COMMAND_ACK", "MISSION_REQUEST_INT", "MISSION_ACK", "PARAM_VALUE")]
        assert answered == [], answered                              # nothing was even answered
        elapsed = time.monotonic() - t0
    finally:
        attacker.close()
        c.close()
        rc = v.stop()
    assert rc == 0, v.log_text()[-3000:]
    n = signing_counters(v)
    assert (n["rejected_unsigned"], n["rejected_mavlink1"], n["rejected_bad_signature"]) == (7, 7, 7), n
    assert n["signed_accepted"] > 0 and n["rejected_replay"] == 0
    assert KEY.hex() not in v.log_text() and PASSPHRASE not in v.log_text()
    print("SIGNING_ROW " + json.dumps({"case": "forged state changes", "count": 21, "accepted": 0,
                                       "crashes": 0, "rc": rc, "seconds": round(elapsed, 1)}))


def test_replay_is_rejected_also_after_a_restart_and_a_poisoned_timestamp_locks_no_one_out(tmp_path):
    v = signed_vehicle(tmp_path).start()
    c = key_holder(v.gcs_port)
    attacker = Attacker(v.gcs2_port)
    mav, sink = packer(KEY, link_id=LINK_ID + 1)                  # a second, captured stream
    mav.command_long_send(1, 1, 176, 0, 1, MANUAL, 0, 0, 0, 0, 0)
    capture = sink.frames[0]
    try:
        c.wait_heartbeat()
        attacker.send(capture)                                     # the real command: accepted
        assert c.recv("HEARTBEAT", 3.0, lambda m: m.get_srcComponent() == 1 and m.custom_mode == MANUAL)
        assert c.command(176, 1, HOLD).result == 0
        attacker.send(capture)                                     # replayed: refused
        attacker.collect(1.5)
        assert state(c)[0] == HOLD
        # the process dies (no shutdown save) and comes back on the same state directory
        assert v.stop(signal.SIGKILL) == -signal.SIGKILL
        t_kill = time.monotonic()
        v.start()
        c.wait_heartbeat()
        t_back = time.monotonic() - t_kill
        attacker.send(capture)                                     # replayed right after the restart
        attacker.collect(1.5)
        assert state(c)[0] == HOLD
        # a wrongly signed packet from the key holder's own stream with the largest timestamp
        bad, bad_sink = packer(WRONG_KEY, timestamp=TIMESTAMP_MAX)
        bad.command_long_send(1, 1, 176, 0, 1, MANUAL, 0, 0, 0, 0, 0)
        bad.heartbeat_send(M.MAV_TYPE_GCS, 8, 0, 0, 0)
        for frame in bad_sink.frames:
            attacker.send(frame)
        attacker.collect(0.5)
        assert state(c)[0] == HOLD
        ack = c.command(176, 1, MANUAL)                            # the key holder is not locked out
        assert ack is not None and ack.result == 0 and ack.get_signed()
        assert state(c)[0] == MANUAL
    finally:
        attacker.close()
        c.close()
        rc = v.stop()
    assert rc == 0, v.log_text()[-3000:]
    n = signing_counters(v)                                        # the second run's counters
    assert n["rejected_replay"] == 1 and n["rejected_bad_signature"] == 2, n
    print("SIGNING_ROW " + json.dumps({"case": "replay after SIGKILL + poisoned timestamp", "accepted": 0,
                                       "restart_s": round(t_back, 2), "rc": rc}))


class Mavproxy:
    """MAVProxy (signing and mode modules only) driven through its stdin, its output kept."""

    def __init__(self, port: int, home: Path) -> None:
        home.mkdir(exist_ok=True)
        env = dict(os.environ, HOME=str(home), PYTHONUNBUFFERED="1", MAVLINK20="1")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "MAVProxy.mavproxy", f"--master=udpin:127.0.0.1:{port}", "--no-state",
             "--default-modules=signing,mode"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=home, env=env)
        self.lines: list[str] = []
        self._cond = threading.Condition()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            with self._cond:
                self.lines.append(line.rstrip("\n"))
                self._cond.notify_all()

    def send(self, command: str) -> int:
        with self._cond:
            mark = len(self.lines)
        assert self.proc.stdin is not None
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()
        return mark

    def expect(self, pattern: str, timeout_s: float = 10.0, since: int = 0) -> None:
        rx = re.compile(pattern)
        end = time.monotonic() + timeout_s
        with self._cond:
            while not any(rx.search(ln) for ln in self.lines[since:]):
                left = end - time.monotonic()
                if left <= 0 or self.proc.poll() is not None:
                    raise AssertionError(f"MAVProxy never printed /{pattern}/:\n" + "\n".join(self.lines[-30:]))
                self._cond.wait(min(left, 0.2))

    def close(self) -> None:
        if self.proc.poll() is None:
            assert self.proc.stdin is not None
            self.proc.stdin.close()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)


def test_mavproxy_with_signing_setup_controls_the_vehicle(tmp_path):
    pytest.importorskip("MAVProxy")
    v = signed_vehicle(tmp_path)
    checker_port = free_udp_port()
    v.extra["mavlink"]["links"] = [f"udpout:127.0.0.1:{v.gcs_port}", f"udpout:127.0.0.1:{checker_port}"]
    checker = key_holder(checker_port)
    mavproxy = Mavproxy(v.gcs_port, tmp_path / "mavproxy-home")
    v.start()
    try:
        mavproxy.expect(r"online system 1\b", 20.0)           # it hears us: signed frames it cannot check
        checker.wait_heartbeat()
        mavproxy.send("mode MANUAL")                            # without the key: refused, silently
        checker.pump(2.0)
        assert state(checker)[0] == HOLD
        mark = mavproxy.send(f"signing setup {PASSPHRASE}")
        mavproxy.expect(r"Setup signing key", 10.0, mark)
        mavproxy.send("mode MANUAL")
        assert checker.wait_until(lambda: state(checker)[0] == MANUAL, 10.0), mavproxy.lines[-20:]
        mavproxy.send("mode HOLD")
        assert checker.wait_until(lambda: state(checker)[0] == HOLD, 10.0)
    finally:
        mavproxy.close()
        checker.close()
        rc = v.stop()
    assert rc == 0, v.log_text()[-3000:]
    n = signing_counters(v)
    assert n["rejected_unsigned"] >= 2 and n["signed_accepted"] > 0, n   # the unkeyed mode + SETUP_SIGNING
    assert n["setup_signing_ignored"] == 0                      # unsigned SETUP_SIGNING never got that far
    assert PASSPHRASE not in v.log_text() and KEY.hex() not in v.log_text()


@pytest.mark.parametrize("mode, text, message", [(0o644, None, "group or others"),
                                                  (0o600, "not a key", "64 hex characters")])
def test_a_refused_key_file_stops_the_process_with_a_clear_message(tmp_path, mode, text, message):
    v = signed_vehicle(tmp_path)
    key_file = Path(v.extra["mavlink"]["signing"]["key_file"])
    if text is not None:
        key_file.write_text(text)
    key_file.chmod(mode)
    v.start()
    assert v.proc is not None and v.proc.wait(20) == 2
    v.stop()
    out = v.log_text()
    assert message in out and str(key_file) in out
    assert KEY.hex() not in out and (text is None or text not in out)
