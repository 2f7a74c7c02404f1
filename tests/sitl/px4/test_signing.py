"""The emulator's MAVLink 2 signing against the companion's bridge, byte for byte, as PX4 does it."""

from __future__ import annotations

import math
import os
import stat
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import development as mavlink

from companion.messages import Heartbeat
from px4_bridge.config import BridgeConfig
from px4_bridge.link import AutopilotLink
from px4_bridge.signing import LinkSigning, SigningError, SigningKeyStore, provision, rejection_reason
from sitl.config import load_sitl_config
from sitl.emulator import Px4Emulator
from sitl.scenario import load_scenario

DT = 1.0 / 400.0
NAN = math.nan
KEY = bytes(range(1, 33))
OTHER = bytes(range(101, 133))
ARM, DO_SET_MODE = 400, 176


def key_file(tmp_path: Path, key: bytes = KEY, ts: int = 50_000_000) -> Path:
    p = tmp_path / "mavlink-key"
    SigningKeyStore(p).save(key, ts)
    return p


class Pair:
    """The emulator and the companion's AutopilotLink on the api link, stepped together."""

    def __init__(self, emu_key: Path | None, companion_key: Path | None, seed: int = 4) -> None:
        sitl = load_sitl_config(overrides={"signing": {"key_file": str(emu_key) if emu_key else ""}})
        self.em = Px4Emulator(sitl, load_scenario("default"), np.random.default_rng(seed))
        self.link = AutopilotLink(
            BridgeConfig(signing_key_file=str(companion_key) if companion_key else "", target_component=1),
            datagrams=True,
        )
        self.from_emulator: list[bytes] = []
        self.to_emulator: list[bytes] = []
        self.msgs: list[object] = []

    @property
    def t(self) -> float:
        return self.em.t_s

    def run(self, seconds: float) -> None:
        for i in range(int(round(seconds / DT))):
            self.em.step(DT)
            t = self.em.t_s
            for pkt in self.em.drain("api"):
                self.from_emulator.append(pkt)
                self.msgs += self.link.receive(pkt, t)
            if i % 4 == 0:  # 100 Hz control loop
                self.link.tick(t, healthy=True)
            self.send(self.link.drain())

    def send(self, pkts: list[bytes]) -> None:
        for pkt in pkts:
            self.to_emulator.append(pkt)
            self.em.receive(pkt, self.em.t_s, "api")

    def command(self, command: int, *params: float) -> bytes:
        """A COMMAND_LONG from the companion (signed when it has a key); returns its bytes."""
        p = tuple(params) + (0.0,) * (7 - len(params))
        self.link.codec.advance_signing(self.t)
        pkt = self.link.codec.encode_command_long(command, p, 1, 1)
        self.send([pkt])
        return pkt

    def acks(self, command: int) -> list[int]:
        return [m.result for m in self.msgs if type(m).__name__ == "CommandAck" and m.command == command]  # type: ignore[attr-defined]


def stranger(key: bytes | None, ts: int = 50_000_000) -> mavlink.MAVLink:
    """A second sender on the same link: a ground station id, unsigned or with its own key."""
    mav = mavlink.MAVLink(None, 255, 190)
    if key is not None:
        LinkSigning(mav, key, ts).advance(0.0)
    return mav


def stranger_commands(mav: mavlink.MAVLink) -> list[bytes]:
    return [
        mav.command_long_encode(1, 1, ARM, 0, 1.0, 21196.0, 0, 0, 0, 0, 0).pack(mav),  # forced arm
        mav.command_long_encode(1, 1, DO_SET_MODE, 0, 1.0, 4.0, 3.0, 0, 0, 0, 0).pack(mav),  # AUTO.LOITER
        mav.command_long_encode(1, 1, 185, 0, 1.0, 0, 0, 0, 0, 0, 0).pack(mav),  # flight termination
    ]


