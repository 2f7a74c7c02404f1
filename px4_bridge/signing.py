"""MAVLink 2 signing between the companion and PX4: key store, per-object signing state, provisioning.

What signing is (PX4_FACTS.md "MAVLink 2 signing"): a 32-byte secret key shared by both ends; a
signed packet carries a link id, a 48-bit timestamp (10 us units since 2015-01-01 00:00 UTC) and
the first 6 bytes of SHA-256(key, header, payload, CRC, link id, timestamp). A receiver keeps the
last timestamp per stream (link id, system, component) and rejects anything not newer (replay).

Key file. ``SigningKeyStore(path)`` keeps the key and the last timestamp in PX4's own layout
(``mavlink_sign_control.cpp``): 32 key bytes, then the timestamp as a little-endian uint64, 40
bytes in all. The file is created with mode 0600 and a file readable by group or others is
refused (``SigningError``): whoever reads the key can fly the vehicle.

Timestamps. pymavlink stamps an outgoing packet with ``mav.signing.timestamp`` and adds one. Left
alone it would start from the wall clock, which breaks lockstep determinism; here the caller's
clock drives it instead (``LinkSigning.advance(t_s)``): ``base + (t_s - t0_s) * 1e5``, never going
backwards. ``base`` is the stored timestamp plus ``RESTART_MARGIN`` (packets sent after the last
save must not be repeated after a restart), or the wall clock when the edge passes one and it is
later.

Receiving. pymavlink's ``check_signature`` records a stream's timestamp before it checks the
hash, so one packet with a wrong key and a far-future timestamp would lock the real sender out.
``LinkSigning`` replaces it on its object with the reference C library's order: hash first, then
the timestamp (newer than the stream's last; a new stream no more than 60 s behind our own
timestamp), and only an authentic packet updates any state. Unsigned packets are accepted only
when ``require_signed`` is off, or for PX4's exceptions (RADIO_STATUS, ADSB_VEHICLE, COLLISION);
a packet with a wrong signature or an old timestamp only for those exceptions.

CLI: ``python -m px4_bridge.signing --generate FILE`` writes a new random key (timestamp 0) with
mode 0600; ``--show FILE`` prints its timestamp and the key's fingerprint (never the key).
"""

from __future__ import annotations

import argparse
import hashlib
import logging
import math
import os
import secrets
import stat
import struct
import sys
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from companion.config.schema import ConfigError

if TYPE_CHECKING:
    from px4_bridge.link import AutopilotLink

log = logging.getLogger(__name__)

KEY_LENGTH = 32
FILE_LENGTH = KEY_LENGTH + 8
SIGNING_EPOCH_UNIX_S = 1420070400  # 2015-01-01 00:00:00 UTC
TICKS_PER_S = 100_000  # timestamp unit: 10 us
NEW_STREAM_MAX_BEHIND = 60 * TICKS_PER_S  # the C library's 6000 * 1000: a new stream may lag 1 minute
TIMESTAMP_SAVE_INTERVAL_S = 10.0  # the bridge rewrites the stored timestamp this often
RESTART_MARGIN = int(2 * TIMESTAMP_SAVE_INTERVAL_S * TICKS_PER_S)  # > what a save interval can add
MAX_STREAMS = 16  # MAVLINK_MAX_SIGNING_STREAMS of the C library
MSG_ID_SETUP_SIGNING = 256
# PX4 (mavlink_sign_control.cpp unsigned_messages[]): accepted even unsigned
PX4_UNSIGNED_OK = frozenset({109, 246, 247})  # RADIO_STATUS, ADSB_VEHICLE, COLLISION
_TS_MAX = (1 << 48) - 1


class SigningError(ConfigError):
    """A key file that is missing, malformed or readable by others (exit 2 from the CLI)."""

    def __init__(self, message: str) -> None:
        ValueError.__init__(self, message)  # the whole message names the file already
        self.source = "signing"
        self.key = "signing_key_file"
        self.problem = message


def timestamp_of_unix(unix_s: float) -> int:
    """Signing timestamp (10 us units since 2015-01-01 UTC) of a Unix time in seconds."""
    return max(0, int((unix_s - SIGNING_EPOCH_UNIX_S) * TICKS_PER_S))


