"""The emulator's MAVLink 2 framing: byte-identical to pymavlink's ``msg.pack(mav)``, ~3× cheaper.

At 100 vehicles the emulator sends ~36 000 messages/s; pymavlink builds a header object and a CRC
object per message. The payload is still serialised by pymavlink (``cls.pack``); only the framing
step is replaced, and ``tests/integration/test_sim_transport.py`` checks the bytes against
pymavlink's for every message type it sends. Emulator-only: the agent's link uses pymavlink's
``pack`` as it is (``swarm_ctl.link.transport.pymavlink_pack``).
"""

from __future__ import annotations

import struct
from collections.abc import Callable

from pymavlink.dialects.v20 import common as mavlink2

_V2_HEADER = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")
_FRAMERS: dict[type, Callable] = {}
#: pymavlink's own CRC-16/MCRF4XX binding (fastcrc) when available; else its x25crc class
_MCRF4XX = getattr(mavlink2, "mcrf4xx", None)


def _framer(cls: type) -> Callable:
    """A replacement for pymavlink's ``MAVLink_message._pack`` for message class ``cls``.

    pymavlink serialises the payload (``cls.pack`` -> ``self._pack(mav, crc_extra, payload)``); this
    frames it exactly as ``_pack`` does for unsigned MAVLink 2 (trailing-zero truncation, header,
    CRC-16/MCRF4XX over header[1:] + payload + crc_extra with pymavlink's ``x25crc``) without the
    per-call header/CRC objects — about 3× cheaper, which matters at 30 000 messages/s.
    """
    f = _FRAMERS.get(cls)
    if f is None:
        msgid = cls.id
        lo, hi = msgid & 0xFFFF, msgid >> 16

        def f(mav, crc_extra, payload, force_mavlink1=False):
            p = payload.rstrip(b"\x00") or b"\x00"
            body = _V2_HEADER.pack(253, len(p), 0, 0, mav.seq, mav.srcSystem, mav.srcComponent, lo, hi) + p
            crc_input = body[1:] + bytes((crc_extra,))
            crc = _MCRF4XX(crc_input, 0xFFFF) if _MCRF4XX is not None else mavlink2.x25crc(crc_input).crc
            return body + _CRC.pack(crc)

        _FRAMERS[cls] = f
    return f


def pack_v2(msg: mavlink2.MAVLink_message, mav: mavlink2.MAVLink) -> bytes:
    """``msg.pack(mav)`` (MAVLink 2), byte-identical, with a faster framing step when unsigned."""
    if mav.signing.sign_outgoing or not hasattr(type(msg), "id"):
        return msg.pack(mav)
    d = msg.__dict__
    d["_pack"] = _framer(type(msg))
    try:
        return msg.pack(mav)
    finally:
        del d["_pack"]
