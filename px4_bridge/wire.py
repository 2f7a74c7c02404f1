"""MAVLink 2 frames without pymavlink message objects: the hot path of lockstep SITL and the codec.

pymavlink builds a Python object per message (constructor, attribute per field, header object, CRC
object), which at the ~600 messages per simulated second of the lockstep link costs more than the
physics. This module packs and unpacks the same bytes with one precompiled ``struct.Struct`` per
message type, generated from pymavlink's own message classes (``fieldnames``, ``ordered_fieldnames``,
``array_lengths``, ``crc_extra``, ``unpacker``), so the layouts cannot drift from the dialect:

- ``payload_packer(cls)``: a function taking the arguments of ``MAVLink.<name>_encode`` (same
  order, same defaults) and returning the full wire-order payload, exactly ``cls.pack``'s struct;
- ``frame_v2(payload, msg_id, crc_extra, seq, system_id, component_id)``: an unsigned MAVLink 2
  frame, trailing zeros of the payload stripped as pymavlink does (at least one byte kept), CRC-16
  (MCRF4XX, with CRC_EXTRA) over header and payload; ``frame_for(mav, ...)`` the same from a
  pymavlink ``MAVLink`` object's ids and sequence number, advanced and counted (``count_sent``);
- ``record_unpacker(cls)``: payload bytes (possibly truncated) -> a named tuple whose fields are
  the message's ``fieldnames`` with pymavlink's decoded values (arrays as lists, strings stripped);
- ``crc_ok(frame, header_len, payload_len, crc_extra)``: the frame's CRC check.

Signed frames and signing keys are not handled here: callers fall back to pymavlink for them.
"""

from __future__ import annotations

import inspect
import struct
from collections import namedtuple
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import common as _common

_mcrf4xx = getattr(_common, "mcrf4xx", None)  # fastcrc's C CRC, as pymavlink itself uses when installed

_HEADER_V2 = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")
STX_V2 = 0xFD


def crc16(data: bytes | bytearray | memoryview) -> int:
    """X.25 / MCRF4XX CRC-16 of ``data`` (init 0xFFFF), what MAVLink's checksum is."""
    if _mcrf4xx is not None:
        return int(_mcrf4xx(data, 0xFFFF))
    return int(_common.x25crc(bytes(data)).crc)


_BYTE = [bytes((i,)) for i in range(256)]


def frame_v2(payload: bytes, msg_id: int, crc_extra: int, seq: int, system_id: int, component_id: int) -> bytes:
    """One unsigned MAVLink 2 frame, byte for byte what ``MAVLink.send`` writes without signing."""
    body = payload.rstrip(b"\x00") or payload[:1]
    head = _HEADER_V2.pack(STX_V2, len(body), 0, 0, seq, system_id, component_id, msg_id & 0xFFFF, msg_id >> 16)
    return b"".join((head, body, _CRC.pack(crc16(head[1:] + body + _BYTE[crc_extra]))))


def frame_for(mav: Any, msg_id: int, crc_extra: int, payload: bytes) -> bytes:
    """``frame_v2`` from pymavlink ``MAVLink`` object ``mav``'s system, component and sequence
    number, which it then advances and counts as ``MAVLink.send`` does."""
    buf = frame_v2(payload, msg_id, crc_extra, mav.seq, mav.srcSystem, mav.srcComponent)
    count_sent(mav, buf)
    return buf


def count_sent(mav: Any, buf: bytes) -> None:
    """Advance ``mav``'s sequence number and its sent counters for the frame ``buf``."""
    mav.seq = (mav.seq + 1) % 256
    mav.total_packets_sent += 1
    mav.total_bytes_sent += len(buf)


def crc_ok(frame: bytes | bytearray, header_len: int, payload_len: int, crc_extra: int, start: int = 0) -> bool:
    """Whether the CRC after the payload matches header (without the start byte), payload, CRC_EXTRA;
    the frame begins at ``start`` in ``frame``."""
    end = start + header_len + payload_len
    if _mcrf4xx is not None:  # the CRC carried on from the frame to CRC_EXTRA, without copies
        crc = int(_mcrf4xx(_BYTE[crc_extra], _mcrf4xx(memoryview(frame)[start + 1 : end], 0xFFFF)))
    else:
        crc = crc16(bytes(frame[start + 1 : end]) + bytes((crc_extra,)))
    return crc == (frame[end] | (frame[end + 1] << 8))


