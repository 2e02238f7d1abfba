"""Bad input at scale: case generators and invariant checks per input kind (docs/reliability.md).

Shared by the property-based suites beside this file (hypothesis draws the seeds, 10,000+
cases per kind in CI) and by `tools/fuzz.py --cases N` (the long seeded run). Each kind has

- a generator `make_<kind>(rng, ...)` of one case from a `random.Random` (mutated real data,
  huge and non-finite numbers, truncated / glued / interleaved units, hostile values);
- a `<Kind>Rig` that feeds cases to the real parse/gate code in-process and checks the
  invariant after every case: nothing raised out of the edge, the rudder the control part
  commands is within its limits, and the counters account for every input.

Each rig counts `cases`; a failed invariant raises AssertionError with the case.
"""
from __future__ import annotations

import dataclasses
import itertools
import math
import random
import struct
import sys
from pathlib import Path
from typing import Any

import can
import pynmea2

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "tests" / "autopilot" / "links" / "mavlink"))   # the in-process vehicle bench

from autopilot import dronecan_wire as wire  # noqa: E402
from autopilot.app import build_control  # noqa: E402
from autopilot.clock import ManualClock  # noqa: E402
from autopilot.config import AutopilotConfig, config_from_mapping  # noqa: E402
from autopilot.configio import ConfigError, load_yaml  # noqa: E402
from autopilot.geo import LocalFrame  # noqa: E402
from autopilot.links.can_bus import CanBusConfig, open_bus  # noqa: E402
from autopilot.links.can_servo import CanServoAdapter, CanServoConfig  # noqa: E402
from autopilot.links.mavlink.datagram import DatagramReader  # noqa: E402
from autopilot.links.mavlink_nav import MavlinkNavConfig, MavlinkNavSource  # noqa: E402
from autopilot.links.nav import NavConfig  # noqa: E402
from autopilot.links.nmea import NmeaConfig, NmeaNavSource  # noqa: E402
from autopilot.mavlink_wire import dialect as M  # noqa: E402
from autopilot.mission import MissionItem, MissionStore  # noqa: E402
from autopilot.modes.base import AUTO  # noqa: E402
from autopilot.types import ServoLimits  # noqa: E402

HUGE_TEXT = ["1e308", "-1e308", "1e999", "inf", "-inf", "nan", "NaN", "Infinity", "9" * 400, "-0",
             "1e-400", "+5", " 7 ", "1_000", "0x10", "", "-", ".", "1.2.3", "\x00", "99999999999999999999"]
HOSTILE_FLOATS = [math.nan, math.inf, -math.inf, 1e308, -1e308, 3.5e38, -3.5e38, 65504.0, -65504.0, 1e-45,
                  0.0, -0.0, 2.0 ** 31, -(2.0 ** 31)]
F32_HOSTILE = [math.nan, math.inf, -math.inf, 3.4028234e38, -3.4028234e38, 65504.0, -65504.0, 1e-45, 0.0,
               -0.0, 2.0 ** 31, -(2.0 ** 31), 1e30]
LIM = ServoLimits(angle_max_deg=35.0, rate_max_deg_s=5.0)
ORIGIN = (50.0, -8.0)


def nmea_sentence(body: str) -> str:
    return f"${body}*{pynmea2.NMEASentence.checksum(body):02X}"


def nmea_corpus() -> list[str]:
    """Every line of the vendored receiver logs (tests/data/nmea), header lines dropped."""
    lines = []
    for path in sorted((REPO / "tests" / "data" / "nmea").glob("*.log")):
        for raw in path.read_bytes().splitlines():
            if raw and not raw.startswith(b"#"):
                lines.append(raw.decode("latin-1").strip())
    return lines


