"""The emulator's MAVLink 2 framing: byte-identical to pymavlink's ``msg.pack(mav)``, several × cheaper.

At 20 vehicles with PX4's stream set the emulator sends ~16 000 messages/s (100 vehicles: ~80 000);
pymavlink builds a message object, a header object and a CRC object per message. Two fast paths,
both byte-identical to pymavlink (``tests/unit/test_sim_messages.py`` compares every message the
emulator sends, ``tests/integration/test_sim_transport.py`` the framing):

* :func:`pack_v2` frames a pymavlink message: pymavlink serialises the payload (``cls.pack``), only
  the framing step is replaced;
* :class:`Payload` is a message already serialised by :func:`payload` — with pymavlink's own
  ``struct`` layout of the message class (``cls.unpacker``, field order, array lengths, defaults) but
  without a message object — so a telemetry message built once per tick is framed per link (header
  with that link's sequence number, CRC) and nothing else.

Emulator-only: the agent's link uses pymavlink's ``pack`` as it is
(``swarm_ctl.wire.udp.pymavlink_pack``).
"""

from __future__ import annotations

import functools
import inspect
import operator
import struct
from collections.abc import Callable, Sequence

from pymavlink.dialects.v20 import common as mavlink2

_V2_HEADER = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")
_FRAMERS: dict[type, Callable] = {}
#: pymavlink's own CRC-16/MCRF4XX binding (fastcrc) when available; else its x25crc class
_MCRF4XX = getattr(mavlink2, "mcrf4xx", None)


def _crc_python(data: bytes, init: int) -> int:
    return mavlink2.x25crc(data).crc  # init 0xFFFF, as pymavlink's


_crc16 = _MCRF4XX if _MCRF4XX is not None else _crc_python
_EXTRA = tuple(bytes((k,)) for k in range(256))


def frame_v2(seq: int, sysid: int, compid: int, msgid: int, crc_extra: int, p: bytes) -> bytes:
    """Unsigned MAVLink 2 frame of the (already truncated) payload ``p``.

    ``STX 0xFD | len | incompat 0 | compat 0 | seq | sysid | compid | msgid (24 bit LE) | p | crc``,
    crc = CRC-16/MCRF4XX over everything after STX, then ``crc_extra`` (what pymavlink's ``_pack`` does).
    """
    body = _V2_HEADER.pack(253, len(p), 0, 0, seq, sysid, compid, msgid & 0xFFFF, msgid >> 16) + p
    return body + _CRC.pack(_crc16(body[1:] + _EXTRA[crc_extra], 0xFFFF))


def _frame(mav: mavlink2.MAVLink, msgid: int, crc_extra: int, p: bytes) -> bytes:
    """:func:`frame_v2` as sender ``mav`` (its sequence number and ids)."""
    return frame_v2(mav.seq, mav.srcSystem, mav.srcComponent, msgid, crc_extra, p)


def truncate(payload: bytes) -> bytes:
    """MAVLink 2 drops trailing zero bytes of a payload (at least one byte stays)."""
    return payload.rstrip(b"\x00") or b"\x00"


def _framer(cls: type) -> Callable:
    """A replacement for pymavlink's ``MAVLink_message._pack`` for message class ``cls`` (unsigned)."""
    f = _FRAMERS.get(cls)
    if f is None:
        msgid = cls.id

        def f(mav, crc_extra, payload, force_mavlink1=False):
            return _frame(mav, msgid, crc_extra, truncate(payload))

        _FRAMERS[cls] = f
    return f


class Payload:
    """A serialised, truncated MAVLink 2 payload of message ``msgid`` (what :func:`payload` makes).

    Queue it on an endpoint that packs with :func:`pack_v2` like any message; ``pack(mav)`` frames it
    with pymavlink's own ``_pack`` (so signing, where enabled, works as for any message).
    """

    __slots__ = ("msgid", "name", "crc_extra", "data")

    def __init__(self, msgid: int, name: str, crc_extra: int, data: bytes) -> None:
        self.msgid = msgid
        self.name = name
        self.crc_extra = crc_extra
        self.data = data

    def get_type(self) -> str:
        return self.name

    def pack(self, mav: mavlink2.MAVLink, force_mavlink1: bool = False) -> bytes:
        carrier = mavlink2.MAVLink_message(self.msgid, self.name)
        return mavlink2.MAVLink_message._pack(carrier, mav, self.crc_extra, self.data, force_mavlink1)


@functools.cache
def _layout(cls: type) -> tuple[Callable[[Sequence], Sequence], tuple, struct.Struct]:
    """How pymavlink serialises ``cls(*args)``: (args -> wire-order values, defaults, struct).

    From the class's metadata: ``fieldnames`` (constructor order), ``ordered_fieldnames`` (wire
    order), ``array_lengths`` (wire order; ``char[N]`` is one ``Ns`` value, other arrays one value
    per element) and the constructor's defaults (extension fields).
    """
    index = {name: k for k, name in enumerate(cls.fieldnames)}
    types = dict(zip(cls.fieldnames, cls.fieldtypes, strict=True))
    plan = []
    for name, alen in zip(cls.ordered_fieldnames, cls.array_lengths, strict=True):
        plan.append((index[name], alen if alen and types[name] != "char" else 0))
    params = list(inspect.signature(cls.__init__).parameters.values())[1:]
    defaults = tuple(p.default for p in params)
    if not any(alen for _, alen in plan):
        get = operator.itemgetter(*(k for k, _ in plan))
        order = get if len(plan) > 1 else (lambda args: (get(args),))
    else:

        def order(args: Sequence) -> list:
            out: list = []
            for k, alen in plan:
                if alen:
                    out.extend(args[k][:alen])
                else:
                    out.append(args[k])
            return out

    return order, defaults, cls.unpacker


def payload(cls: type, args: tuple) -> Payload:
    """``cls(*args)`` serialised as pymavlink would (same struct, same values), without the object."""
    order, defaults, st = _layout(cls)
    if len(args) < len(defaults):
        args = (*args, *defaults[len(args):])
    return Payload(cls.id, cls.msgname, cls.crc_extra, truncate(st.pack(*order(args))))


def pack_v2(msg, mav: mavlink2.MAVLink) -> bytes:
    """``msg.pack(mav)`` (MAVLink 2), byte-identical, with a faster framing step when unsigned.

    ``msg`` is a pymavlink message or a :class:`Payload`.
    """
    if type(msg) is Payload:
        if mav.signing.sign_outgoing:
            return msg.pack(mav)
        return _frame(mav, msg.msgid, msg.crc_extra, msg.data)
    if mav.signing.sign_outgoing or not hasattr(type(msg), "id"):
        return msg.pack(mav)
    d = msg.__dict__
    d["_pack"] = _framer(type(msg))
    try:
        return msg.pack(mav)
    finally:
        del d["_pack"]
