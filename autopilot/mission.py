"""Mission store: items as received, home as item 0, transactional upload, atomic persistence.

ArduPilot convention (see docs/mavlink.md): item 0 is the home slot. On upload it is
stored as sent (a planner's "planned home"); on download it reports the vehicle's real
home when one is known. Real items start at seq 1. Items are stored exactly as
received (frame, params including NaN, z) so that a download equals the upload.

The stored mission, the current item and the home position are one JSON file written
atomically (temp file, fsync, rename), so a crash leaves either the old or the new file.
Pure logic: no sockets, no clocks; upload timing takes `now_s` arguments.
"""
from __future__ import annotations

import json
import logging
import math
import os
import tempfile
import zlib
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

from autopilot.geo import valid_lat_lon

log = logging.getLogger(__name__)

# MAV_FRAME numbers we accept. Global frames carry lat/lon * 1e7 in x/y (QGC also sends
# the non-INT numbers 0/3/10 inside MISSION_ITEM_INT with scaled ints; we treat them alike).
FRAME_GLOBAL = 0
FRAME_MISSION = 2
FRAME_GLOBAL_RELATIVE_ALT = 3
FRAME_GLOBAL_INT = 5
FRAME_GLOBAL_RELATIVE_ALT_INT = 6
GLOBAL_FRAMES = frozenset({0, 3, 5, 6, 10, 11})
ACCEPTED_FRAMES = GLOBAL_FRAMES | {FRAME_MISSION}

# The core's mission command numbers: the MAV_CMD values items carry (MissionItem.command
# is stored as received). The one set the core uses; the MAVLink link uses the dialect's
# MAV_CMD_* names, and tests/autopilot/test_mission.py checks that both agree.
CMD_NAV_WAYPOINT = 16
CMD_NAV_RETURN_TO_LAUNCH = 20
CMD_DO_CHANGE_SPEED = 178
SUPPORTED_COMMANDS = frozenset({CMD_NAV_WAYPOINT, CMD_NAV_RETURN_TO_LAUNCH, CMD_DO_CHANGE_SPEED})
# Commands whose x/y carry a position, checked on upload even though AUTO skips all but
# NAV_WAYPOINT: NAV_WAYPOINT 16, NAV_LOITER_UNLIM 17, NAV_LOITER_TURNS 18, NAV_LOITER_TIME 19,
# NAV_LAND 21, NAV_TAKEOFF 22, NAV_LOITER_TO_ALT 31, NAV_SPLINE_WAYPOINT 82.
POSITIONAL_COMMANDS = frozenset({CMD_NAV_WAYPOINT, 17, 18, 19, 21, 22, 31, 82})

# MAV_MISSION_RESULT
MISSION_ACCEPTED = 0
MISSION_ERROR = 1
MISSION_UNSUPPORTED_FRAME = 2
MISSION_UNSUPPORTED = 3
MISSION_NO_SPACE = 4
MISSION_INVALID = 5
MISSION_INVALID_PARAM2 = 7
MISSION_INVALID_PARAM5_X = 10
MISSION_INVALID_PARAM6_Y = 11
MISSION_INVALID_SEQUENCE = 13
MISSION_DENIED = 14
MISSION_OPERATION_CANCELLED = 15


def _nan_eq(a: float, b: float) -> bool:
    return (math.isnan(a) and math.isnan(b)) or a == b


@dataclass(frozen=True)
class MissionItem:
    """One mission item exactly as it travels in MISSION_ITEM_INT (seq is its list index)."""

    command: int                    # MAV_CMD
    frame: int                      # MAV_FRAME, kept as received
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0                      # lat degE7 in global frames, raw int otherwise
    y: int = 0                      # lon degE7 in global frames
    z: float = 0.0                  # altitude [m]; a boat stores and returns it unchanged
    autocontinue: int = 1

    @property
    def is_global(self) -> bool:
        return self.frame in GLOBAL_FRAMES

    @property
    def lat_deg(self) -> float:
        return self.x * 1e-7

    @property
    def lon_deg(self) -> float:
        return self.y * 1e-7

    def same_as(self, other: "MissionItem") -> bool:
        """Field-by-field equality with NaN == NaN (what a round-trip check compares)."""
        return (self.command == other.command and self.frame == other.frame
                and all(_nan_eq(getattr(self, p), getattr(other, p))
                        for p in ("param1", "param2", "param3", "param4", "z"))
                and self.x == other.x and self.y == other.y
                and self.autocontinue == other.autocontinue)

    def to_json(self) -> dict:
        d = asdict(self)
        for k in ("param1", "param2", "param3", "param4", "z"):
            if math.isnan(d[k]):
                d[k] = None           # standard JSON has no NaN
        return d

    @classmethod
    def from_json(cls, d: dict) -> "MissionItem":
        kw = dict(d)
        for k in ("param1", "param2", "param3", "param4", "z"):
            kw[k] = math.nan if kw.get(k) is None else float(kw[k])
        return cls(**kw)