# --- NMEA --------------------------------------------------------------------------------------
def make_nmea(rng: random.Random, corpus: list[str]) -> bytes:
    """One datagram of NMEA trouble: a real line mutated (a field made huge / non-finite with the
    checksum fixed so it reaches the field parsers, truncated, glued, bytes flipped), or noise."""
    op = rng.randrange(8)
    line = rng.choice(corpus)
    if op <= 2 and line.startswith("$") and "*" in line:             # a field, checksum right
        body = line[1:line.rindex("*")]
        fields = body.split(",")
        i = rng.randrange(1, len(fields)) if len(fields) > 1 else 0
        fields[i] = rng.choice(HUGE_TEXT) if op < 2 else str(rng.uniform(-1e6, 1e6))
        line = nmea_sentence(",".join(fields))
    elif op == 3:                                                     # truncated
        line = line[:rng.randrange(len(line) + 1)]
    elif op == 4:                                                     # glued to a truncated one
        other = rng.choice(corpus)
        line = line[:rng.randrange(len(line) + 1)] + other
    elif op == 5:                                                     # bytes flipped
        b = bytearray(line.encode("latin-1"))
        for _ in range(rng.randint(1, 4)):
            if b:
                b[rng.randrange(len(b))] = rng.randrange(256)
        return bytes(b) + b"\r\n"
    elif op == 6:                                                     # binary noise
        return bytes(rng.randrange(256) for _ in range(rng.randint(0, 300)))
    end = rng.choice(["\r\n", "\n", "", "\r\n\r\n"])
    return (line + end).encode("latin-1")


class NmeaRig:
    """The NMEA source with its gates, and the control part flying a mission on it (AUTO)."""

    def __init__(self) -> None:
        self.clock = ManualClock(0.0)
        self.corpus = nmea_corpus()
        nav = NavConfig(source="nmea", origin_lat_deg=ORIGIN[0], origin_lon_deg=ORIGIN[1])

        class NoTransport:
            restarts = failures = 0

            def read(self):
                return []

            def close(self):
                pass

        self.src = NmeaNavSource(nav, NmeaConfig(require_checksum=False), self.clock, transport=NoTransport())
        self.good = (nmea_sentence("GPGGA,120000,5000.0000,N,00800.0000,W,1,08,1.0,0.0,M,0.0,M,,") + "\r\n"
                     + nmea_sentence("HEHDT,90.0,T") + "\r\n").encode()
        self.part, self.commands = _control_on(self.src, self.clock)
        self.src.feed(self.good)
        arm_auto(self.part, self.src.latest(self.clock.now()))
        self.cases = 0

    def case(self, data: bytes) -> None:
        self.clock.advance(0.1)
        self.src.feed(self.good)
        self.src.feed(data)
        angle = self.part.task.step()
        self.cases += 1
        check_nmea_stats(self.src.stats)
        check_nav(self.src.latest(self.clock.now()), self.src.cfg)
        assert abs(angle) <= LIM.angle_max_rad and math.isfinite(angle), (angle, data)


def check_nmea_stats(st: Any) -> None:
    assert st.received == st.accepted + st.invalid + st.ignored + st.rejected, st
    assert sum(st.rejected_by.values()) == st.rejected and sum(st.accepted_by.values()) == st.accepted
    assert sum(st.invalid_by.values()) == st.invalid and sum(st.ignored_by.values()) == st.ignored


def check_nav(nav: Any, cfg: Any) -> None:
    if nav is None:
        return
    for f in dataclasses.fields(nav):
        v = getattr(nav, f.name)
        if isinstance(v, float):
            assert math.isfinite(v), nav
    assert 0.0 <= nav.sog_mps <= cfg.max_speed_mps, nav
    assert math.hypot(nav.north_m, nav.east_m) <= cfg.max_range_m, nav
    if nav.yaw_rate_rad_s is not None:
        assert abs(nav.yaw_rate_rad_s) <= math.radians(cfg.max_yaw_rate_deg_s), nav


class _Recorder:
    def __init__(self) -> None:
        self.last = 0.0

    def command(self, angle_rad: float) -> None:
        self.last = angle_rad


