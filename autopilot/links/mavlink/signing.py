"""MAVLink 2 message signing: the vehicle signs what it sends and verifies what it receives.

Frame (https://mavlink.io/en/guide/message_signing.html): a signed MAVLink 2 packet has bit
0x01 of `incompat_flags` set and 13 bytes appended: link id (1), timestamp (6, little
endian, 10 us units since 2015-01-01 GMT), signature (6) = the first 48 bits of
SHA-256(secret_key + header + payload + CRC + link id + timestamp).

We verify signatures here, not with pymavlink (2.4.50), whose receive side has traps we
must not inherit (docs/mavlink.md, "Signing"): it records a stream's timestamp BEFORE it
checks the signature (one wrongly signed packet with timestamp 2^48-1 locks the real
ground station out; the CRC does not cover the signature, so line noise can do it too); it
keeps no timestamps across a restart (a capture replayed after a restart is accepted); its
allow-unsigned callback is asked for wrongly signed packets too; and a receiver without a
key accepts signed packets unchecked. So the links' pymavlink objects never get the key;
`Signing.admit` judges every received frame and `Signing.sign` signs every frame sent:

- a stream (sysid, compid, link id) keeps the newest timestamp of a VERIFIED packet only;
  a packet must be newer than its stream's; a new stream at most one minute older than our
  own timestamp (the spec's rule);
- the stream table and our timestamp persist in `state_dir/signing.json` (atomic write):
  before a state-changing message is acted on, and at most `SAVE_EVERY_S` after anything
  else (the spec asks for at least once a minute), and at close;
- with a key: unsigned frames pass only for RADIO_STATUS (the spec's exception), and with
  `required: false` also for the read-only requests in `UNSIGNED_READ_ONLY`; a MAVLink 1
  frame (which cannot be signed) passes only then; a wrongly signed or replayed frame never;
- without a key: signed frames are dropped (we cannot check them; the spec says a system
  that does not handle signing must drop them), unsigned ones pass as before.

The key comes only from `mavlink.signing.key_file` (64 hex characters: SHA-256 of the
passphrase, what MAVProxy's `signing setup PASSPHRASE` and QGroundControl derive), refused
when group or others may read or write it; it is never logged. SETUP_SIGNING over a link is
ignored (counted): a key sent over a radio would be the attacker's gift.
"""
from __future__ import annotations

import hashlib
import hmac
import json
import logging
import os
import stat
import string
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from autopilot.configio import ConfigError
from autopilot.mavlink_wire import dialect as M
from autopilot.mission import atomic_write_text

log = logging.getLogger(__name__)

IFLAG_SIGNED = 0x01
MAGIC_V1, MAGIC_V2 = 0xFE, 0xFD
SIGNATURE_LEN = 13                  # link id + timestamp + signature
HEADER_LEN_V2 = 10
EPOCH_2015_UNIX_S = 1420070400      # the signing epoch, 2015-01-01 00:00 GMT
TICKS_PER_S = 100_000               # timestamp unit: 10 us
TIMESTAMP_MAX = 2 ** 48 - 1
NEW_STREAM_WINDOW = 60 * TICKS_PER_S    # a new stream may be this much older than our timestamp
SAVE_EVERY_S = 10.0                 # persist the timestamps at least this often when they changed
STEERING_SAVE_EVERY_S = 1.0         # ... and after streamed inputs (manual steering, go-to targets)
MAX_STREAMS = 1024                  # only key holders make streams; beyond this new ones are refused

# What the spec lets through unsigned when signing is on (a radio's own status).
UNSIGNED_ALWAYS = frozenset({M.MAVLINK_MSG_ID_RADIO_STATUS})
# With `required: false`: unsigned read-only traffic a ground station without the key may send
# to watch (telemetry flows anyway); nothing here changes vehicle or link state.
UNSIGNED_READ_ONLY = frozenset({
    M.MAVLINK_MSG_ID_HEARTBEAT, M.MAVLINK_MSG_ID_PARAM_REQUEST_LIST, M.MAVLINK_MSG_ID_PARAM_REQUEST_READ,
    M.MAVLINK_MSG_ID_MISSION_REQUEST_LIST, M.MAVLINK_MSG_ID_MISSION_REQUEST_INT,
    M.MAVLINK_MSG_ID_MISSION_REQUEST, M.MAVLINK_MSG_ID_TIMESYNC, M.MAVLINK_MSG_ID_PING,
}) | UNSIGNED_ALWAYS
# Signed messages saved at most every STEERING_SAVE_EVERY_S (streams at up to 20 Hz; after a
# restart the vehicle is disarmed, and manual input times out, so a replay of the last second
# of them changes nothing); every other signed message that is not read-only is saved before
# it is acted on. MISSION_ITEM(_INT) with current = 2 is a go-to command: saved at once.
STREAMED_INPUTS = frozenset({
    M.MAVLINK_MSG_ID_MANUAL_CONTROL, M.MAVLINK_MSG_ID_RC_CHANNELS_OVERRIDE,
    M.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT, M.MAVLINK_MSG_ID_MISSION_ITEM_INT,
    M.MAVLINK_MSG_ID_MISSION_ITEM, M.MAVLINK_MSG_ID_MISSION_ACK,
})


