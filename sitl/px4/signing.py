"""PX4's MAVLink 2 signing for the emulator's links (PX4's ``MavlinkSignControl``).

PX4 keeps one key file (32 key bytes + uint64 timestamp, mode 0600) and reads it at start; a key
that is not all zero (or a non-zero timestamp) turns signing on. With a key every link signs what
it sends and rejects unsigned packets except RADIO_STATUS, ADSB_VEHICLE and COLLISION; packets
with a wrong signature or a timestamp not newer than the last of their stream are rejected (the
checks and counters are ``px4_bridge.signing.LinkSigning``'s, one per pymavlink object, with the
link's index as the link id: "api" 0, "gcs" 1).

SETUP_SIGNING (256) addressed to this system sets the key and the timestamp on every link and
writes the key file; an all-zero key with timestamp 0 turns signing off (it must itself be signed
with the current key, since unsigned packets are already rejected then). While the vehicle is
armed SETUP_SIGNING is refused: the key stays, a STATUSTEXT says why and ``setup_signing_refused``
counts it. Without a key (and without a key file) everything is accepted, as PX4 does with
signing unconfigured, and the first SETUP_SIGNING provisions the key.

Timestamps follow the simulated clock (``advance(t_s)``), starting at the stored timestamp, so a
seeded lockstep run gives the same bytes every time. The real-time server calls ``use_wall_clock``
(PX4 with a real-time clock): a peer that starts its timestamps from the wall clock would
otherwise refuse the emulator's packets as more than a minute old until the emulator has heard it.
"""

from __future__ import annotations

import logging
from collections import Counter
from typing import Any

from px4_bridge.signing import (
    KEY_LENGTH,
    LinkSigning,
    SigningKeyStore,
    key_fingerprint,
    rejection_reason,
    timestamp_of_unix,
)

log = logging.getLogger(__name__)


class Px4Signing:
    """Signing state of the emulator's links (see the module docstring).

    ``links``: name -> object with ``mav`` and ``vio_mav`` (pymavlink ``MAVLink``), in link-id
    order. ``stats``: unsigned_rejected, bad_signature, replayed, setup_signing_accepted,
    setup_signing_refused, setup_signing_disabled.
    """

    def __init__(self, links: dict[str, Any]) -> None:
        self.links = links
        self.store: SigningKeyStore | None = None
        self.secret_key: bytes | None = None
        self.per_link: dict[str, list[LinkSigning]] = {}
        self.stats: Counter[str] = Counter()
        self._t_s = 0.0
        self._wall: tuple[float, float] | None = None  # (Unix s, sim s) when on a wall clock

    @property
    def enabled(self) -> bool:
        return self.secret_key is not None

    def attach_store(self, key_file: str) -> None:
        """Use ``key_file`` as PX4's key storage: load it when present (0600 or refused)."""
        if not key_file:
            return
        self.store = SigningKeyStore(key_file)
        if self.store.exists():
            stored = self.store.load()
            if stored.enabled:
                self.enable(stored.secret_key, stored.timestamp)
                log.info("MAVLink signing key loaded (%s)", key_fingerprint(stored.secret_key))

    def enable(self, secret_key: bytes, timestamp: int) -> None:
        self.secret_key = bytes(secret_key)
        self.per_link = {}
        for link_id, (name, lk) in enumerate(self.links.items()):
            signings = [LinkSigning(m, self.secret_key, timestamp, link_id=link_id, require_signed=True)
                        for m in (lk.mav, lk.vio_mav)]
            for s in signings:
                s.advance(self._t_s)
                if self._wall is not None:
                    s.rebase(self._wall_timestamp(self._t_s), self._t_s)
            self.per_link[name] = signings
        self.stats["keys_set"] += 1

    def use_wall_clock(self, unix_s: float, t_s: float) -> None:
        """Outgoing timestamps from the wall clock: ``unix_s`` is the Unix time at sim time ``t_s``."""
        self._wall = (unix_s, t_s)
        for signings in self.per_link.values():
            for s in signings:
                s.rebase(self._wall_timestamp(t_s), t_s)

    def _wall_timestamp(self, t_s: float) -> int:
        assert self._wall is not None
        unix0, t0 = self._wall
        return timestamp_of_unix(unix0 + (t_s - t0))

    def disable(self) -> None:
        for signings in self.per_link.values():
            for s in signings:
                s.disable()
        self.per_link = {}
        self.secret_key = None

    def advance(self, t_s: float) -> None:
        """Outgoing timestamps follow the simulated clock ``t_s`` (s)."""
        self._t_s = t_s
        for signings in self.per_link.values():
            for s in signings:
                s.advance(t_s)

    def rejected(self, frame: bytes) -> str:
        """Count a frame the signing check refused; return the reason."""
        assert self.secret_key is not None
        reason = rejection_reason(frame, self.secret_key)
        self.stats[reason] += 1
        return reason

    def link_stats(self, link: str) -> Counter[str]:
        """The receive checks of ``link`` (good, bad_signature, replayed, unsigned_rejected, ...)."""
        signings = self.per_link.get(link)
        return Counter(signings[0].stats) if signings else Counter()

    def setup_signing(self, msg: Any, armed: bool) -> str:
        """Handle SETUP_SIGNING; returns "" when applied, else the refusal text (for a STATUSTEXT)."""
        if armed:
            self.stats["setup_signing_refused"] += 1
            return "SETUP_SIGNING refused: vehicle armed"
        key = bytes(int(b) & 0xFF for b in msg.secret_key)
        if len(key) != KEY_LENGTH:
            self.stats["setup_signing_refused"] += 1
            return "SETUP_SIGNING refused: key length"
        ts = int(msg.initial_timestamp)
        if ts == 0 and not any(key):
            self.disable()
            self.stats["setup_signing_disabled"] += 1
            log.info("MAVLink signing key cleared via SETUP_SIGNING")
        else:
            self.enable(key, ts)
            self.stats["setup_signing_accepted"] += 1
            log.info("MAVLink signing key updated via SETUP_SIGNING (%s)", key_fingerprint(key))
        if self.store is not None:
            self.store.save(key, ts)
        return ""