def _control_on(nav: Any, clock: ManualClock) -> tuple[Any, _Recorder]:
    """The app's control part on `nav`, armed in AUTO on a 4-leg mission around ORIGIN."""
    frame = LocalFrame(*ORIGIN)
    mission = MissionStore(None)
    items = [MissionItem(16, 0, 0.0, 0.0, 0.0, 0.0, int(ORIGIN[0] * 1e7), int(ORIGIN[1] * 1e7), 0.0, 1)]
    for n, e in [(2000.0, 0.0), (2000.0, 2000.0), (0.0, 2000.0), (0.0, 0.0)]:
        lat, lon = frame.to_geodetic(n, e)
        items.append(MissionItem(16, 3, 0.0, 50.0, 0.0, math.nan, int(round(lat * 1e7)), int(round(lon * 1e7)), 0.0, 1))
    mission.replace(tuple(items))
    rec = _Recorder()
    part = build_control(AutopilotConfig(), mission, nav, rec, clock)
    part.ctx.frame = frame
    return part, rec


def arm_auto(part: Any, nav: Any) -> None:
    assert part.manager.set_mode(AUTO, nav) == (True, "")
    assert part.manager.arm(nav) == (True, "")


# --- MAVLink -----------------------------------------------------------------------------------
_INT_RANGES = {"int8_t": (-128, 127), "uint8_t": (0, 255), "int16_t": (-32768, 32767), "uint16_t": (0, 65535),
               "int32_t": (-2**31, 2**31 - 1), "uint32_t": (0, 2**32 - 1), "int64_t": (-2**63, 2**63 - 1),
               "uint64_t": (0, 2**64 - 1), "char": (0, 255), "uint8_t_mavlink_version": (0, 255)}
HANDLED_IDS = sorted({getattr(M, f"MAVLINK_MSG_ID_{n}") for n in (
    "HEARTBEAT", "COMMAND_LONG", "COMMAND_INT", "SET_MODE", "MISSION_COUNT", "MISSION_ITEM_INT",
    "MISSION_ITEM", "MISSION_REQUEST_LIST", "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_CLEAR_ALL",
    "MISSION_SET_CURRENT", "MISSION_ACK", "PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET",
    "REQUEST_DATA_STREAM", "MANUAL_CONTROL", "RC_CHANNELS_OVERRIDE", "SET_POSITION_TARGET_GLOBAL_INT",
    "TIMESYNC", "PING", "GLOBAL_POSITION_INT", "ATTITUDE")})


def _value(rng: random.Random, ftype: str) -> Any:
    base = ftype.split("[")[0]
    if base in ("float", "double"):
        pool = HOSTILE_FLOATS if base == "double" else F32_HOSTILE      # what the wire can carry
        return rng.choice(pool) if rng.random() < 0.5 else rng.uniform(-1e4, 1e4)
    lo, hi = _INT_RANGES.get(base, (0, 255))
    return rng.choice([lo, hi, 0, 1, rng.randint(lo, hi)])


def hostile_message(rng: random.Random, msg_id: int | None = None, target: int | None = None) -> Any:
    """A message of a handled type (or msg_id) with every field a hostile or random value of its type."""
    cls = M.mavlink_map[msg_id if msg_id is not None else rng.choice(HANDLED_IDS)]
    args = []
    for name, ftype, n in zip(cls.fieldnames, cls.fieldtypes, [dict(zip(cls.ordered_fieldnames, cls.array_lengths))[f]
                                                                for f in cls.fieldnames]):
        if ftype == "char":
            args.append(bytes(rng.randrange(32, 127) for _ in range(rng.randint(0, n or 1))))
        elif n:
            args.append([_value(rng, ftype) for _ in range(n)])
        elif name in ("target_system", "target") and target is not None and rng.random() < 0.8:
            args.append(target)
        else:
            args.append(_value(rng, ftype))
    return cls(*args)


