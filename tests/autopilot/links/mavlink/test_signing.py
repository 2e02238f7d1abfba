"""MAVLink 2 signing (links/mavlink/signing.py) on the in-memory bench: real frames both ways.

The ground station is a pymavlink MAVLink object with its own signing (pymavlink signs
correctly; it is its receive side we do not use), or a forger without the key. The
vehicle's wall time is a ManualClock offset, so timestamps are exact.
"""
from __future__ import annotations

import json
import logging
import math

import pytest
from mavlink_bench import GCS, TICK_S, Bench, Sink, of_type

from autopilot.configio import ConfigError
from autopilot.links.mavlink.link import MavlinkConfig
from autopilot.links.mavlink.signing import (NEW_STREAM_WINDOW, SAVE_EVERY_S, TIMESTAMP_MAX, Signing,
                                             SigningConfig, frame_signature, load_key, passphrase_key,
                                             sign_frame, wall_timestamp)
from autopilot.mavlink_wire import dialect as M
from autopilot.modes.base import HOLD, MANUAL

UNIX_T0_S = 1_750_000_000.0
PASSPHRASE = "correct horse battery staple"
KEY = passphrase_key(PASSPHRASE)
OTHER_KEY = passphrase_key("not the key")


def write_key(tmp_path, key: bytes = KEY, mode: int = 0o600, text: str | None = None):
    path = tmp_path / "signing.key"
    path.write_text(text if text is not None else key.hex() + "\n")
    path.chmod(mode)
    return path


class Rig:
    """A bench vehicle with a key (or not) and a signing ground station on pipe 0."""

    def __init__(self, tmp_path, key_file=True, required: bool = True, state: str = "signing.json") -> None:
        self.tmp = tmp_path
        self.state_path = tmp_path / state
        cfg = SigningConfig(key_file=str(write_key(tmp_path)) if key_file else None, required=required)
        self.bench = Bench(vehicle_kw={"wall_time_s": self.wall, "signing_state_path": self.state_path},
                           signing=cfg)
        self.pipe = self.bench.pipes[0]
        self.gcs = self.pipe.gcs                          # the key holder, link id 7
        self.gcs.signing.secret_key = KEY
        self.gcs.signing.sign_outgoing = True
        self.gcs.signing.link_id = 7
        self.gcs.signing.timestamp = wall_timestamp(self.wall())
        self.vehicle = self.bench.vehicle
        self.bench.service()

    def wall(self) -> float:
        return UNIX_T0_S + self.bench.clock.now() if hasattr(self, "bench") else UNIX_T0_S

    def forger(self, key: bytes | None = None, timestamp: int | None = None, link_id: int = 7):
        """A MAVLink object writing into the vehicle's pipe as the GCS's sysid/compid."""
        mav = M.MAVLink(Sink(self.pipe.to_vehicle), srcSystem=GCS[0], srcComponent=GCS[1])
        if key is not None:
            mav.signing.secret_key = key
            mav.signing.sign_outgoing = True
            mav.signing.link_id = link_id
            mav.signing.timestamp = self.gcs.signing.timestamp + 1 if timestamp is None else timestamp
        return mav

    def run(self, seconds: float) -> list:
        """Service for `seconds` of link time; the messages the vehicle sent on pipe 0."""
        return [m for _t, m in self.bench.run(seconds)]

    def run_raw(self, seconds: float) -> bytes:
        """Service for `seconds`, leaving the bytes sent to the GCS undecoded."""
        for _ in range(int(round(seconds / TICK_S))):
            self.vehicle.service()
            self.bench.clock.advance(TICK_S)
        out = bytes(self.pipe.to_gcs)
        self.pipe.to_gcs.clear()
        return out

    def mode(self) -> int:
        return self.bench.manager.mode.number

    def acks(self, msgs) -> list[int]:
        return [a.result for a in of_type(msgs, "COMMAND_ACK")]


# -- the key file -----------------------------------------------------------------------------