@dataclass(frozen=True)
class SigningConfig:
    """YAML section `mavlink.signing:`."""

    key_file: str | None = None     # 64 hex characters, mode 600; None = no signing
    required: bool = True           # False: unsigned read-only requests and MAVLink 1 pass too

    def __post_init__(self) -> None:
        if self.key_file is not None and not self.key_file.strip():
            raise ConfigError("mavlink.signing.key_file: empty path")


@dataclass
class SigningStats:
    """Counters of the signing gate (logged at close; rejections also in telemetry)."""

    signed_accepted: int = 0
    unsigned_accepted: int = 0         # no key, or an allowed unsigned message
    sent_signed: int = 0
    rejected_unsigned: int = 0
    rejected_mavlink1: int = 0
    rejected_bad_signature: int = 0
    rejected_replay: int = 0           # not newer than its stream's last verified timestamp
    rejected_old_stream: int = 0       # a new stream more than a minute behind us
    rejected_no_key: int = 0           # signed, but we have no key to check it with
    rejected_stream_table_full: int = 0
    setup_signing_ignored: int = 0
    saves: int = 0
    save_errors: int = 0
    load_errors: int = 0

    @property
    def rejected(self) -> int:
        return (self.rejected_unsigned + self.rejected_mavlink1 + self.rejected_bad_signature
                + self.rejected_replay + self.rejected_old_stream + self.rejected_no_key
                + self.rejected_stream_table_full)


def passphrase_key(passphrase: str) -> bytes:
    """The 32-byte key of a passphrase: SHA-256 of its ASCII bytes (MAVProxy `signing setup`,
    QGroundControl's signing key field)."""
    return hashlib.sha256(passphrase.encode("ascii")).digest()


def load_key(path: str | Path) -> bytes:
    """Read the secret key: 64 hex characters (surrounding whitespace ignored).

    Raises:
        ConfigError: missing or unreadable file, group/other permission bits set, or not
            64 hex characters / all zero. The message never contains the file's content.
    """
    p = Path(path)
    where = f"mavlink.signing.key_file {p}"
    try:
        st = os.stat(p)
        if not stat.S_ISREG(st.st_mode):
            raise ConfigError(f"{where}: not a regular file")
        if st.st_mode & 0o077:
            raise ConfigError(f"{where}: group or others may read or write it (mode "
                              f"{stat.S_IMODE(st.st_mode):03o}); chmod 600 {p}")
        raw = p.read_bytes()
    except OSError as err:
        raise ConfigError(f"{where}: {err.strerror or err}") from None
    text = raw.strip()
    if len(text) != 64 or not all(chr(c) in string.hexdigits for c in text):
        raise ConfigError(f"{where}: expected the 32-byte key as 64 hex characters "
                          f"(tools/signing_key.py writes one from a passphrase)")
    key = bytes.fromhex(text.decode("ascii"))
    if key == bytes(32):
        raise ConfigError(f"{where}: an all-zero key means 'signing off' on the wire; choose a key")
    return key


def frame_signature(frame: bytes | bytearray) -> tuple[int, int, bytes] | None:
    """(link id, timestamp, signature) of a signed MAVLink 2 frame, None when it is not one."""
    if len(frame) < HEADER_LEN_V2 + 2 + SIGNATURE_LEN or frame[0] != MAGIC_V2 or not frame[2] & IFLAG_SIGNED:
        return None
    return frame[-13], int.from_bytes(frame[-12:-6], "little"), bytes(frame[-6:])


def signature_ok(frame: bytes | bytearray, key: bytes) -> bool:
    """True when the frame's 48-bit signature is SHA-256(key + frame without it)[:6]."""
    expected = hashlib.sha256(key + bytes(frame[:-6])).digest()[:6]
    return hmac.compare_digest(expected, bytes(frame[-6:]))


