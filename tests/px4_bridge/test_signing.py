"""MAVLink 2 signing on the companion side: key store, codec checks, timestamps, provisioning."""

from __future__ import annotations

import os
import stat
import struct
from dataclasses import replace
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink

from companion.messages import Heartbeat
from px4_bridge.codec import MavlinkCodec
from px4_bridge.config import BridgeConfig
from px4_bridge.link import AutopilotLink
from px4_bridge.signing import (
    RESTART_MARGIN,
    TICKS_PER_S,
    SigningError,
    SigningKeyStore,
    _main,
    provision,
    rejection_reason,
    startup_timestamp,
    timestamp_of_unix,
)

KEY = bytes(range(1, 33))
OTHER = bytes(range(101, 133))


def key_file(tmp_path: Path, key: bytes = KEY, ts: int = 5_000_000, name: str = "key") -> Path:
    p = tmp_path / name
    SigningKeyStore(p).save(key, ts)
    return p


def autopilot(key: bytes | None = KEY, ts: int = 5_000_000, require: bool = True) -> MavlinkCodec:
    """An autopilot-side codec (system 1, component 1) to send from and decode with."""
    c = MavlinkCodec(1, 1, datagrams=True, target_system=1)
    if key is not None:
        c.enable_signing(key, ts, require)
    return c


def heartbeat_from_px4(c: MavlinkCodec, t_s: float) -> bytes:
    c.advance_signing(t_s)
    return c._pack(c.mav.heartbeat_encode(2, 12, 0x81, 0, 3))  # quadrotor, PX4, armed-less custom mode


def signature_timestamp(pkt: bytes) -> int:
    lo, hi = struct.unpack("<IH", pkt[-12:-6])
    return lo + (hi << 32)


# --- key store ------------------------------------------------------------------------------


def test_key_store_creates_0600_and_round_trips_key_and_timestamp(tmp_path: Path) -> None:
    os.umask(0o022)
    store = SigningKeyStore(tmp_path / "k")
    store.save(KEY, 123456789)
    assert stat.S_IMODE((tmp_path / "k").stat().st_mode) == 0o600
    assert (tmp_path / "k").stat().st_size == 40  # PX4's layout: 32 key bytes + uint64
    got = store.load()
    assert got.secret_key == KEY and got.timestamp == 123456789 and got.enabled
    assert store.save_timestamp(123456000) is False  # never backwards
    assert store.save_timestamp(123999999) is True and store.load().timestamp == 123999999
    # rewriting an existing 0644 file still leaves it 0600
    os.chmod(tmp_path / "k", 0o644)
    with pytest.raises(SigningError, match="0644"):
        store.load()
    store.save(KEY, 1)
    assert stat.S_IMODE((tmp_path / "k").stat().st_mode) == 0o600


@pytest.mark.parametrize("mode", [0o640, 0o604, 0o660, 0o666])
def test_key_file_readable_by_others_is_refused_with_a_clear_error(tmp_path: Path, mode: int) -> None:
    p = key_file(tmp_path)
    os.chmod(p, mode)
    with pytest.raises(SigningError, match="must be 0600"):
        SigningKeyStore(p).load()
    with pytest.raises(SigningError, match="must be 0600"):
        AutopilotLink(BridgeConfig(signing_key_file=str(p)), datagrams=True)


def test_missing_or_malformed_key_file(tmp_path: Path) -> None:
    with pytest.raises(SigningError, match="not found"):
        SigningKeyStore(tmp_path / "none").load()
    p = tmp_path / "short"
    fd = os.open(p, os.O_WRONLY | os.O_CREAT, 0o600)
    os.write(fd, b"x" * 20)
    os.close(fd)
    with pytest.raises(SigningError, match="40 bytes"):
        SigningKeyStore(p).load()
    with pytest.raises(SigningError, match="32 bytes"):
        SigningKeyStore(tmp_path / "k").save(b"short", 0)