def validate_item(seq: int, item: MissionItem) -> int:
    """Check one uploaded item; returns a MAV_MISSION_RESULT (0 = accepted).

    Seq 0 is the home slot and is not checked (MAVSDK's "clear" uploads a dummy at 0, 0).
    Unknown commands are accepted: they are kept, reported and skipped at run time.
    """
    if seq == 0:
        return MISSION_ACCEPTED
    if item.frame not in ACCEPTED_FRAMES:
        return MISSION_UNSUPPORTED_FRAME
    if item.command in POSITIONAL_COMMANDS:
        if not item.is_global:
            return MISSION_UNSUPPORTED_FRAME
        if not -900_000_000 <= item.x <= 900_000_000:
            return MISSION_INVALID_PARAM5_X
        if not -1_800_000_000 <= item.y <= 1_800_000_000:
            return MISSION_INVALID_PARAM6_Y
        if not valid_lat_lon(item.lat_deg, item.lon_deg):   # (0, 0): an unset position
            return MISSION_INVALID_PARAM5_X
    if item.command == CMD_NAV_WAYPOINT and item.param2 < 0.0:
        return MISSION_INVALID_PARAM2
    return MISSION_ACCEPTED


def mission_crc(items: tuple[MissionItem, ...]) -> int:
    """opaque_id / mission_id: CRC32 of the content, never 0 for a non-empty mission."""
    text = json.dumps([i.to_json() for i in items], sort_keys=True).encode()
    crc = zlib.crc32(text) & 0xFFFFFFFF
    return crc or (1 if items else 0)