def sign_frame(frame: bytes | bytearray, crc_extra: int, key: bytes, link_id: int, timestamp: int) -> bytes:
    """Sign an unsigned MAVLink 2 frame: set the flag, redo the CRC, append the 13 bytes.

    Args:
        frame: a packed MAVLink 2 frame without signature. crc_extra: its message's CRC extra.
        key: the 32-byte secret. link_id: 0..255. timestamp: 10 us ticks since 2015, < 2^48.
    Raises:
        ValueError: not an unsigned MAVLink 2 frame.
    """
    if len(frame) < HEADER_LEN_V2 + 2 or frame[0] != MAGIC_V2 or frame[2] & IFLAG_SIGNED:
        raise ValueError("not an unsigned MAVLink 2 frame")
    buf = bytearray(frame)
    buf[2] |= IFLAG_SIGNED                 # the flag is in the header, which the CRC covers
    crc = M.x25crc(bytes(buf[1:-2]))
    crc.accumulate(struct.pack("B", crc_extra))
    buf[-2:] = struct.pack("<H", crc.crc)
    buf += struct.pack("<B", link_id & 0xFF) + int(timestamp).to_bytes(6, "little")
    buf += hashlib.sha256(key + bytes(buf)).digest()[:6]
    return bytes(buf)


def wall_timestamp(unix_s: float) -> int:
    """The signing timestamp of a UNIX time [s] (10 us ticks since 2015-01-01), clamped to 48 bits."""
    return max(0, min(int((unix_s - EPOCH_2015_UNIX_S) * TICKS_PER_S), TIMESTAMP_MAX))


StreamKey = tuple[int, int, int]        # (sysid, compid, link id)


