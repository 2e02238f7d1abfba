"""The autopilot process with `nav.source: nmea` over loopback UDP (docs/nmea.md).

The test plays a GPS compass: RMC + GGA (split across two datagrams) + HDT + ROT at 10 Hz
for a boat off Rio de Janeiro (southern and western hemispheres), and checks what a
pymavlink ground station sees: GLOBAL_POSITION_INT within 1 m and heading within 0.1 deg.
Garbage on the NMEA port does not crash the process and shows as counts (logged by the
nav source at shutdown); when the feed stops, the position disappears from telemetry.
"""
from __future__ import annotations

import json
import math
import socket
import sys
import threading
import time
from pathlib import Path

import pynmea2
import pytest

sys.path.insert(0, str(Path(__file__).parent))   # --import-mode=importlib: helpers beside the tests
from vehicle_harness import Client, VehicleProcess  # noqa: E402

pytestmark = pytest.mark.timeout(60)

LAT_DEG, LAT_MIN = 22, 54.4321      # 22 deg 54.4321' S
LON_DEG, LON_MIN = 43, 10.1234      # 043 deg 10.1234' W
LAT = -(LAT_DEG + LAT_MIN / 60.0)
LON = -(LON_DEG + LON_MIN / 60.0)
HEADING_DEG = 271.37
GARBAGE = [
    b"\x00\x01\xfe\xff binary noise\r\n",                  # binary
    b"this is not nmea\r\n",                                # no start
    b"$HEHDT,271.37,T*00\r\n",                              # checksum
    b"$GPGGA,120000,2254\r\n",                              # truncated: no checksum
    b"$" + b"9" * 3000 + b"\r\n",                           # too long (one datagram)
    b"\xff" * 2000,                                         # noise without newline...
    b"\n",                                                  # ...ends here: too long
]
EXPECTED_REJECTED = {"binary": 1, "no start": 1, "checksum": 1, "no checksum": 1, "too long": 2}


def nmea(body: str) -> bytes:
    return f"${body}*{pynmea2.NMEASentence.checksum(body):02X}\r\n".encode()