def _wire_layout(cls: Any) -> list[tuple[str, int, bool]]:
    """(field name, array length or 0, is a char array) in wire order."""
    types = dict(zip(cls.fieldnames, cls.fieldtypes, strict=True))
    return [
        (name, n, types[name] == "char")
        for name, n in zip(cls.ordered_fieldnames, cls.array_lengths, strict=True)
    ]


def payload_packer(cls: Any) -> Callable[..., bytes]:
    """``f(*encode_args) -> payload`` for the pymavlink message class ``cls`` (see the module docstring)."""
    params = inspect.signature(cls.__init__).parameters
    names = list(cls.fieldnames)
    defaults = {n: params[n].default for n in names if params[n].default is not inspect.Parameter.empty}
    args = [f"{n}=_defaults[{n!r}]" if n in defaults else n for n in names]
    exprs: list[str] = []
    for name, n, is_char in _wire_layout(cls):
        if n and not is_char:
            exprs.extend(f"{name}[{i}]" for i in range(n))
        else:
            exprs.append(name)
    src = f"def pack({', '.join(args)}):\n    return _pack({', '.join(exprs)})\n"
    scope: dict[str, Any] = {"_pack": cls.unpacker.pack, "_defaults": defaults}
    exec(compile(src, f"<mavlink pack {cls.msgname}>", "exec"), scope)  # generated from the dialect
    return scope["pack"]  # type: ignore[no-any-return]


def record_unpacker(cls: Any) -> Callable[[bytes], Any]:
    """``f(payload) -> record`` with the ``fieldnames`` of ``cls`` as pymavlink decodes them."""
    record = namedtuple(f"{cls.msgname.title().replace('_', '')}Record", cls.fieldnames)  # type: ignore[misc]
    where: dict[str, str] = {}
    k = 0
    for name, n, is_char in _wire_layout(cls):
        if is_char:
            where[name] = f"t[{k}].rstrip(b'\\x00')"
            k += 1
        elif n:
            where[name] = f"list(t[{k}:{k + n}])"
            k += n
        else:
            where[name] = f"t[{k}]"
            k += 1
    size = cls.unpacker.size
    src = (
        "def unpack(payload):\n"
        f"    if len(payload) < {size}:\n"
        f"        payload = bytes(payload) + bytes({size} - len(payload))\n"
        f"    t = _unpack_from(payload)\n"
        f"    return _record({', '.join(where[n] for n in cls.fieldnames)})\n"
    )
    scope: dict[str, Any] = {"_unpack_from": cls.unpacker.unpack_from, "_record": record}
    exec(compile(src, f"<mavlink unpack {cls.msgname}>", "exec"), scope)  # generated from the dialect
    return scope["unpack"]  # type: ignore[no-any-return]


class FastSender:
    """Packs messages for one pymavlink ``MAVLink`` object without building message objects.

    ``send(msg_id, *encode_args)`` writes to ``mav.file`` and advances ``mav.seq`` and the sent
    counters exactly as ``mav.send(mav.<name>_encode(*encode_args))`` would; while ``mav`` signs
    outgoing packets (or has a send callback) it does just that, through pymavlink.
    """

    def __init__(self, mav: Any, dialect: Any) -> None:
        self.mav = mav
        self._dialect = dialect
        self._packers: dict[int, tuple[Callable[..., bytes], int]] = {}
        self._encoders: dict[int, Callable[..., Any]] = {}

    def _packer(self, msg_id: int) -> tuple[Callable[..., bytes], int]:
        found = self._packers.get(msg_id)
        if found is None:
            cls = self._dialect.mavlink_map[msg_id]
            found = (payload_packer(cls), cls.crc_extra)
            self._packers[msg_id] = found
        return found

    def send(self, msg_id: int, *args: Any) -> None:
        mav = self.mav
        if mav.signing.sign_outgoing or mav.send_callback is not None:
            enc = self._encoders.get(msg_id)
            if enc is None:
                name = self._dialect.mavlink_map[msg_id].msgname.lower()
                enc = getattr(type(mav), f"{name}_encode")
                self._encoders[msg_id] = enc
            mav.send(enc(mav, *args))
            return
        pack, crc_extra = self._packer(msg_id)
        mav.file.write(frame_for(mav, msg_id, crc_extra, pack(*args)))