def test_the_key_is_sha256_of_the_passphrase_as_mavproxy_derives_it():
    from MAVProxy.modules.mavproxy_signing import SigningModule
    assert passphrase_key(PASSPHRASE) == SigningModule.passphrase_to_key(None, PASSPHRASE)
    assert len(KEY) == 32


def test_a_good_key_file_loads(tmp_path):
    assert load_key(write_key(tmp_path)) == KEY
    assert load_key(write_key(tmp_path, mode=0o400, text="  " + KEY.hex().upper() + "\n\n")) == KEY


@pytest.mark.parametrize("mode, text, message", [
    (0o640, None, "group or others"), (0o604, None, "group or others"), (0o620, None, "group or others"),
    (0o600, "abc", "64 hex characters"), (0o600, "z" * 64, "64 hex characters"),
    (0o600, "00" * 32, "all-zero"),
])
def test_a_bad_key_file_is_refused_without_showing_its_content(tmp_path, mode, text, message):
    path = write_key(tmp_path, mode=mode, text=text)
    with pytest.raises(ConfigError, match=message) as err:
        load_key(path)
    assert KEY.hex() not in str(err.value) and (text is None or text not in str(err.value))


def test_a_missing_key_file_stops_the_vehicle_with_a_clear_error(tmp_path):
    with pytest.raises(ConfigError, match="No such file"):
        Bench(signing=SigningConfig(key_file=str(tmp_path / "nope")))


def test_the_key_is_never_logged(tmp_path, caplog):
    caplog.set_level(logging.DEBUG)
    r = Rig(tmp_path)
    r.forger(OTHER_KEY).command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    r.gcs.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    r.run(12.0)
    r.vehicle.close()
    assert "signing" in caplog.text.lower()
    for secret in (KEY.hex(), KEY.hex().upper(), PASSPHRASE):
        assert secret not in caplog.text
    assert KEY.hex() not in r.state_path.read_text()


# -- the frame --------------------------------------------------------------------------------

def test_our_signature_is_the_one_pymavlink_makes():
    msg = M.MAVLink_heartbeat_message(11, 3, 0, 4, 3, 3)
    mav = M.MAVLink(None, srcSystem=1, srcComponent=1)
    mav.signing.secret_key, mav.signing.sign_outgoing, mav.signing.link_id = KEY, True, 2
    mav.signing.timestamp = 123_456_789
    theirs = msg.pack(mav)
    plain = M.MAVLink_heartbeat_message(11, 3, 0, 4, 3, 3).pack(M.MAVLink(None, srcSystem=1, srcComponent=1))
    assert sign_frame(plain, msg.crc_extra, KEY, 2, 123_456_789) == theirs
    assert frame_signature(theirs)[:2] == (2, 123_456_789)