class Signing:
    """The signing gate of all links: load the key and the timestamps, admit, sign, persist.

    Args:
        cfg: the `mavlink.signing:` section.
        state_path: where the timestamps persist (None: memory only, tests).
        wall_time_s: UNIX time [s] (our timestamp never lags the wall clock; time.time on the boat).
        link_clock: monotonic time [s] for the save cadence (None: the wall time).
    Raises:
        ConfigError: the key file is refused (load_key).
    """

    def __init__(self, cfg: SigningConfig, state_path: Path | None, wall_time_s: Callable[[], float],
                 link_clock: Callable[[], float] | None = None) -> None:
        self.cfg = cfg
        self.key: bytes | None = load_key(cfg.key_file) if cfg.key_file else None
        self.stats = SigningStats()
        self._path = state_path
        self._wall = wall_time_s
        self._mono = link_clock or wall_time_s
        self.timestamp = 0                                  # our newest timestamp (sent or verified)
        self.streams: dict[StreamKey, int] = {}
        self._dirty_since_s: float | None = None
        self._steering_dirty = False
        self._last_log: dict[str, int] = {}
        if self.key is not None:
            self._load()
            self.timestamp = max(self.timestamp, wall_timestamp(self._wall()))
            log.info("MAVLink signing on (%s; %d streams known, timestamp %d)",
                     "required" if cfg.required else "unsigned read-only requests allowed",
                     len(self.streams), self.timestamp)

    @property
    def enabled(self) -> bool:
        return self.key is not None

    # -- receive ---------------------------------------------------------------------------
    def admit(self, msg: Any) -> bool:
        """Judge one received message; True lets it be dispatched (counted either way).

        A verified message gets pymavlink's own marks (`get_signed()` True, `get_link_id()`),
        so handlers can tell (the GCS heartbeat counts for the GCS failsafe only if signed).
        """
        frame = msg.get_msgbuf()
        msg_id = msg.get_msgId()
        sig = frame_signature(frame)
        st = self.stats
        if self.key is None:
            if sig is not None:
                return self._reject("rejected_no_key", msg, "signed, but mavlink.signing.key_file is not set")
            st.unsigned_accepted += 1
            return True
        if sig is None:
            if frame[0] == MAGIC_V1:
                if self.cfg.required:
                    return self._reject("rejected_mavlink1", msg, "MAVLink 1 cannot be signed")
            elif frame[2] & IFLAG_SIGNED:                      # flag set but too short: garbage
                return self._reject("rejected_bad_signature", msg, "truncated signature")
            allowed = UNSIGNED_ALWAYS if self.cfg.required else UNSIGNED_READ_ONLY
            if msg_id not in allowed:
                return self._reject("rejected_unsigned", msg, "unsigned")
            st.unsigned_accepted += 1
            return True
        link_id, ts, _signature = sig
        if not signature_ok(frame, self.key):
            return self._reject("rejected_bad_signature", msg, "wrong signature")
        # only now, with the signature verified, may the timestamp count for anything
        key = (msg.get_srcSystem(), msg.get_srcComponent(), link_id)
        last = self.streams.get(key)
        if last is not None:
            if ts <= last:
                return self._reject("rejected_replay", msg, f"timestamp {ts} not after {last}")
        else:
            if ts + NEW_STREAM_WINDOW < self.timestamp:
                return self._reject("rejected_old_stream", msg, "new stream more than a minute old")
            if len(self.streams) >= MAX_STREAMS:
                return self._reject("rejected_stream_table_full", msg, "stream table full")
        self.streams[key] = ts
        self.timestamp = max(self.timestamp, ts)
        st.signed_accepted += 1
        msg._signed = True                  # pymavlink's marks: a verified signature
        msg._link_id = link_id
        self._changed(msg, msg_id)
        return True

    def _changed(self, msg: Any, msg_id: int) -> None:
        """Persist now what a replay after a restart could abuse; mark the rest for later."""
        now = self._mono()
        if self._dirty_since_s is None:
            self._dirty_since_s = now
        if msg_id in UNSIGNED_READ_ONLY:
            return
        if msg_id in STREAMED_INPUTS and getattr(msg, "current", 0) != 2:
            self._steering_dirty = True
            return
        self.save()                         # before the handler acts on it

    def _reject(self, counter: str, msg: Any, why: str) -> bool:
        n = getattr(self.stats, counter) + 1
        setattr(self.stats, counter, n)
        if n == 1 or n % 100 == 0:          # rate-limited: a flood must not flood the log
            log.warning("MAVLink signing: %s %s from %d/%d dropped (%s; %d so far)", counter,
                        msg.get_type(), msg.get_srcSystem(), msg.get_srcComponent(), why, n)
        return False

    # -- send ------------------------------------------------------------------------------
    def sign(self, frame: bytes, crc_extra: int, link_id: int) -> bytes:
        """The frame signed with the next timestamp (max of ours + 1 and the wall clock)."""
        assert self.key is not None
        self.timestamp = min(max(self.timestamp + 1, wall_timestamp(self._wall())), TIMESTAMP_MAX)
        self.stats.sent_signed += 1
        if self._dirty_since_s is None:
            self._dirty_since_s = self._mono()
        return sign_frame(frame, crc_extra, self.key, link_id, self.timestamp)

    # -- persistence -----------------------------------------------------------------------
    def poll(self) -> None:
        """Save when the timestamps changed SAVE_EVERY_S ago (STEERING_SAVE_EVERY_S after inputs)."""
        if self.key is None or self._dirty_since_s is None:
            return
        age = self._mono() - self._dirty_since_s
        if age >= SAVE_EVERY_S or (self._steering_dirty and age >= STEERING_SAVE_EVERY_S):
            self.save()

    def save(self) -> None:
        """Write our timestamp and the stream table (atomically); failures are counted."""
        if self.key is None or self._path is None:
            self._dirty_since_s, self._steering_dirty = None, False
            return
        data = {"timestamp": self.timestamp,
                "streams": [[s, c, link, ts] for (s, c, link), ts in sorted(self.streams.items())]}
        try:
            atomic_write_text(self._path, json.dumps(data))
        except OSError as err:
            self.stats.save_errors += 1
            log.error("MAVLink signing: cannot save %s: %s", self._path, err)
            return
        self.stats.saves += 1
        self._dirty_since_s, self._steering_dirty = None, False

    def _load(self) -> None:
        if self._path is None or not self._path.exists():
            return
        try:
            data = json.loads(self._path.read_text())
            timestamp = int(data["timestamp"])
            streams = {(int(s), int(c), int(link)): int(ts) for s, c, link, ts in data["streams"]}
        except (OSError, ValueError, KeyError, TypeError) as err:
            self.stats.load_errors += 1
            log.error("MAVLink signing: cannot load %s (%s): starting from the wall clock; "
                      "captures from before this start may be replayed until each ground "
                      "station sends again", self._path, err)
            return
        self.timestamp = min(max(timestamp, 0), TIMESTAMP_MAX)
        self.streams = streams

    def close(self) -> None:
        """Save the timestamps (idempotent) and log the counters."""
        if self.key is not None:
            self.save()
        log.info("mavlink signing: %s", json.dumps(self.stats.__dict__))