def key_fingerprint(key: bytes) -> str:
    """First 8 hex digits of SHA-256(key): names a key in logs without revealing it."""
    return hashlib.sha256(key).hexdigest()[:8]


def generate_key() -> bytes:
    """32 bytes from the operating system's CSPRNG (a secret, so not from a seeded Generator)."""
    return secrets.token_bytes(KEY_LENGTH)


@dataclass(frozen=True)
class StoredKey:
    secret_key: bytes  # 32 bytes
    timestamp: int  # last signing timestamp saved, 10 us units since 2015-01-01

    @property
    def enabled(self) -> bool:
        """PX4's rule: an all-zero key with timestamp 0 means signing is off."""
        return self.timestamp != 0 or any(self.secret_key)


class SigningKeyStore:
    """The key file: 32 key bytes + uint64 LE timestamp, mode 0600 (see the module docstring)."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)

    def exists(self) -> bool:
        return self.path.exists()

    def check_permissions(self) -> int:
        """The file's mode bits; SigningError when group or others may read or write it."""
        try:
            mode = stat.S_IMODE(self.path.stat().st_mode)
        except FileNotFoundError:
            raise SigningError(f"{self.path}: signing key file not found "
                               f"(create one with `python -m px4_bridge.signing --generate {self.path}`)") from None
        if mode & 0o077:
            raise SigningError(f"{self.path}: signing key file has mode {mode:04o}; it must be 0600 "
                               f"(chmod 600 {self.path})")
        return mode

    def load(self) -> StoredKey:
        """Key and timestamp; SigningError for wider permissions or a file that is not 40 bytes."""
        self.check_permissions()
        data = self.path.read_bytes()
        if len(data) != FILE_LENGTH:
            raise SigningError(f"{self.path}: a signing key file has {FILE_LENGTH} bytes (32 key + 8 timestamp), "
                               f"this one {len(data)}")
        (ts,) = struct.unpack("<Q", data[KEY_LENGTH:])
        return StoredKey(bytes(data[:KEY_LENGTH]), int(ts))

    def save(self, secret_key: bytes, timestamp: int) -> None:
        """Write key and timestamp atomically (temporary file, fsync, rename), mode 0600."""
        if len(secret_key) != KEY_LENGTH:
            raise SigningError(f"a signing key has {KEY_LENGTH} bytes, not {len(secret_key)}")
        if not 0 <= timestamp <= 0xFFFFFFFFFFFFFFFF:
            raise SigningError(f"signing timestamp out of range: {timestamp}")
        tmp = self.path.with_name(self.path.name + ".tmp")
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        try:
            os.fchmod(fd, 0o600)  # O_CREAT's mode only applies to a new file
            os.write(fd, bytes(secret_key) + struct.pack("<Q", timestamp))
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, self.path)

    def save_timestamp(self, timestamp: int) -> bool:
        """Store ``timestamp`` when it is newer than the stored one; True if written."""
        stored = self.load()
        if timestamp <= stored.timestamp:
            return False
        self.save(stored.secret_key, timestamp)
        return True


def startup_timestamp(stored_timestamp: int, wall_unix_s: float | None = None) -> int:
    """Where a restarted sender's timestamps begin: past anything it may have sent before.

    ``stored + RESTART_MARGIN`` covers the packets sent after the last save; the wall clock, when
    the caller (an asyncio edge) passes one, wins when later. Lockstep passes none: deterministic.
    """
    ts = stored_timestamp + RESTART_MARGIN
    if wall_unix_s is not None:
        ts = max(ts, timestamp_of_unix(wall_unix_s))
    return min(ts, _TS_MAX)