def make_mavlink(rng: random.Random, tx: Any) -> bytes:
    """One datagram: random bytes, a hostile message (whole, truncated, corrupted), several glued."""
    op = rng.randrange(6)
    if op == 0:
        return bytes(rng.randrange(256) for _ in range(rng.randint(0, 300)))
    frame = hostile_message(rng, target=1).pack(tx)
    if op == 1:
        return frame[:rng.randrange(len(frame))]
    if op == 2:
        b = bytearray(frame)
        b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
        return bytes(b)
    if op == 3:
        return frame + hostile_message(rng, target=1).pack(tx)[:rng.randrange(1, 40)] + frame
    return frame


class _DatagramEnd:
    """A vehicle link end fed whole datagrams, read through the shipped DatagramReader."""

    def __init__(self, sysid: int, outbound: bytearray) -> None:
        from mavlink_bench import Sink
        self.mav = M.MAVLink(Sink(outbound), srcSystem=sysid, srcComponent=1)
        self.mav.robust_parsing = True
        self.first_byte = False
        self.datagrams: list[bytes] = []
        self.recv_msg = DatagramReader(self).recv_msg

    def recv(self, n: int | None = None) -> bytes:
        return self.datagrams.pop(0) if self.datagrams else b""

    def post_message(self, msg: Any) -> None:
        pass

    def close(self) -> None:
        pass


class MavlinkRig:
    """The in-process MAVLink vehicle (tests/autopilot/links/mavlink/mavlink_bench.py: real mode
    manager, mission and parameter stores) reading datagrams through DatagramReader, and the
    MAVLink nav source fed hostile GLOBAL_POSITION_INT / ATTITUDE."""

    def __init__(self) -> None:
        from mavlink_bench import Bench

        self.ends: list[_DatagramEnd] = []
        rig = self

        class DatagramBench(Bench):
            def _connect(self, url: str, sysid: int) -> Any:
                end = _DatagramEnd(sysid, self.pipes[int(url.split(":")[1])].to_gcs)
                rig.ends.append(end)
                return end

        self.bench = DatagramBench()
        self.tx = M.MAVLink(None, srcSystem=255, srcComponent=190)
        self.clock = ManualClock(1000.0)
        self.nav_conn = _Queue()
        self.nav = MavlinkNavSource(MavlinkNavConfig(origin_lat_deg=ORIGIN[0], origin_lon_deg=ORIGIN[1]),
                                    self.clock, own_sysid=1, conn=self.nav_conn)
        self.nav_tx = M.MAVLink(None, srcSystem=250, srcComponent=1)
        self.nav_parser = M.MAVLink(None)
        self.nav_parser.robust_parsing = True
        self.cases = 0

    def case(self, data: bytes, rng: random.Random) -> None:
        b, end = self.bench, self.ends[0]
        st = b.vehicle.links[0].stats
        before = st.rx + st.bad_data
        end.datagrams.append(data)
        b.vehicle.service()
        b.pipes[0].received()                                       # everything sent parses back
        if data:
            assert st.rx + st.bad_data >= before + 1, (data, st)       # every datagram counted
        cmd = b.manager.step(b.nav.state, b.control_clock.now(), 0.1, 0.0)
        assert math.isfinite(cmd.angle_rad) and abs(cmd.angle_rad) <= LIM.angle_max_rad + 1e-9, (cmd, data)
        manual = b.ctx.manual
        assert manual is None or (math.isfinite(manual.steer) and abs(manual.steer) <= 1.0), manual
        # the nav source: a hostile position/attitude pair
        self.clock.advance(0.1)
        t_ms = int(self.clock.now() * 1000)
        gpi = hostile_message(rng, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT)
        att = hostile_message(rng, M.MAVLINK_MSG_ID_ATTITUDE)
        if rng.random() < 0.5:
            gpi.time_boot_ms = att.time_boot_ms = t_ms
        for msg in (gpi, att):
            self.nav_conn.queue += self.nav_parser.parse_buffer(msg.pack(self.nav_tx)) or []
        ns = self.nav.stats
        received = ns.received
        self.nav.service()
        assert ns.received == received + 2 and sum(ns.rejected_by.values()) == ns.rejected, ns
        check_nav(self.nav.latest(self.clock.now()), self.nav.cfg)
        self.cases += 1


