"""How many bytes a MAVLink 2 message takes on the wire (link budgets, the emulator's data rate).

``frame = 10 (header) + payload + 2 (CRC) [+ 13 (signature)]``, the payload at its full length: MAVLink 2
trims trailing zero bytes, so this is an upper bound of what is sent.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink

#: MAVLink 2 frame bytes around the payload: STX, len, incompat, compat, seq, sysid, compid, msgid (3),
#: CRC (2)
MAVLINK2_OVERHEAD_B = 12
#: the signature's link id, timestamp and signature
SIGNATURE_B = 13


def frame_bytes(message: int | str, signed: bool = False) -> int:
    """Bytes one ``message`` (a message id, or a name such as ``"ATTITUDE"``) takes as MAVLink 2."""
    if isinstance(message, str):
        cls = getattr(mavlink, f"MAVLink_{message.lower()}_message", None)
    else:
        cls = mavlink.mavlink_map.get(int(message))
    if cls is None:
        raise ValueError(f"unknown MAVLink message {message!r}")
    return cls.unpacker.size + MAVLINK2_OVERHEAD_B + (SIGNATURE_B if signed else 0)