class LinkSigning:
    """Signing on one pymavlink ``MAVLink`` object: outgoing signatures, incoming checks, counters.

    ``timestamp``: where outgoing timestamps start (10 us units since 2015), at the first time
    ``advance`` is given. ``require_signed``: reject unsigned packets except ``accept_unsigned``
    (PX4's exceptions). ``stats``: good, bad_signature, replayed, unsigned_accepted,
    unsigned_rejected, exception_accepted (a wrongly signed exception message let through).
    """

    def __init__(
        self,
        mav: Any,
        secret_key: bytes,
        timestamp: int,
        *,
        link_id: int = 0,
        require_signed: bool = True,
        accept_unsigned: frozenset[int] = PX4_UNSIGNED_OK,
    ) -> None:
        if len(secret_key) != KEY_LENGTH:
            raise SigningError(f"a signing key has {KEY_LENGTH} bytes, not {len(secret_key)}")
        self.mav = mav
        self.secret_key = bytes(secret_key)
        self.require_signed = require_signed
        self.accept_unsigned = accept_unsigned
        self.stats: Counter[str] = Counter()
        self._base = int(timestamp)
        self._t0_s: float | None = None
        self._signed_failed = False
        sig = mav.signing
        sig.secret_key = self.secret_key
        sig.sign_outgoing = True
        sig.link_id = link_id & 0xFF
        sig.timestamp = int(timestamp)
        sig.stream_timestamps = {}
        sig.allow_unsigned_callback = self._allow_unsigned
        mav.check_signature = self._check_signature  # instance attribute: decode() calls this

    @property
    def timestamp(self) -> int:
        """The timestamp the next outgoing packet will carry."""
        return int(self.mav.signing.timestamp)

    def advance(self, t_s: float) -> int:
        """Move the outgoing timestamp to the caller's clock ``t_s`` (s); never backwards."""
        if t_s != t_s:  # NaN: no time known, keep counting packets
            return self.timestamp
        if self._t0_s is None:
            self._t0_s = t_s
        clock = self._base + int((t_s - self._t0_s) * TICKS_PER_S)
        sig = self.mav.signing
        if clock > sig.timestamp:
            sig.timestamp = min(clock, _TS_MAX)
        return int(sig.timestamp)

    def rebase(self, timestamp: int, t_s: float) -> None:
        """From ``t_s`` on, outgoing timestamps follow ``timestamp`` (a wall-clock start, say);
        they still never go backwards."""
        self._base = max(int(timestamp), self.timestamp)
        self._t0_s = t_s
        self.advance(t_s)

    def disable(self) -> None:
        """Stop signing and checking (an all-zero key from SETUP_SIGNING)."""
        sig = self.mav.signing
        sig.secret_key = None
        sig.sign_outgoing = False
        sig.allow_unsigned_callback = None
        sig.stream_timestamps = {}
        self.mav.__dict__.pop("check_signature", None)

    # --- pymavlink hooks ------------------------------------------------------------------

    def _check_signature(self, msgbuf: bytearray, src_system: int, src_component: int) -> bool:
        sig = self.mav.signing
        h = hashlib.sha256()
        h.update(self.secret_key)
        h.update(msgbuf[:-6])
        if h.digest()[:6] != bytes(msgbuf[-6:]):
            self.stats["bad_signature"] += 1
            self._signed_failed = True
            return False
        link_id = msgbuf[-13]
        tlow, thigh = struct.unpack("<IH", msgbuf[-12:-6])
        ts = tlow + (thigh << 32)
        key = (link_id, src_system, src_component)
        last = sig.stream_timestamps.get(key)
        if last is not None:
            if ts <= last:
                self.stats["replayed"] += 1
                self._signed_failed = True
                return False
        else:
            if ts + NEW_STREAM_MAX_BEHIND < sig.timestamp:
                self.stats["replayed"] += 1  # a new stream far in the past: a recording played back
                self._signed_failed = True
                return False
            if len(sig.stream_timestamps) >= MAX_STREAMS:
                self.stats["too_many_streams"] += 1
                self._signed_failed = True
                return False
        sig.stream_timestamps[key] = ts
        sig.timestamp = max(sig.timestamp, ts)
        self.stats["good"] += 1
        return True

    def _allow_unsigned(self, mav: Any, msg_id: int) -> bool:
        signed_failed, self._signed_failed = self._signed_failed, False
        if msg_id in self.accept_unsigned:
            self.stats["exception_accepted" if signed_failed else "unsigned_accepted"] += 1
            return True
        if signed_failed:  # a wrong signature or an old timestamp: never accepted for other messages
            return False
        if not self.require_signed:
            self.stats["unsigned_accepted"] += 1
            return True
        self.stats["unsigned_rejected"] += 1
        return False