class _Queue:
    def __init__(self) -> None:
        self.queue: list[Any] = []

    def recv_msg(self) -> Any:
        return self.queue.pop(0) if self.queue else None

    def close(self) -> None:
        pass


# --- CAN ---------------------------------------------------------------------------------------
SERVO, US = 20, 10


def _status_frames(rng: random.Random, tid: int, position: float | None = None) -> list[can.Message]:
    pos = position if position is not None else rng.choice(HOSTILE_FLOATS + [rng.uniform(-1.0, 1.0)])
    return wire.encode_transfer(wire.make_status(rng.choice([0, 0, 1]), pos), SERVO, tid,
                                rng.choice([wire.PRIORITY_MEDIUM, 24]))


def make_can(rng: random.Random) -> list[can.Message]:
    """A few frames: random frames, forged Status, unfinished / interleaved multi-frame transfers."""
    op = rng.randrange(6)
    tid = rng.randrange(32)
    if op == 0:
        return [can.Message(arbitration_id=rng.randrange(1 << 29), is_extended_id=rng.random() < 0.9,
                            is_remote_frame=rng.random() < 0.05, is_error_frame=rng.random() < 0.05,
                            data=bytes(rng.randrange(256) for _ in range(rng.randint(0, 8))))
                for _ in range(rng.randint(1, 5))]
    if op == 1:                                   # a forged / hostile Status, whole
        return _status_frames(rng, tid)
    if op == 2:                                   # unfinished: the first frame only
        return _status_frames(rng, tid)[:1]
    if op == 3:                                   # two transfers interleaved frame by frame
        a, b = _status_frames(rng, tid), _status_frames(rng, (tid + 1) % 32)
        return [f for pair in itertools.zip_longest(a, b) for f in pair if f is not None]
    if op == 4:                                   # a frame of a transfer with its tail byte garbled
        frames = _status_frames(rng, tid)
        f = frames[rng.randrange(len(frames))]
        data = bytearray(f.data)
        data[-1] = rng.randrange(256)
        return [can.Message(arbitration_id=f.arbitration_id, is_extended_id=True, data=bytes(data))]
    ns = wire.make_node_status(rng.choice([0, 1e12, -5]), rng.randrange(4), rng.choice([0, 1, 2, 3, 7]))
    return wire.encode_transfer(ns, SERVO, tid, wire.PRIORITY_LOWEST)


class CanRig:
    """The autopilot's DroneCAN adapter on a python-can virtual bus; a second handle forges."""

    _ids = itertools.count()

    def __init__(self) -> None:
        channel = f"fuzz-can-{next(self._ids)}"
        self.clock = ManualClock(0.0)
        self.adapter = CanServoAdapter(open_bus(CanBusConfig(interface="virtual", channel=channel)),
                                       CanServoConfig(), LIM, self.clock)
        self.bus = open_bus(CanBusConfig(interface="virtual", channel=channel))
        self.sink = open_bus(CanBusConfig(interface="virtual", channel=channel))   # drains the adapter's sends
        self.cases = 0
        self.real_tid = 0

    def case(self, frames: list[can.Message], rng: random.Random) -> None:
        self.clock.advance(0.02)
        now = self.clock.now()
        for f in frames:
            self.bus.send(f)
        if rng.random() < 0.3:                                      # the real servo, now and then
            self.real_tid = (self.real_tid + 1) % 32
            for f in _status_frames(rng, self.real_tid, position=0.01):
                self.bus.send(f)
        self.adapter.command(rng.choice(HOSTILE_FLOATS + [rng.uniform(-2.0, 2.0)]))
        self.adapter.service(now)
        while self.sink.recv(0.0) is not None:
            pass
        st = self.adapter.stats
        rx = st.rx
        assert rx.frames == (rx.own_echo + rx.not_ours + rx.error_frames + rx.malformed + rx.partial
                             + rx.accepted + rx.library_errors), rx
        assert rx.library_errors == 0 and st.handler_errors == 0, st
        limit = LIM.angle_max_rad + math.radians(self.adapter.cfg.feedback_angle_margin_deg)
        for fb in (self.adapter.feedback, self.adapter.control_feedback):
            assert fb is None or (math.isfinite(fb.angle_rad) and abs(fb.angle_rad) <= limit), fb
        assert abs(self.adapter.commanded_rad) <= LIM.angle_max_rad
        wire_value = st.last_command_wire
        assert wire_value is None or (math.isfinite(wire_value) and abs(wire_value) <= 1.0), wire_value
        self.cases += 1

    def close(self) -> None:
        self.adapter.close()
        self.bus.close()
        self.sink.close()