class GpsCompass(threading.Thread):
    """Sends the sentences of one fixed fix at 10 Hz; garbage queued by the test goes in between."""

    def __init__(self, port: int) -> None:
        super().__init__(daemon=True)
        self.addr = ("127.0.0.1", port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.garbage: list[bytes] = []
        self.lock = threading.Lock()
        self.sending = threading.Event()
        self.sending.set()
        self.heading = True                     # False: a GPS without heading (no HDT/ROT)
        self._halt = threading.Event()

    def run(self) -> None:
        lat = f"{LAT_DEG:02d}{LAT_MIN:07.4f}"
        lon = f"{LON_DEG:03d}{LON_MIN:07.4f}"
        while not self._halt.is_set():
            if self.sending.is_set():
                t = time.strftime("%H%M%S", time.gmtime())
                gga = nmea(f"GPGGA,{t},{lat},S,{lon},W,4,14,0.7,5.0,M,-5.0,M,1.0,0001")
                self.sock.sendto(nmea(f"GPRMC,{t},A,{lat},S,{lon},W,0.0,,010125,,,R") + gga[:20], self.addr)
                compass = nmea(f"HEHDT,{HEADING_DEG:.2f},T") + nmea("HEROT,-6.0,A") if self.heading else b""
                self.sock.sendto(gga[20:] + compass, self.addr)
            with self.lock:
                queued, self.garbage = self.garbage, []
            for g in queued:
                self.sock.sendto(g, self.addr)
            time.sleep(0.1)

    def stop(self) -> None:
        self._halt.set()
        self.join(2.0)
        self.sock.close()


@pytest.fixture
def vehicle(tmp_path):
    v = VehicleProcess(tmp_path)
    v.extra = {"nav": {"source": "nmea", "url": f"udpin:127.0.0.1:{v.nav_port}", "clock": "monotonic",
                       "origin_lat_deg": None, "origin_lon_deg": None,
                       "nmea": {"position_max_age_s": 1.0, "heading_max_age_s": 0.5}}}
    v.start()
    gps = GpsCompass(v.nav_port)
    gps.start()
    client = Client(v.gcs_port)
    yield v, gps, client
    client.close()
    gps.stop()
    if v.alive():
        v.stop()


def check_position(client: Client, timeout_s: float = 10.0):
    """The first GLOBAL_POSITION_INT that carries a heading: position within 1 m, heading 0.1 deg.

    RMC arrives one datagram before HDT, so when the feed starts (or resumes) one 10 Hz
    report may carry the position with the heading still unknown (hdg 65535, as the
    message defines it). Such reports are checked for their position and skipped.
    """
    deadline = time.monotonic() + timeout_s
    while (left := deadline - time.monotonic()) > 0:
        m = client.recv("GLOBAL_POSITION_INT", left)
        if m is None:
            break
        north_err_m = (m.lat * 1e-7 - LAT) * 111_320.0
        east_err_m = (m.lon * 1e-7 - LON) * 111_320.0 * math.cos(math.radians(LAT))
        assert math.hypot(north_err_m, east_err_m) < 1.0, (m.lat, m.lon)
        if m.hdg == 65535:
            continue
        assert abs(m.hdg - HEADING_DEG * 100.0) <= 10.0, m.hdg       # cdeg: within 0.1 deg
        return m
    raise AssertionError("no GLOBAL_POSITION_INT with a heading")


def nav_stats_from_log(text: str) -> dict:
    marker = "nmea nav stats: "
    line = [ln for ln in text.splitlines() if marker in ln][-1]
    return json.loads(line.split(marker, 1)[1])


def test_nmea_position_heading_garbage_and_loss(vehicle):
    v, gps, client = vehicle
    client.wait_heartbeat()
    m = check_position(client)
    att = client.recv("ATTITUDE", 3.0)
    assert att is not None and math.degrees(att.yaw) % 360.0 == pytest.approx(HEADING_DEG, abs=0.1)
    assert att.yawspeed == pytest.approx(math.radians(-0.1), abs=1e-6)      # ROT -6 deg/min
    assert m.vx == 0 and m.vy == 0

    with gps.lock:
        gps.garbage.extend(GARBAGE)
    time.sleep(1.0)
    assert v.alive()
    check_position(client, 3.0)                  # still right after the garbage

    # the feed stops: position leaves telemetry, SYS_STATUS drops the GPS health bit
    gps.sending.clear()
    time.sleep(1.5)
    client.drain()
    assert client.recv("GLOBAL_POSITION_INT", 1.5) is None
    st = client.recv("SYS_STATUS", 3.0)
    assert st is not None and not st.onboard_control_sensors_health & 0x20
    gps.sending.set()
    check_position(client, 5.0)                  # and comes back

    assert v.stop() == 0, v.log_text()[-3000:]
    log = v.log_text()
    stats = nav_stats_from_log(log)
    assert stats["rejected_by"] == EXPECTED_REJECTED and stats["rejected"] == 6
    assert stats["accepted"] > 50 and stats["invalid"] == 0
    assert stats["accepted_by"].keys() == {"GGA", "RMC", "HDT", "ROT"}
    assert stats["received"] == stats["accepted"] + stats["invalid"] + stats["ignored"] + stats["rejected"]
    assert stats["position_stale"] == 1 and stats["heading_stale"] == 1 and stats["stale_events"] == 1
    assert "bad sentences so far" in log         # the running process says so, too


def test_second_process_cannot_take_the_nmea_port(vehicle, tmp_path):
    # issue 9, defect 8: a second process bound the same port (SO_REUSEADDR) and split the datagrams
    v, _gps, client = vehicle
    client.wait_heartbeat()
    second = VehicleProcess(tmp_path / "second")
    (tmp_path / "second").mkdir()
    second.extra = {"nav": dict(v.extra["nav"])}            # the same nav.url
    second.start()
    try:
        rc = second.proc.wait(20)
    finally:
        second.stop()
    assert rc == 2
    assert f"127.0.0.1:{v.nav_port} is already in use" in second.log_text()
    assert v.alive()
    check_position(client, 3.0)                   # the first one still gets every sentence


def test_huge_speed_sentences_neither_kill_nor_silence_the_process(vehicle):
    # issue 9, defect 1: this one valid sentence raised OverflowError in the GLOBAL_POSITION_INT
    # encoder (exit 1); SOG 1000 kn left the process alive but position telemetry silent
    v, gps, client = vehicle
    client.wait_heartbeat()
    check_position(client)
    bad = [b"$GPVTG,45.0,T,,M,1e308,N,,K,A*53\r\n", nmea("GPVTG,45.0,T,,M,1000.0,N,,K,A"),
           nmea("HEROT,1e308,A")]
    for _ in range(5):
        with gps.lock:
            gps.garbage.extend(bad)
        time.sleep(0.3)
        assert v.alive(), v.log_text()[-3000:]
        m = check_position(client, 3.0)
        assert (m.vx, m.vy) == (0, 0)                           # the bad speeds were not taken
    assert v.stop() == 0, v.log_text()[-3000:]
    stats = nav_stats_from_log(v.log_text())
    assert stats["rejected_by"] == {"speed": 10, "yaw rate": 5}


def test_a_gps_without_heading_gives_position_and_auto_says_why(tmp_path):
    # issue 9, defect 6: a GPS without heading gave no position at all (3 of 5 receiver logs)
    v = VehicleProcess(tmp_path)
    v.extra = {"nav": {"source": "nmea", "url": f"udpin:127.0.0.1:{v.nav_port}", "clock": "monotonic",
                       "origin_lat_deg": None, "origin_lon_deg": None}}
    v.start()
    gps = GpsCompass(v.nav_port)
    gps.heading = False
    gps.start()
    client = Client(v.gcs_port)
    try:
        client.wait_heartbeat()
        m = client.recv("GLOBAL_POSITION_INT", 10.0)
        assert m is not None and m.hdg == 65535                  # position, heading unknown
        st = client.recv("SYS_STATUS", 3.0)
        assert st.onboard_control_sensors_health & 0x20 and not st.onboard_control_sensors_health & 0x1000
        ack = client.command(176, 1, 10)                          # AUTO
        assert ack is not None and ack.result == 2                # DENIED
        assert client.wait_until(lambda: any("no heading" in t for t in client.texts), 3.0), list(client.texts)
    finally:
        client.close()
        gps.stop()
        rc = v.stop()
    assert rc == 0, v.log_text()[-3000:]