class TimestampSaver:
    """Writes a link's signing timestamp back to its key file every ``interval_s`` (IO: for the
    asyncio edges, never for lockstep, whose runs must not change their input file)."""

    def __init__(self, store: SigningKeyStore, interval_s: float = TIMESTAMP_SAVE_INTERVAL_S) -> None:
        self.store = store
        self.interval_s = interval_s
        self._next_s = -math.inf
        self.saves = 0

    def maybe_save(self, timestamp: int | None, t_s: float, force: bool = False) -> bool:
        """Save ``timestamp`` when the interval has passed (or ``force``); True when written."""
        if timestamp is None or not (force or t_s >= self._next_s):
            return False
        self._next_s = t_s + self.interval_s
        try:
            written = self.store.save_timestamp(timestamp)
        except (OSError, SigningError) as exc:  # a full disk must not stop the link; the margin covers it
            log.warning("signing timestamp not saved: %s", exc)
            return False
        self.saves += int(written)
        return written


def rejection_reason(frame: bytes | bytearray, secret_key: bytes) -> str:
    """Why a whole frame failed the signing check: "unsigned_rejected", "bad_signature" (wrong
    key or altered bytes) or "replayed" (authentic, but its timestamp is not newer)."""
    if frame[0] != 0xFD or not frame[2] & 0x01:  # MAVLink 1, or MAVLINK_IFLAG_SIGNED not set
        return "unsigned_rejected"
    h = hashlib.sha256(secret_key)
    h.update(bytes(frame[:-6]))
    return "replayed" if h.digest()[:6] == bytes(frame[-6:]) else "bad_signature"


def provision(link: AutopilotLink, secret_key: bytes, t_s: float, initial_timestamp: int | None = None,
              *, require_signed: bool | None = None) -> int:
    """Send SETUP_SIGNING with ``secret_key`` to the autopilot and sign with it from then on.

    The SETUP_SIGNING packet goes out under the link's current state (unsigned before the first
    key, signed with the old key when changing it, as PX4 requires). ``initial_timestamp``
    defaults to the link's current timestamp (its clock at ``t_s``). PX4 sends no answer, and it
    refuses SETUP_SIGNING while armed (with a STATUSTEXT only); since this side switches keys at
    once, a vehicle last heard armed is refused here (SigningError) rather than leaving the two
    ends with different keys. Returns the initial timestamp.
    """
    if len(secret_key) != KEY_LENGTH:
        raise SigningError(f"a signing key has {KEY_LENGTH} bytes, not {len(secret_key)}")
    if link.last_heartbeat is not None and link.last_heartbeat.armed:
        raise SigningError("SETUP_SIGNING not sent: the vehicle is armed (PX4 refuses it then)")
    codec = link.codec
    current = codec.signing
    if initial_timestamp is None:
        initial_timestamp = current.advance(t_s) + 1 if current is not None else RESTART_MARGIN
    link.queue_setup_signing(secret_key, initial_timestamp, t_s)
    required = link.cfg.require_signed if require_signed is None else require_signed
    if any(secret_key) or initial_timestamp:
        codec.enable_signing(secret_key, initial_timestamp + 1, required)
        codec.signing.advance(t_s)  # type: ignore[union-attr]
    else:
        codec.disable_signing()
    return initial_timestamp


def _main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m px4_bridge.signing", description=__doc__.split("\n\n")[0])
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--generate", metavar="FILE", help="write a new random key (timestamp 0), mode 0600")
    g.add_argument("--show", metavar="FILE", help="print the key's fingerprint and stored timestamp")
    p.add_argument("--force", action="store_true", help="with --generate: replace an existing file")
    args = p.parse_args(argv)
    try:
        if args.generate:
            store = SigningKeyStore(args.generate)
            if store.exists() and not args.force:
                raise SigningError(f"{store.path} exists; pass --force to replace its key")
            key = generate_key()
            store.save(key, 0)
            print(f"wrote {store.path} (mode 0600, key {key_fingerprint(key)}); set bridge.signing_key_file "
                  f"and sitl signing.key_file to it")
        else:
            stored = SigningKeyStore(args.show).load()
            print(f"key {key_fingerprint(stored.secret_key)} timestamp {stored.timestamp} "
                  f"({stored.timestamp / TICKS_PER_S:.0f} s since 2015-01-01)"
                  + ("" if stored.enabled else "; all zero: signing off"))
    except (SigningError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(_main())