def test_signed_link_round_trip_codec_and_endpoint(tmp_path: Path) -> None:
    p = key_file(tmp_path)
    pair = Pair(p, p)
    pair.run(2.0)
    assert pair.em.endpoint.signing.enabled
    assert len(pair.from_emulator) > 500 and len(pair.to_emulator) > 5
    # everything on the wire is signed, both ways, and nothing was refused
    assert all(pkt[2] & mavlink.MAVLINK_IFLAG_SIGNED for pkt in pair.from_emulator + pair.to_emulator)
    stats = pair.link.stats
    assert not any(stats[k] for k in ("signing_bad_signature", "signing_replayed", "signing_unsigned_rejected"))
    assert pair.link.codec.signing is not None and pair.link.codec.signing.stats["good"] == stats["packets_ok"]
    assert pair.em.endpoint.stats["signing_rejected"] == 0
    assert any(isinstance(m, Heartbeat) for m in pair.msgs)
    assert (1, 191) in pair.em.endpoint.peers("api")  # the companion's heartbeat was accepted
    assert pair.em.endpoint.signing.link_stats("api")["good"] == len(pair.to_emulator)
    # the stream-rate requests were acknowledged, i.e. the signed commands were executed
    assert pair.link.stats["command_acked"] + pair.link.stats["command_accepted"] >= 1 or any(
        type(m).__name__ == "CommandAck" for m in pair.msgs)


def test_unsigned_and_wrongly_signed_stranger_changes_nothing(tmp_path: Path) -> None:
    p = key_file(tmp_path)
    pair = Pair(p, p)
    pair.run(0.5)
    nav0 = pair.em.output.nav_state
    n_from = len(pair.from_emulator)
    for mav in (stranger(None), stranger(OTHER)):
        for pkt in stranger_commands(mav):
            pair.em.receive(pkt, pair.t, "api")
    pair.run(0.5)
    assert not pair.em.commander.armed and pair.em.output.nav_state == nav0 and not pair.em.output.terminated
    st = pair.em.endpoint.stats
    assert (st["signing_unsigned_rejected"], st["signing_bad_signature"], st["signing_rejected"]) == (3, 3, 6)
    acks = [mavlink.MAVLink(None).parse_buffer(pkt) for pkt in pair.from_emulator[n_from:]]
    assert not any(m.get_type() == "COMMAND_ACK" and m.command in (ARM, DO_SET_MODE, 185)
                   for ms in acks if ms for m in ms)
    # the companion, signing with the key, is obeyed on the same link
    pair.command(ARM, 1.0)
    pair.run(0.3)
    assert pair.em.commander.armed and pair.acks(ARM) == [0]


def test_replayed_signed_command_is_rejected(tmp_path: Path) -> None:
    p = key_file(tmp_path)
    pair = Pair(p, p)
    pair.run(0.5)
    arm = pair.command(ARM, 1.0)  # captured by an eavesdropper
    pair.run(0.3)
    assert pair.em.commander.armed
    pair.command(ARM, 0.0)  # disarm on the ground
    pair.run(0.3)
    assert not pair.em.commander.armed
    pair.em.receive(arm, pair.t, "api")  # played back later
    pair.run(0.3)
    assert not pair.em.commander.armed
    assert pair.em.endpoint.stats["signing_replayed"] == 1 and pair.em.endpoint.stats["signing_rejected"] == 1
    assert rejection_reason(arm, KEY) == "replayed"
    # a replay from the autopilot's side is refused by the bridge too
    old = pair.from_emulator[10]
    assert pair.link.receive(old, pair.t) == [] and pair.link.stats["signing_replayed"] == 1