def test_the_vehicle_signs_what_it_sends_and_a_key_holder_verifies_it(tmp_path):
    r = Rig(tmp_path)
    r.pipe.to_gcs.clear()
    r.gcs.command_long_send(1, 1, 512, 0, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
    frames = r.run_raw(2.0)
    checker = M.MAVLink(None)                           # pymavlink with the key checks our frames
    checker.signing.secret_key = KEY
    verified = checker.parse_buffer(frames) or []
    assert {"HEARTBEAT", "SYS_STATUS", "COMMAND_ACK", "AUTOPILOT_VERSION"} <= {m.get_type() for m in verified}
    assert all(m.get_signed() and m.get_link_id() == 0 for m in verified)   # link id: the link's index
    assert checker.signing.badsig_count == 0 and checker.signing.goodsig_count == len(verified)
    stamps = [frame_signature(m.get_msgbuf())[1] for m in verified]
    assert stamps == sorted(set(stamps)) and stamps[0] >= wall_timestamp(UNIX_T0_S + 1000.0)
    assert r.vehicle.signing.stats.sent_signed >= len(verified)


def test_the_key_holder_controls_the_vehicle(tmp_path):
    r = Rig(tmp_path)
    r.gcs.command_long_send(1, 1, 176, 0, 1, MANUAL, 0, 0, 0, 0, 0)
    r.gcs.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    msgs = r.bench.service()
    assert r.acks(msgs) == [0, 0] and r.mode() == MANUAL and r.bench.manager.armed
    assert r.vehicle.signing.stats.signed_accepted == 2


# -- forged state changes: unsigned MAVLink 2, MAVLink 1, the wrong key ------------------------

def _send_state_change(mav, what: str, force_v1: bool) -> None:
    msgs = {
        "set_mode": M.MAVLink_set_mode_message(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MANUAL),
        "do_set_mode": M.MAVLink_command_long_message(1, 1, 176, 0, 1, MANUAL, 0, 0, 0, 0, 0),
        "arm": M.MAVLink_command_long_message(1, 1, 400, 0, 1, 21196, 0, 0, 0, 0, 0),
        "mission_clear": M.MAVLink_mission_clear_all_message(1, 1, 0),
        "mission_upload": M.MAVLink_mission_count_message(1, 1, 3, 0),
        "mission_current": M.MAVLink_mission_set_current_message(1, 1, 3),
        "param_set": M.MAVLink_param_set_message(1, 1, b"WP_RADIUS", 99.0, 9),
        "manual_control": M.MAVLink_manual_control_message(1, 0, 1000, 0, 0, 0),
    }
    mav.send(msgs[what], force_mavlink1=force_v1)


FORGERIES = ["unsigned", "mavlink1", "wrong_key"]
STATE_CHANGES = ["set_mode", "do_set_mode", "arm", "mission_clear", "mission_upload", "mission_current",
                 "param_set", "manual_control"]


@pytest.mark.parametrize("forgery", FORGERIES)
@pytest.mark.parametrize("what", STATE_CHANGES)
def test_forged_state_changes_are_rejected(tmp_path, forgery, what):
    r = Rig(tmp_path)
    before = (r.mode(), r.bench.manager.armed, r.bench.mission.total, r.bench.mission.current_seq,
              r.bench.params.config.controller.guidance.acceptance_radius_m, r.bench.ctx.manual)
    mav = r.forger(OTHER_KEY if forgery == "wrong_key" else None)
    _send_state_change(mav, what, force_v1=forgery == "mavlink1")
    msgs = r.run(1.0)
    after = (r.mode(), r.bench.manager.armed, r.bench.mission.total, r.bench.mission.current_seq,
             r.bench.params.config.controller.guidance.acceptance_radius_m, r.bench.ctx.manual)
    assert after == before
    assert not of_type(msgs, "COMMAND_ACK") and not of_type(msgs, "MISSION_REQUEST_INT")
    assert not of_type(msgs, "PARAM_VALUE") and not of_type(msgs, "MISSION_ACK")
    st = r.vehicle.signing.stats
    counter = {"unsigned": st.rejected_unsigned, "mavlink1": st.rejected_mavlink1,
               "wrong_key": st.rejected_bad_signature}
    assert counter[forgery] == 1 and st.rejected == 1
    assert r.vehicle.links[0].stats.signing_rejected == 1


def test_a_replayed_command_is_rejected(tmp_path):
    r = Rig(tmp_path)
    r.gcs.command_long_send(1, 1, 176, 0, 1, MANUAL, 0, 0, 0, 0, 0)
    capture = bytes(r.pipe.to_vehicle)
    assert r.acks(r.bench.service()) == [0] and r.mode() == MANUAL
    assert r.bench.manager.set_mode(HOLD, None, reason="gcs")[0]
    r.pipe.to_vehicle.extend(capture)
    assert r.acks(r.bench.service()) == [] and r.mode() == HOLD
    assert r.vehicle.signing.stats.rejected_replay == 1


def test_a_replay_right_after_a_restart_is_rejected(tmp_path):
    r = Rig(tmp_path)
    r.gcs.command_long_send(1, 1, 176, 0, 1, MANUAL, 0, 0, 0, 0, 0)
    capture = bytes(r.pipe.to_vehicle)
    r.bench.service()
    saved = json.loads(r.state_path.read_text())          # written before the command ran
    assert [7] == [link for s, c, link, ts in saved["streams"] if (s, c) == GCS]
    # the process dies (no close(), no shutdown save) and comes back with the same state dir
    again = Rig(tmp_path)
    assert again.mode() == HOLD
    again.pipe.to_vehicle.extend(capture)
    assert again.acks(again.bench.service()) == [] and again.mode() == HOLD
    assert again.vehicle.signing.stats.rejected_replay == 1
    # the key holder goes on with newer timestamps
    again.gcs.signing.timestamp = r.gcs.signing.timestamp
    again.gcs.command_long_send(1, 1, 176, 0, 1, MANUAL, 0, 0, 0, 0, 0)
    assert again.acks(again.bench.service()) == [0] and again.mode() == MANUAL


def test_a_poisoned_timestamp_does_not_lock_out_the_key_holder(tmp_path):
    r = Rig(tmp_path)
    r.forger(OTHER_KEY, timestamp=TIMESTAMP_MAX).heartbeat_send(6, 8, 0, 0, 0)
    r.forger(OTHER_KEY, timestamp=TIMESTAMP_MAX).command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    r.bench.service()
    assert r.vehicle.signing.stats.rejected_bad_signature == 2
    assert r.vehicle.signing.streams.get((*GCS, 7)) is None
    assert r.vehicle.signing.timestamp < TIMESTAMP_MAX // 2
    r.gcs.command_long_send(1, 1, 176, 0, 1, MANUAL, 0, 0, 0, 0, 0)
    assert r.acks(r.bench.service()) == [0] and r.mode() == MANUAL


def test_line_noise_in_the_signature_is_rejected_and_changes_nothing(tmp_path):
    r = Rig(tmp_path)
    r.gcs.command_long_send(1, 1, 176, 0, 1, MANUAL, 0, 0, 0, 0, 0)
    frame = bytearray(r.pipe.to_vehicle)
    r.pipe.to_vehicle.clear()
    frame[-9] ^= 0xFF                                     # a timestamp byte (the CRC does not cover it)
    r.pipe.to_vehicle.extend(frame)
    assert r.acks(r.bench.service()) == [] and r.mode() == HOLD
    assert r.vehicle.signing.streams.get((*GCS, 7)) is None
    r.gcs.command_long_send(1, 1, 176, 0, 1, MANUAL, 0, 0, 0, 0, 0)
    assert r.acks(r.bench.service()) == [0]


def test_only_radio_status_passes_unsigned_and_not_when_wrongly_signed(tmp_path):
    r = Rig(tmp_path)
    r.forger(None).radio_status_send(200, 190, 80, 10, 20, 0, 0)
    r.forger(OTHER_KEY).radio_status_send(200, 190, 80, 10, 20, 0, 0)
    r.forger(None).heartbeat_send(6, 8, 0, 0, 0)
    r.bench.service()
    st = r.vehicle.signing.stats
    assert (st.unsigned_accepted, st.rejected_bad_signature, st.rejected_unsigned) == (1, 1, 1)


def test_a_new_stream_may_be_at_most_a_minute_behind_us(tmp_path):
    r = Rig(tmp_path)
    ours = r.vehicle.signing.timestamp
    r.forger(KEY, timestamp=ours - NEW_STREAM_WINDOW - 10, link_id=1).command_long_send(
        1, 1, 176, 0, 1, MANUAL, 0, 0, 0, 0, 0)
    assert r.acks(r.bench.service()) == [] and r.vehicle.signing.stats.rejected_old_stream == 1
    r.forger(KEY, timestamp=ours - NEW_STREAM_WINDOW // 2, link_id=2).command_long_send(
        1, 1, 176, 0, 1, MANUAL, 0, 0, 0, 0, 0)
    assert r.acks(r.bench.service()) == [0]


def test_unsigned_heartbeats_do_not_keep_the_gcs_failsafe_quiet(tmp_path):
    r = Rig(tmp_path, required=False)
    r.forger(None).heartbeat_send(M.MAV_TYPE_GCS, 8, 0, 0, 0)
    r.bench.service()
    assert r.vehicle.last_gcs_heartbeat_s() is None
    r.gcs.heartbeat_send(M.MAV_TYPE_GCS, 8, 0, 0, 0)
    r.bench.service()
    assert r.vehicle.last_gcs_heartbeat_s() == r.bench.clock.now()


def test_not_required_lets_unsigned_read_only_requests_watch_but_change_nothing(tmp_path):
    r = Rig(tmp_path, required=False)
    watcher = r.forger(None)
    watcher.param_request_read_send(1, 1, b"WP_RADIUS", -1)
    watcher.send(M.MAVLink_mission_request_list_message(1, 1, 0), force_mavlink1=True)
    watcher.param_set_send(1, 1, b"WP_RADIUS", 99.0, 9)
    watcher.command_long_send(1, 1, 176, 0, 1, MANUAL, 0, 0, 0, 0, 0)
    msgs = r.bench.service()
    assert [m.param_id for m in of_type(msgs, "PARAM_VALUE")] == ["WP_RADIUS"]
    assert len(of_type(msgs, "MISSION_COUNT")) == 1
    assert r.acks(msgs) == [] and r.mode() == HOLD
    assert r.bench.params.config.controller.guidance.acceptance_radius_m != 99.0
    assert r.vehicle.signing.stats.rejected_unsigned == 2


def test_without_a_key_signed_frames_are_dropped_and_unsigned_ones_pass(tmp_path):
    r = Rig(tmp_path, key_file=False)
    r.gcs.command_long_send(1, 1, 176, 0, 1, MANUAL, 0, 0, 0, 0, 0)        # signed: cannot be checked
    assert r.acks(r.bench.service()) == [] and r.vehicle.signing.stats.rejected_no_key == 1
    r.forger(None).command_long_send(1, 1, 176, 0, 1, MANUAL, 0, 0, 0, 0, 0)
    assert r.acks(r.bench.service()) == [0]
    assert not r.state_path.exists()
    assert frame_signature(of_type(r.run(1.5), "HEARTBEAT")[0].get_msgbuf()) is None   # not signed


def test_setup_signing_over_a_link_never_changes_the_key(tmp_path):
    r = Rig(tmp_path)
    r.gcs.setup_signing_send(1, 1, list(OTHER_KEY), wall_timestamp(UNIX_T0_S))
    msgs = r.bench.service()
    assert r.vehicle.signing.key == KEY and r.vehicle.signing.stats.setup_signing_ignored == 1
    assert any("SETUP_SIGNING ignored" in m.text for m in of_type(msgs, "STATUSTEXT"))


def test_timestamps_persist_at_least_every_save_period(tmp_path):
    r = Rig(tmp_path)
    r.gcs.heartbeat_send(M.MAV_TYPE_GCS, 8, 0, 0, 0)
    r.bench.service()
    assert not r.state_path.exists()                    # a heartbeat is saved later, not at once
    r.run(SAVE_EVERY_S + 0.1)
    saved = json.loads(r.state_path.read_text())
    assert saved["timestamp"] >= wall_timestamp(UNIX_T0_S + SAVE_EVERY_S)
    assert saved["streams"] == [[*GCS, 7, r.gcs.signing.timestamp - 1]]


def test_a_corrupt_timestamp_file_is_reported_and_the_wall_clock_used(tmp_path, caplog):
    (tmp_path / "signing.json").write_text("{not json")
    r = Rig(tmp_path)
    assert r.vehicle.signing.stats.load_errors == 1 and "cannot load" in caplog.text
    assert r.vehicle.signing.timestamp >= wall_timestamp(UNIX_T0_S)


def test_the_config_section(tmp_path):
    cfg = MavlinkConfig(signing=SigningConfig(key_file=str(write_key(tmp_path)), required=False))
    s = Signing(cfg.signing, None, lambda: UNIX_T0_S)
    assert s.enabled and s.timestamp == wall_timestamp(UNIX_T0_S)
    assert wall_timestamp(0.0) == 0 and wall_timestamp(1e12) == TIMESTAMP_MAX
    assert math.isclose(wall_timestamp(1420070401.0), 100_000)
