"""Cross-process fuzz smoke: the fuzz generators against the real autopilot process.

The autopilot runs MANUAL, armed, rudder commanded, NMEA nav on loopback UDP, CAN on its own
udp_multicast group (hop_limit 0). 3,000 NMEA datagrams, 3,000 MAVLink datagrams on its GCS
link and 3,000 CAN frames (tests/fuzz/fuzzlib.py generators, fixed seed) arrive in a few
seconds; a third party on the bus decodes every rudder command. The process must stay alive,
answer, command only within +-1 (unitless, the full rudder), exit 0, and its shutdown
counters must account for every sentence.
"""
from __future__ import annotations

import json
import random
import socket
import sys
import time
from pathlib import Path

import pytest

from autopilot import dronecan_wire as wire
from autopilot.mavlink_wire import dialect as M

sys.path.insert(0, str(Path(__file__).parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "integration"))
import fuzzlib as F  # noqa: E402
from vehicle_harness import Client, VehicleProcess  # noqa: E402

pytestmark = pytest.mark.timeout(90)
N = 3000


def test_fuzzed_inputs_against_the_process(tmp_path):
    v = VehicleProcess(tmp_path)
    group = f"ff01::6472:6f6e:{v.can_port:x}"
    v.extra = {"nav": {"source": "nmea", "url": f"udpin:127.0.0.1:{v.nav_port}", "clock": "monotonic",
                       "origin_lat_deg": F.ORIGIN[0], "origin_lon_deg": F.ORIGIN[1]},
               "can": {"channel": group, "port": v.can_port, "hop_limit": 0}}
    bus = wire.open_can_bus("udp_multicast", group, v.can_port, hop_limit=0)
    rx = wire.Receiver(0, lambda cid: not cid.service and cid.source_node_id == 10
                       and cid.data_type_id == wire.DTID_ARRAY_COMMAND, wire.RxCounters())
    v.start()
    client = Client(v.gcs_port)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rng = random.Random(9)
    corpus = F.nmea_corpus()
    tx = M.MAVLink(None, srcSystem=255, srcComponent=190)
    values: list[float] = []
    try:
        client.wait_heartbeat()
        assert client.command(176, 1, 0).result == 0                    # MANUAL
        assert client.command(400, 1, 21196).result == 0                # armed (forced)
        sent_nmea = 0
        for i in range(N):
            sock.sendto(F.make_nmea(rng, corpus), ("127.0.0.1", v.nav_port))
            sock.sendto(F.make_mavlink(rng, tx), ("127.0.0.1", v.gcs2_port))
            for f in F.make_can(rng)[:1]:
                bus.send(f)
            sent_nmea += 1
            if i % 50 == 0:
                client.conn.mav.manual_control_send(1, 0, rng.randint(-1000, 1000), 0, 0, 0)
                time.sleep(0.005)                                       # keep the socket buffers from overflowing
            while (m := bus.recv(0.0)) is not None:
                got = rx.feed(m, time.monotonic())
                if got is not None:
                    values += [val for _a, _c, val in wire.array_command_entries(got.payload)]
        assert v.alive()
        assert client.wait_heartbeat(5.0) is not None
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            m = bus.recv(0.05)
            if m is not None and (got := rx.feed(m, time.monotonic())) is not None:
                values += [val for _a, _c, val in wire.array_command_entries(got.payload)]
    finally:
        sock.close()
        client.close()
        rc = v.stop()
        bus.close()
    log = v.log_text()
    assert rc == 0, log[-3000:]
    assert "Traceback" not in log
    assert values and all(abs(x) <= 1.0 for x in values), max(values, key=abs)
    line = [ln for ln in log.splitlines() if "nmea nav stats: " in ln][-1]
    st = json.loads(line.split("nmea nav stats: ", 1)[1])
    assert st["received"] == st["accepted"] + st["invalid"] + st["ignored"] + st["rejected"]
    assert sum(st["rejected_by"].values()) == st["rejected"] > 0.2 * N
    can = json.loads([ln for ln in log.splitlines() if "can servo stats: " in ln][-1].split("can servo stats: ", 1)[1])
    r = can["rx"]
    assert r["frames"] == (r["own_echo"] + r["not_ours"] + r["error_frames"] + r["malformed"] + r["partial"]
                           + r["accepted"] + r["library_errors"])
    assert r["library_errors"] == 0 and can["handler_errors"] == 0
