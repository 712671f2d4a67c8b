"""Field encoders the per-vehicle message builders share: time stamps, the ZYX quaternion, raw messages."""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink2

M = mavlink2


def tb_ms(v, t: float) -> int:
    """``time_boot_ms`` of vehicle ``v`` at ``t`` (wraps at 2^32)."""
    return int((t - v.boot_t) * 1000) & 0xFFFFFFFF


def tu(v, t: float) -> int:
    """``time_usec`` (µs since vehicle ``v`` booted) at ``t``."""
    return int((t - v.boot_t) * 1e6)


def quat_wxyz_zyx(yaw: float, pitch: float, roll: float) -> tuple[float, float, float, float]:
    """``q = q_z(ψ) ⊗ q_y(θ) ⊗ q_x(φ)`` [w, x, y, z], the quaternion of ``R_NB = Rz Ry Rx``
    (same as ``frames.quat_wxyz_from_rot(frames.rot_ned_from_body(ψ, θ, φ))`` up to sign, without scipy)."""
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


class RawMessage(M.MAVLink_message):
    """A message pymavlink cannot encode (PROTOCOL_VERSION, CURRENT_MODE…): id, CRC extra and payload."""

    def __init__(self, msgid: int, name: str, crc_extra: int, payload: bytes) -> None:
        super().__init__(msgid, name)
        self._raw = payload
        self._raw_crc_extra = crc_extra

    def pack(self, mav, force_mavlink1: bool = False) -> bytes:
        return M.MAVLink_message._pack(
            self, mav, self._raw_crc_extra, self._raw
        )  # pymavlink framing, this id