def test_cli_generate_writes_a_0600_key_and_refuses_to_overwrite(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    p = tmp_path / "mavlink-key"
    assert _main(["--generate", str(p)]) == 0
    assert stat.S_IMODE(p.stat().st_mode) == 0o600
    stored = SigningKeyStore(p).load()
    assert len(stored.secret_key) == 32 and stored.timestamp == 0 and any(stored.secret_key)
    assert _main(["--generate", str(p)]) == 2  # exists
    assert "exists" in capsys.readouterr().err
    assert _main(["--generate", str(p), "--force"]) == 0
    assert SigningKeyStore(p).load().secret_key != stored.secret_key
    assert _main(["--show", str(p)]) == 0
    assert stored.secret_key.hex() not in capsys.readouterr().out  # never printed
    os.chmod(p, 0o644)
    assert _main(["--show", str(p)]) == 2


# --- timestamps -----------------------------------------------------------------------------


def test_timestamps_follow_the_callers_clock_and_survive_a_restart(tmp_path: Path) -> None:
    p = key_file(tmp_path, ts=7_000_000)
    cfg = BridgeConfig(signing_key_file=str(p))
    link = AutopilotLink(cfg, datagrams=True)
    link.tick(10.0, healthy=True)
    first = link.drain()[0]
    assert signature_timestamp(first) == 7_000_000 + RESTART_MARGIN  # stored + margin at the first time
    link.tick(12.5, healthy=True)
    later = link.drain()[-1]
    assert signature_timestamp(later) == 7_000_000 + RESTART_MARGIN + int(2.5 * TICKS_PER_S)
    # the edge saves the timestamp; a restarted link starts beyond everything sent before
    assert SigningKeyStore(p).save_timestamp(link.signing_timestamp or 0)
    again = AutopilotLink(cfg, datagrams=True)
    again.tick(0.0, healthy=True)
    assert signature_timestamp(again.drain()[0]) > signature_timestamp(later)
    # the wall clock from an asyncio edge wins when it is later
    assert startup_timestamp(0, 1420070400.0 + 3600.0) == 3600 * TICKS_PER_S
    assert timestamp_of_unix(1420070400.0 + 1.0) == TICKS_PER_S


def test_same_file_same_times_same_bytes(tmp_path: Path) -> None:
    p = key_file(tmp_path)

    def run() -> list[bytes]:
        link = AutopilotLink(BridgeConfig(signing_key_file=str(p)), datagrams=True)
        for k in range(50):
            link.tick(k * 0.01, healthy=True)
            link.send_setpoint(_setpoint(k * 0.01))
        return link.drain()

    a, b = run(), run()
    assert a == b and len(a) == 51  # 50 setpoints and one heartbeat
    assert all(pkt[2] & mavlink.MAVLINK_IFLAG_SIGNED for pkt in a)


def _setpoint(t_s: float):  # type: ignore[no-untyped-def]
    import numpy as np

    from companion.messages import RateSetpoint

    return RateSetpoint(t_s=t_s, rates_rad_s=np.zeros(3), thrust_norm=0.5)


# --- receiving ------------------------------------------------------------------------------


def test_link_accepts_signed_and_drops_unsigned_wrong_key_and_replayed(tmp_path: Path) -> None:
    p = key_file(tmp_path)
    link = AutopilotLink(BridgeConfig(signing_key_file=str(p)), datagrams=True)
    px4 = autopilot(KEY)
    good = heartbeat_from_px4(px4, 1.0)
    assert [type(m) for m in link.receive(good, 1.0)] == [Heartbeat]
    assert link.receive(good, 1.1) == []  # the same bytes again: replayed
    assert link.receive(heartbeat_from_px4(autopilot(None), 1.2), 1.2) == []  # unsigned stranger
    assert link.receive(heartbeat_from_px4(autopilot(OTHER), 1.3), 1.3) == []  # wrong key
    assert len(link.receive(heartbeat_from_px4(px4, 2.0), 2.0)) == 1
    s = link.stats
    assert (s["signing_replayed"], s["signing_unsigned_rejected"], s["signing_bad_signature"]) == (1, 1, 1)
    assert s["packets_ok"] == 2 and link.codec.signing is not None
    assert link.codec.signing.stats["good"] == 2


def test_a_wrong_key_with_a_future_timestamp_does_not_lock_out_the_autopilot(tmp_path: Path) -> None:
    # pymavlink's own check stores a stream's timestamp before checking the hash; ours does not
    link = AutopilotLink(BridgeConfig(signing_key_file=str(key_file(tmp_path))), datagrams=True)
    attacker = MavlinkCodec(1, 1, datagrams=True)
    attacker.enable_signing(OTHER, 2**47)
    assert link.receive(heartbeat_from_px4(attacker, 0.0), 0.5) == []
    assert len(link.receive(heartbeat_from_px4(autopilot(KEY), 1.0), 1.0)) == 1
    assert link.stats["signing_bad_signature"] == 1


def test_px4_unsigned_exceptions_and_require_signed_off(tmp_path: Path) -> None:
    p = key_file(tmp_path)
    link = AutopilotLink(BridgeConfig(signing_key_file=str(p)), datagrams=True)
    stranger = MavlinkCodec(1, 1, datagrams=True)
    radio = stranger._pack(stranger.mav.radio_status_encode(200, 180, 90, 10, 20, 0, 0))
    link.receive(radio, 0.1)
    assert link.stats["signing_unsigned_rejected"] == 0 and link.stats["packets_ok"] == 1
    assert link.codec.signing is not None and link.codec.signing.stats["unsigned_accepted"] == 1
    # require_signed off: unsigned accepted (migration), wrong signatures still refused
    lax = AutopilotLink(BridgeConfig(signing_key_file=str(p), require_signed=False), datagrams=True)
    assert len(lax.receive(heartbeat_from_px4(autopilot(None), 0.2), 0.2)) == 1
    assert lax.receive(heartbeat_from_px4(autopilot(OTHER), 0.3), 0.3) == []
    assert lax.stats["signing_bad_signature"] == 1
    out = lax.drain()  # stream requests after the first heartbeat: all signed
    assert out and all(pkt[2] & mavlink.MAVLINK_IFLAG_SIGNED for pkt in out)


def test_without_a_key_nothing_is_signed_or_checked() -> None:
    link = AutopilotLink(BridgeConfig(), datagrams=True)
    link.tick(0.0, healthy=True)
    assert not link.drain()[0][2] & 1 and link.signing_timestamp is None
    assert len(link.receive(heartbeat_from_px4(autopilot(KEY), 0.1), 0.1)) == 1  # signed: accepted as is


def test_rejection_reason() -> None:
    c = autopilot(KEY)
    pkt = heartbeat_from_px4(c, 0.0)
    assert rejection_reason(pkt, KEY) == "replayed"  # authentic: refused only for its timestamp
    assert rejection_reason(pkt, OTHER) == "bad_signature"
    assert rejection_reason(heartbeat_from_px4(autopilot(None), 0.0), KEY) == "unsigned_rejected"


# --- provisioning ---------------------------------------------------------------------------


def test_provision_sends_setup_signing_then_signs_with_the_new_key(tmp_path: Path) -> None:
    link = AutopilotLink(replace(BridgeConfig(), target_system=1, target_component=1), datagrams=True)
    ts = provision(link, KEY, 3.0, initial_timestamp=9_000_000)
    assert ts == 9_000_000
    setup, = link.drain()
    assert not setup[2] & 1  # the first key goes out unsigned: the autopilot has none yet
    m = mavlink.MAVLink(None).decode(bytearray(setup))
    assert m.get_type() == "SETUP_SIGNING" and bytes(m.secret_key) == KEY and m.initial_timestamp == 9_000_000
    assert (m.target_system, m.target_component) == (1, 1)
    link.tick(4.0, healthy=True)
    hb = link.drain()[0]
    assert hb[2] & 1 and rejection_reason(hb, KEY) == "replayed"  # signed with KEY
    assert signature_timestamp(hb) > 9_000_000
    # a key change is sent signed with the old key; the all-zero key turns signing off
    provision(link, OTHER, 5.0)
    change = link.drain()[-1]
    assert change[2] & 1 and rejection_reason(change, KEY) == "replayed"
    provision(link, bytes(32), 6.0, initial_timestamp=0)
    link.drain()
    link.tick(7.0, healthy=True)
    assert link.signing_timestamp is None and not link.drain()[-1][2] & 1
    with pytest.raises(SigningError):
        provision(link, b"x", 8.0)


def test_timestamp_saver_writes_at_its_interval_and_only_forward(tmp_path: Path) -> None:
    from px4_bridge.signing import TimestampSaver

    p = key_file(tmp_path, ts=100)
    saver = TimestampSaver(SigningKeyStore(p), interval_s=10.0)
    assert saver.maybe_save(200, 0.0) and SigningKeyStore(p).load().timestamp == 200
    assert not saver.maybe_save(300, 5.0)  # within the interval
    assert saver.maybe_save(300, 10.0) and not saver.maybe_save(250, 30.0)  # never backwards
    assert saver.maybe_save(400, 11.0, force=True) and saver.saves == 3
    assert SigningKeyStore(p).load().timestamp == 400
    assert not saver.maybe_save(None, 50.0)


def test_bridge_signs_from_the_wall_clock_and_saves_the_timestamp_on_stop(tmp_path: Path) -> None:
    import asyncio
    import time

    from companion.clock import MonotonicClock
    from px4_bridge.bridge import Bridge

    p = key_file(tmp_path, ts=1000)

    async def go() -> int:
        bridge = Bridge(BridgeConfig(url="udpout://127.0.0.1:9", signing_key_file=str(p)), MonotonicClock())
        await bridge.start()
        bridge.tick(True)
        sent = bridge.link.signing_timestamp or 0
        await bridge.stop()
        return sent

    now_ts = timestamp_of_unix(time.time())
    sent = asyncio.run(go())
    assert sent >= now_ts  # the wall clock beats the stored 1000
    assert SigningKeyStore(p).load().timestamp == sent


def test_provision_is_not_sent_to_an_armed_vehicle() -> None:
    link = AutopilotLink(BridgeConfig(), datagrams=True)
    px4 = autopilot(None)
    px4.advance_signing(0.0)
    armed_hb = px4._pack(px4.mav.heartbeat_encode(2, 12, 0x81 | mavlink.MAV_MODE_FLAG_SAFETY_ARMED, 0, 4))
    link.receive(armed_hb, 0.0)
    assert link.last_heartbeat is not None and link.last_heartbeat.armed
    link.drain()
    with pytest.raises(SigningError, match="armed"):
        provision(link, KEY, 0.1)
    assert link.drain() == [] and link.codec.signing is None
