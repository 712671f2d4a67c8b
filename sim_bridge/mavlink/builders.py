"""Per-vehicle message builders: ``msgid -> (message class, constructor arguments)`` of one vehicle at ``t``.

The builders live by family (:mod:`~sim_bridge.mavlink.build_system`,
:mod:`~sim_bridge.mavlink.build_position`, :mod:`~sim_bridge.mavlink.build_gimbal`); this module
merges their tables and makes a message object (:func:`build`, REQUEST_MESSAGE) or a streamed
payload (:func:`build_payload`) from them. The high-rate streams are also built fleet-wide
(:mod:`sim_bridge.mavlink.fleet_payloads`), byte-identical.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink2

from sim_bridge.mavlink import build_gimbal, build_position, build_system
from sim_bridge.mavlink.fields import RawMessage
from sim_bridge.mavlink.framing import Payload, payload, truncate
from sim_bridge.mavlink.msgids import GIMBAL_IDS

M = mavlink2

def build(msgid: int, v, t: float):
    """The message ``msgid`` describing vehicle ``v`` (a :class:`~sim_bridge.mavlink.vehicle.SimVehicle`)
    at ``t``.

    Returns None for ids this module does not build.
    """
    spec = build_spec(msgid, v, t)
    return None if spec is None else spec[0](*spec[1])


def build_spec(msgid: int, v, t: float) -> tuple[type, tuple] | None:
    """``(message class, constructor arguments)`` of :func:`build` — what both the message object
    (:func:`build`) and the streamed payload (:func:`build_payload`) are made from."""
    fn = _BUILDERS.get(msgid)
    if fn is None or (msgid in GIMBAL_IDS and not getattr(v, "has_gimbal", True)):
        return None  # PX4 without a gimbal sends none of them (REQUEST_MESSAGE: DENIED)
    return fn(v, t)


def build_payload(msgid: int, v, t: float) -> Payload | None:
    """The streamed form of :func:`build`: the serialised payload, framed per link by ``pack_v2``
    (byte-identical to packing ``build(msgid, v, t)``; no message object per message)."""
    spec = build_spec(msgid, v, t)
    if spec is None:
        return None
    cls, args = spec
    if cls is RawMessage:
        msgid, name, crc_extra, data = args
        return Payload(msgid, name, crc_extra, truncate(data))
    return payload(cls, args)



_BUILDERS = {**build_system.BUILDERS, **build_position.BUILDERS, **build_gimbal.BUILDERS}

#: messages REQUEST_MESSAGE can produce from the autopilot component (besides AUTOPILOT_VERSION)
BUILDABLE = frozenset(_BUILDERS)



def timesync_reply(msg, now_ns: int):
    """TIMESYNC request (tc1 == 0) -> reply with tc1 = our time (ns), ts1 echoed; else None."""
    if msg.tc1 != 0:
        return None
    return M.MAVLink_timesync_message(now_ns, msg.ts1)