# --- configuration files -------------------------------------------------------------------------
HOSTILE_VALUES: list[Any] = [math.nan, math.inf, -math.inf, 1e308, -1e308, -1, 0, 2**63, "", "x" * 300, [], {},
                             None, True, False, [1, 2], {"a": 1}, "udpin:bad", -0.0, 1e-300]


def config_corpus() -> list[dict[str, Any]]:
    return [load_yaml(p) for p in sorted((REPO / "configs" / "autopilot").glob("*.yaml"))]


def _paths(data: Any, prefix: tuple = ()) -> list[tuple]:
    out = [prefix] if prefix else []
    if isinstance(data, dict):
        for k, v in data.items():
            out += _paths(v, prefix + (k,))
    return out


def make_config(rng: random.Random, corpus: list[dict[str, Any]]) -> dict[str, Any]:
    """A shipped configuration with a few keys replaced, deleted or added with hostile values."""
    import copy
    data = copy.deepcopy(rng.choice(corpus))
    for _ in range(rng.randint(1, 3)):
        paths = _paths(data)
        if not paths:
            break
        path = rng.choice(paths)
        parent = data
        for k in path[:-1]:
            parent = parent[k]
        op = rng.randrange(4)
        if op == 0:
            parent[path[-1]] = rng.choice(HOSTILE_VALUES)
        elif op == 1:
            parent.pop(path[-1], None)
        elif op == 2 and isinstance(parent.get(path[-1]), (int, float)) and not isinstance(parent[path[-1]], bool):
            parent[path[-1]] = parent[path[-1]] * rng.choice([-1, 0, 1e6, -1e6, 1e-9])
        else:
            parent[rng.choice(["typo_key", "nmea_max_age_s", "Rate", path[-1] + "_"])] = rng.choice(HOSTILE_VALUES)
    return data


class ConfigRig:
    """config_from_mapping on mutated shipped configurations: ConfigError or a sound config."""

    def __init__(self) -> None:
        self.corpus = config_corpus()
        self.cases = self.refused = 0

    def case(self, data: dict[str, Any]) -> None:
        self.cases += 1
        try:
            cfg = config_from_mapping(data, "fuzz.yaml")
        except ConfigError:
            self.refused += 1
            return
        _check_finite(cfg)


def _check_finite(obj: Any, where: str = "cfg") -> None:
    if dataclasses.is_dataclass(obj):
        for f in dataclasses.fields(obj):
            _check_finite(getattr(obj, f.name), f"{where}.{f.name}")
    elif isinstance(obj, float):
        assert math.isfinite(obj), where
    elif isinstance(obj, (tuple, list)):
        for i, v in enumerate(obj):
            _check_finite(v, f"{where}[{i}]")


def struct_f16_ok(x: float) -> bool:
    """True when x packs as float16 (the wire's Status.position)."""
    try:
        struct.pack("<e", x)
        return True
    except (OverflowError, struct.error):
        return False