def test_provisioning_refused_while_armed_and_kept_across_restarts(tmp_path: Path) -> None:
    emu_file = tmp_path / "px4-key"  # the emulator's storage: empty until SETUP_SIGNING
    pair = Pair(emu_file, None)
    pair.run(0.5)
    assert not pair.em.endpoint.signing.enabled and not emu_file.exists()
    provision(pair.link, KEY, pair.t, initial_timestamp=60_000_000)
    pair.send(pair.link.drain())
    pair.run(0.5)
    assert pair.em.endpoint.signing.enabled and pair.em.endpoint.stats["signing_rejected"] == 0
    stored = SigningKeyStore(emu_file).load()  # written as PX4 does, 0600
    assert stored.secret_key == KEY and stored.timestamp == 60_000_000
    assert stat.S_IMODE(emu_file.stat().st_mode) == 0o600
    assert pair.from_emulator[-1][2] & 1 and rejection_reason(pair.from_emulator[-1], KEY) == "replayed"
    assert pair.link.stats["signing_unsigned_rejected"] == 0  # once signed, the autopilot stays signed
    pair.command(ARM, 1.0)
    pair.run(0.3)
    assert pair.em.commander.armed
    # armed: the bridge will not send a new key; one from a ground station holding the current key
    # (so correctly signed) is refused by the autopilot, with a STATUSTEXT
    with pytest.raises(SigningError, match="armed"):
        provision(pair.link, OTHER, pair.t)
    gcs = stranger(KEY, ts=70_000_000)
    pair.em.receive(gcs.setup_signing_encode(1, 1, list(OTHER), 80_000_000).pack(gcs), pair.t, "api")
    pair.run(0.2)
    ep = pair.em.endpoint
    assert ep.stats["setup_signing_refused"] == 1 and ep.signing.secret_key == KEY
    texts = [m.text for m in pair.msgs if type(m).__name__ == "StatusText"]  # type: ignore[attr-defined]
    assert any("SETUP_SIGNING refused" in t for t in texts)
    assert SigningKeyStore(emu_file).load().secret_key == KEY
    # a restarted emulator reads the key back and signs at once
    again = Pair(emu_file, emu_file)
    again.run(0.3)
    assert again.em.endpoint.signing.enabled and again.from_emulator[0][2] & 1
    assert any(isinstance(m, Heartbeat) for m in again.msgs)


def test_all_zero_key_turns_signing_off_and_px4_exceptions_pass(tmp_path: Path) -> None:
    p = key_file(tmp_path)
    pair = Pair(p, p)
    pair.run(0.3)
    radio = stranger(None)
    pkt = radio.radio_status_encode(200, 180, 90, 10, 20, 0, 0).pack(radio)  # unsigned RADIO_STATUS
    pair.em.receive(pkt, pair.t, "api")
    assert pair.em.endpoint.stats["signing_rejected"] == 0
    assert pair.em.endpoint.signing.link_stats("api")["unsigned_accepted"] == 1
    # an unsigned all-zero key is refused like any unsigned message; a signed one turns signing off
    off = stranger(None)
    pair.em.receive(off.setup_signing_encode(1, 1, [0] * 32, 0).pack(off), pair.t, "api")
    assert pair.em.endpoint.signing.enabled and pair.em.endpoint.stats["signing_unsigned_rejected"] == 1
    provision(pair.link, bytes(32), pair.t, initial_timestamp=0)
    pair.send(pair.link.drain())
    pair.run(0.3)
    assert not pair.em.endpoint.signing.enabled
    assert not pair.from_emulator[-1][2] & 1 and SigningKeyStore(p).load().enabled is False


def test_emulator_refuses_a_key_file_readable_by_others(tmp_path: Path) -> None:
    p = key_file(tmp_path)
    os.chmod(p, 0o644)
    with pytest.raises(SigningError, match="must be 0600"):
        Pair(p, None)


def test_same_key_file_same_seed_same_bytes(tmp_path: Path) -> None:
    def fly() -> list[bytes]:
        p = key_file(tmp_path)  # rewritten identically before each run
        pair = Pair(p, p, seed=9)
        pair.run(1.0)
        pair.command(ARM, 1.0)
        pair.run(0.5)
        return pair.from_emulator + pair.to_emulator

    a, b = fly(), fly()
    assert len(a) > 300 and a == b