def atomic_write_text(path: Path, text: str) -> None:
    """Write a file so that a crash leaves the old or the new content, never a mix."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=str(path.parent))
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    try:
        dfd = os.open(str(path.parent), os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except OSError:
        pass


@dataclass
class MissionStats:
    uploads_completed: int = 0
    uploads_failed: int = 0
    load_errors: int = 0
    save_errors: int = 0


class MissionStore:
    """The active mission, its current item and home; persisted to one JSON file.

    Args:
        path: file for persistence, or None for memory only (tests).
        max_items: storage limit including the home slot.
    """

    def __init__(self, path: Path | str | None, max_items: int = 500) -> None:
        self._path = Path(path) if path is not None else None
        self.max_items = max_items
        self.items: tuple[MissionItem, ...] = ()
        self.current_seq = 0            # 0 = no mission; else 1..count-1
        self.home: tuple[float, float, float] | None = None   # lat_deg, lon_deg, alt_m
        self.opaque_id = 0
        self.stats = MissionStats()

    # ---- queries ----
    @property
    def count(self) -> int:
        """Items in the store including the home slot (what MISSION_COUNT reports)."""
        return len(self.items)

    @property
    def total(self) -> int:
        """Real items, home excluded (MISSION_CURRENT.total)."""
        return max(len(self.items) - 1, 0)

    def item_for_download(self, seq: int) -> MissionItem | None:
        if not 0 <= seq < len(self.items):
            return None
        if seq == 0 and self.home is not None:
            # home's position in the stored slot; frame/params/z as uploaded, so a plan
            # whose planned home is the vehicle's home downloads back identical
            lat, lon, _alt = self.home
            return replace(self.items[0], x=int(round(lat * 1e7)), y=int(round(lon * 1e7)))
        return self.items[seq]

    # ---- changes (each persists) ----
    def replace(self, items: tuple[MissionItem, ...]) -> None:
        """Install a complete, validated mission; current item becomes 1 (or 0 if empty)."""
        self.items = tuple(items)
        self.current_seq = 1 if len(self.items) > 1 else 0
        self.opaque_id = mission_crc(self.items)
        self.save()

    def clear(self) -> None:
        self.replace(())

    def set_current(self, seq: int) -> bool:
        """Make seq the current item; False (nothing changed) when out of range."""
        if not 1 <= seq < len(self.items):
            return False
        if seq != self.current_seq:
            self.current_seq = seq
            self.save()
        return True

    def set_home(self, lat_deg: float, lon_deg: float, alt_m: float) -> None:
        self.home = (lat_deg, lon_deg, alt_m)
        self.save()

    # ---- persistence ----
    def save(self) -> None:
        if self._path is None:
            return
        data = {"version": 1, "current_seq": self.current_seq,
                "home": list(self.home) if self.home is not None else None,
                "items": [i.to_json() for i in self.items]}
        try:
            atomic_write_text(self._path, json.dumps(data, indent=1))
        except OSError as err:
            self.stats.save_errors += 1
            log.error("mission: cannot save %s: %s", self._path, err)

    def load(self) -> bool:
        """Read the persisted mission; a missing file is an empty mission, a bad one is counted."""
        if self._path is None or not self._path.exists():
            return False
        try:
            data = json.loads(self._path.read_text())
            items = tuple(MissionItem.from_json(d) for d in data["items"])
            current = int(data.get("current_seq", 1))
            home = data.get("home")
        except (OSError, ValueError, KeyError, TypeError) as err:
            self.stats.load_errors += 1
            log.error("mission: cannot load %s: %s (starting empty)", self._path, err)
            return False
        self.items = items
        self.opaque_id = mission_crc(items)
        self.current_seq = current if 1 <= current < len(items) else (1 if len(items) > 1 else 0)
        self.home = tuple(float(v) for v in home) if home else None  # type: ignore[assignment]
        return True


@dataclass(frozen=True)
class UploadStep:
    """What the protocol layer must send next for an upload."""

    request_seq: int | None = None               # MISSION_REQUEST_INT(seq) to the uploader
    ack: int | None = None                       # MISSION_ACK(result): the transaction ends
    items: tuple[MissionItem, ...] | None = None  # set with ack=ACCEPTED: commit these


@dataclass
class MissionUpload:
    """One upload transaction (GCS -> vehicle); the stored mission is untouched until commit.

    Args:
        sender: identity of the uploader (link index, sysid, compid).
        count: MISSION_COUNT.count. now_s: clock time of the MISSION_COUNT.
        item_timeout_s: re-request the expected item after this silence [s].
        max_retries: re-requests of one item before the upload is cancelled.
    """

    sender: tuple[int, int, int]
    count: int
    now_s: float
    item_timeout_s: float = 0.5
    max_retries: int = 5
    expected: int = 0
    retries: int = 0
    staged: list[MissionItem] = field(default_factory=list)

    def __post_init__(self) -> None:
        self._last_s = self.now_s

    def first_step(self) -> UploadStep:
        return UploadStep(request_seq=0)

    def on_item(self, seq: int, item: MissionItem, now_s: float) -> UploadStep:
        """Handle one MISSION_ITEM_INT; out-of-order items are dropped and re-requested."""
        if seq != self.expected:
            if seq < self.expected:
                return UploadStep()     # a duplicate of an item we have; the request is out
            self._last_s = now_s
            return UploadStep(request_seq=self.expected)
        result = validate_item(seq, item)
        if result != MISSION_ACCEPTED:
            return UploadStep(ack=result)
        self.staged.append(item)
        self.expected += 1
        self.retries = 0
        self._last_s = now_s
        if self.expected >= self.count:
            return UploadStep(ack=MISSION_ACCEPTED, items=tuple(self.staged))
        return UploadStep(request_seq=self.expected)

    def poll(self, now_s: float) -> UploadStep | None:
        """Retry on silence; cancel after max_retries (the old mission stays)."""
        if now_s - self._last_s < self.item_timeout_s:
            return None
        self._last_s = now_s
        if self.retries >= self.max_retries:
            return UploadStep(ack=MISSION_OPERATION_CANCELLED)
        self.retries += 1
        return UploadStep(request_seq=self.expected)
