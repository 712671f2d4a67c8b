"""PX4's parameter values on the wire (PARAM_VALUE / PARAM_SET), shared by the agent and the emulator.

MAVLink carries every parameter value in a float field. PX4 (and MAVSDK) send integer types
*byte-wise*: the integer's little-endian bytes are the float's bytes (AUTOPILOT_VERSION's
``MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE``), not the integer converted to a float.
"""

from __future__ import annotations

import struct

#: MAV_PARAM_TYPE -> struct code of the integer carried byte-wise in the float field
_INT_CODES = {1: "<B", 2: "<b", 3: "<H", 4: "<h", 5: "<I", 6: "<i"}


def encode_bytewise(value: float, ptype: int) -> float:
    """The float that carries ``value`` on the wire: integers reinterpreted byte-wise, REAL32 as is."""
    code = _INT_CODES.get(ptype)
    if code is not None:
        raw = struct.pack(code, int(value)).ljust(4, b"\x00")
        return struct.unpack("<f", raw)[0]
    return float(value)


def decode_bytewise(wire: float, ptype: int) -> float:
    """Inverse of :func:`encode_bytewise` (a REAL32 stays a float; an integer type becomes an int)."""
    code = _INT_CODES.get(ptype)
    if code is not None:
        raw = struct.pack("<f", wire)[: struct.calcsize(code)]
        return struct.unpack(code, raw)[0]
    return float(wire)