@pytest.mark.slow
def test_default_scenario_lands_with_signing_on(tmp_path: Path) -> None:
    from companion.config.companion import load_companion_config
    from sitl.mission_sim import simulate

    p = key_file(tmp_path)
    sitl = load_sitl_config(overrides={"signing": {"key_file": str(p)}})
    cfg = load_companion_config(overrides={"bridge": {"signing_key_file": str(p)}})
    run = simulate(load_scenario("default"), sitl, cfg)
    assert run.result.outcome == "landed_on_platform", run.result.reason
    link = run.core.link
    # every packet PX4 sends the companion is signed and checked: about 313 a simulated second
    assert link.codec.signing is not None and link.codec.signing.stats["good"] > 250 * run.result.sim_time_s
    assert link.stats["signing_bad_signature"] == link.stats["signing_unsigned_rejected"] == 0
    assert run.emulator.endpoint.stats["signing_rejected"] == 0
    assert run.emulator.endpoint.signing.link_stats("api")["good"] > 1000


def test_deckland_check_against_deckland_sitl_both_signing(tmp_path: Path) -> None:
    """Real time over UDP: `deckland sitl` and `deckland check` sharing a key file -> PASS; a
    companion without the key sees the autopilot sign -> FAIL; a wider key file -> refused."""
    from px4_bridge.signing import _main
    from tests.companion.ops.test_check_emulator import Emulator, run_check, statuses

    key = tmp_path / "mavlink-key"
    assert _main(["--generate", str(key)]) == 0
    emu = Emulator(tmp_path, f"signing:\n  key_file: {key}\n", camera=False)
    try:
        signed_cfg = tmp_path / "companion.yaml"
        signed_cfg.write_text(f"bridge:\n  signing_key_file: {key}\nlog:\n  directory: {tmp_path}\n")
        rc, items, err = run_check(emu.url, signed_cfg, "--yes", "--no-camera")
        by = {i["item"]: i for i in items}
        assert by["signing"]["status"] == "PASS", (by.get("signing"), err)
        assert by["signing"]["value"] == "signed" and "0600" in str(by["signing"]["reason"])
        assert statuses(items)["link"] in ("PASS", "WARN")
        assert SigningKeyStore(key).load().timestamp > 0  # the check saved where its timestamps got to
        plain_cfg = tmp_path / "plain.yaml"
        plain_cfg.write_text(f"log:\n  directory: {tmp_path}\n")
        rc, items, _ = run_check(emu.url, plain_cfg, "--yes", "--no-camera")
        by = {i["item"]: i for i in items}
        assert by["signing"]["status"] == "FAIL" and "no key" in str(by["signing"]["reason"])
        os.chmod(key, 0o640)
        rc, items, _ = run_check(emu.url, signed_cfg, "--yes", "--no-camera")
        by = {i["item"]: i for i in items}
        assert rc == 1 and by["link"]["status"] == "FAIL" and "must be 0600" in str(by["link"]["reason"])
    finally:
        emu.stop()


def test_a_stranger_cannot_replace_the_key(tmp_path: Path) -> None:
    p = key_file(tmp_path)
    pair = Pair(p, p)
    pair.run(0.3)
    for mav in (stranger(None), stranger(OTHER)):  # unsigned, and signed with its own key
        pair.em.receive(mav.setup_signing_encode(1, 1, list(OTHER), 90_000_000).pack(mav), pair.t, "api")
    pair.run(0.3)
    ep = pair.em.endpoint
    assert ep.signing.secret_key == KEY and SigningKeyStore(p).load().secret_key == KEY
    assert (ep.stats["signing_unsigned_rejected"], ep.stats["signing_bad_signature"]) == (1, 1)
    assert ep.signing.stats["setup_signing_accepted"] == 0
    assert pair.link.stats["signing_bad_signature"] == 0  # the companion still hears the autopilot
    assert sum(isinstance(m, Heartbeat) for m in pair.msgs) >= 1
