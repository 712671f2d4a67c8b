"""A cheaper MAVLink 2 receive path for the vehicle link: skip what nobody reads, decode the rest fast.

pymavlink's ``parse_buffer`` runs a per-frame state machine and fully decodes every frame — also
the 20 % of PX4's telemetry the agent never reads (ATTITUDE_QUATERNION, ALTITUDE, GPS_RAW_INT, …).
:class:`FilteringEndpoint` is the transport's :class:`~swarm_ctl.link.transport.MavlinkEndpoint`
with one change, in :meth:`FilteringEndpoint._on_datagram`:

1. the datagram is scanned frame by frame from the MAVLink 2 header (magic 0xFD, payload length,
   ``incompat_flags``, 24-bit msgid at bytes 7–9) — no decoding;
2. frames whose msgid is not in :attr:`FilteringEndpoint.accept` are skipped (counted in
   :attr:`FilteringEndpoint.skipped`); ``accept = None`` decodes everything;
3. accepted frames are CRC-checked exactly as pymavlink does (CRC-16/MCRF4XX over header[1:] +
   payload + the message's ``crc_extra``) and decoded with the message class's own ``unpacker``,
   ``orders`` and ``lengths`` into the same pymavlink message object (equal under pymavlink's
   ``__eq__``: type, CRC, seq, source, every field).

Anything irregular — a byte that is not 0xFD where a frame should start, a signed frame or unknown
``incompat_flags``, a frame running past the datagram's end, a bad CRC, an accepted msgid pymavlink
does not know — sends the *whole* datagram down the transport's pymavlink path (nothing has been
delivered yet), which counts and logs the fault as before. So a corrupted frame the agent uses is
never delivered; a corrupted frame it does not use is dropped without being counted.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Iterable

from pymavlink.dialects.v20 import common as mavlink2

from swarm_ctl.link.transport import Address, MavlinkEndpoint

_MAGIC_V2 = 0xFD
_HEADER_LEN = 10
_CRC_LEN = 2
_CRC = struct.Struct("<H")
_MCRF4XX = getattr(mavlink2, "mcrf4xx", None)  # fastcrc's C CRC (pymavlink uses it when installed)
_Header = mavlink2.MAVLink_header


def _crc16(buf: bytes) -> int:
    if _MCRF4XX is not None:
        return _MCRF4XX(buf, 0xFFFF)
    return mavlink2.x25crc(buf).crc  # pragma: no cover - fastcrc is a pymavlink dependency here


class _Decoder:
    """Precomputed decoding of one message class (what pymavlink's ``decode`` recomputes per frame)."""

    __slots__ = ("cls", "crc_extra", "size", "unpack", "rebuild", "has_bytes")

    def __init__(self, cls: type) -> None:
        self.cls = cls
        self.crc_extra = bytes((cls.crc_extra,))
        self.size = cls.unpacker.size
        self.unpack = cls.unpacker.unpack
        orders, lengths = list(cls.orders), list(cls.lengths)
        self.has_bytes = "s" in cls.unpacker.format if isinstance(cls.unpacker.format, str) else (
            b"s" in cls.unpacker.format)
        if sum(lengths) == len(lengths):  # no arrays: a permutation of the wire order
            self.rebuild: Callable[[tuple], list] = lambda t, o=tuple(orders): [t[i] for i in o]
        else:  # arrays: field k is t[tip:tip+L] (a list) unless L == 1 or it is a char array
            spans = []
            for order in orders:
                L = lengths[order]
                spans.append((sum(lengths[:order]), L))

            def rebuild(t: tuple, spans=tuple(spans)) -> list:
                out = []
                for tip, L in spans:
                    f = t[tip]
                    out.append(f if L == 1 or isinstance(f, bytes) else list(t[tip:tip + L]))
                return out
            self.rebuild = rebuild


_DECODERS: dict[int, _Decoder | None] = {}


def _decoder(msgid: int) -> _Decoder | None:
    try:
        return _DECODERS[msgid]
    except KeyError:
        cls = mavlink2.mavlink_map.get(msgid)
        d = _DECODERS[msgid] = None if cls is None else _Decoder(cls)
        return d


def decode_datagram(data: bytes, accept: frozenset[int] | None) -> tuple[list, int] | None:
    """The accepted messages of one datagram of unsigned MAVLink 2 frames, and how many were skipped.

    None when the datagram is not such a clean sequence of frames, or an accepted frame fails its
    CRC or has an id pymavlink does not know (the caller then takes pymavlink's path).
    """
    out = []
    skipped = 0
    n = len(data)
    i = 0
    while i < n:
        if data[i] != _MAGIC_V2 or i + _HEADER_LEN + _CRC_LEN > n:
            return None
        plen = data[i + 1]
        end = i + _HEADER_LEN + plen + _CRC_LEN
        if data[i + 2] or end > n:  # incompat_flags: signed (or unknown) -> pymavlink
            return None
        msgid = data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
        if accept is not None and msgid not in accept:
            skipped += 1
            i = end
            continue
        dec = _DECODERS.get(msgid) or _decoder(msgid)
        if dec is None:
            return None
        crc = _CRC.unpack_from(data, end - _CRC_LEN)[0]
        if _crc16(data[i + 1:end - _CRC_LEN] + dec.crc_extra) != crc:
            return None
        payload = data[i + _HEADER_LEN:end - _CRC_LEN]
        if plen < dec.size:
            payload += bytes(dec.size - plen)  # MAVLink 2 trailing-zero truncation
        elif plen > dec.size:
            payload = payload[:dec.size]
        fields = dec.rebuild(dec.unpack(payload))
        if dec.has_bytes:
            fields = [f.rstrip(b"\x00") if isinstance(f, bytes) else f for f in fields]
        m = dec.cls(*fields)
        frame = bytearray(data[i:end])
        m._signed = False
        m._msgbuf = frame
        m._payload = frame[6:-_CRC_LEN]  # pymavlink's slice, kept for get_payload() parity
        m._crc = crc
        m._header = _Header(msgid, 0, data[i + 3], plen, data[i + 4], data[i + 5], data[i + 6])
        out.append(m)
        i = end
    return out, skipped


def message_ids(names: Iterable[str]) -> frozenset[int]:
    """MAVLink ids of message names (unknown names are left out: nothing can match them)."""
    ids = set()
    for name in names:
        mid = getattr(mavlink2, f"MAVLINK_MSG_ID_{name.upper()}", None)
        if mid is not None:
            ids.add(int(mid))
    return frozenset(ids)


class FilteringEndpoint(MavlinkEndpoint):
    """:class:`MavlinkEndpoint` that decodes only the ids in :attr:`accept` (None = all); see module doc."""

    #: message ids to decode and deliver; None = every message (the transport's behaviour)
    accept: frozenset[int] | None = None
    #: frames skipped unread because their id was not accepted
    skipped: int = 0

    def _on_datagram(self, data: bytes, addr: Address) -> None:
        try:
            got = decode_datagram(data, self.accept)
        except Exception:  # noqa: BLE001 - hostile input: let the transport's path count it
            got = None
        if got is None:
            super()._on_datagram(data, addr)
            return
        msgs, skipped = got
        self.stats.datagrams_in += 1
        self.skipped += skipped
        for msg in msgs:
            self.stats.messages_in += 1
            self._deliver(msg, addr)
        if msgs and (self._learn == "latest" or (self._learn == "first" and self._remote is None)):
            self._remote = addr


__all__ = ["FilteringEndpoint", "decode_datagram", "message_ids"]
