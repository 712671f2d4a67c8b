"""Pure MAVLink encode/decode helpers of the vehicle link (no sockets, no asyncio).

* :func:`velocity_ned_setpoint` builds SET_POSITION_TARGET_LOCAL_NED (84) for a NED velocity + yaw
  rate, with :data:`VELOCITY_YAW_RATE_TYPE_MASK` (= 0x05C7 = 1479: ignore position, acceleration
  and yaw; use vx, vy, vz, yaw_rate), or — given ``yaw_rad`` — velocity + yaw + yaw rate with
  :data:`VELOCITY_YAW_TYPE_MASK` (= 0x01C7; PX4 holds the yaw angle, the rate is its feed-forward);
  with ``accel_ne_m_s2`` also a horizontal acceleration feed-forward (:data:`ACCEL_XY_BITS` cleared).
* :func:`gimbal_pitch_yaw_message` builds GIMBAL_MANAGER_SET_PITCHYAW (287) (radians, rad/s; NaN =
  "ignore this field", allowed there by the MAVLink spec).
* :func:`gimbal_earth_yaw_pitch` turns GIMBAL_DEVICE_ATTITUDE_STATUS (285) into earth-frame
  (yaw, pitch) in closed form (the ZYX Euler angles of the frames module's rotations).
* :func:`command_long` builds COMMAND_LONG (76) from up to seven finite-or-NaN params.

Everything raises ``ValueError`` on non-finite values where a value is used — a NaN yaw has
crashed vehicles entering offboard (PX4 #7313).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from swarm_ctl.errors import GeometryError

#: SET_POSITION_TARGET_*: every "ignore" bit except vx, vy, vz and yaw_rate.
VELOCITY_YAW_RATE_TYPE_MASK: int = (
    mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE
)
#: SET_POSITION_TARGET_*: vx, vy, vz, yaw and yaw_rate used. PX4 (mc_pos_control / mc_att_control)
#: controls the yaw angle with the rate as feed-forward: ψ̇_sp = MC_YAW_P·(ψ_sp − ψ) + ψ̇_ff.
VELOCITY_YAW_TYPE_MASK: int = VELOCITY_YAW_RATE_TYPE_MASK & ~mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE

#: the AX and AY "ignore" bits: cleared, the setpoint carries a horizontal acceleration feed-forward
#: (PX4 adds it to its velocity loop's output; AZ stays ignored), e.g. 0x0507 = velocity + yaw rate
ACCEL_XY_BITS: int = mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE

#: GIMBAL_MANAGER_SET_PITCHYAW flags: yaw is absolute in the earth frame (new flag + legacy lock).
GIMBAL_EARTH_FRAME_FLAGS: int = (mavlink.GIMBAL_MANAGER_FLAGS_YAW_LOCK
                                 | mavlink.GIMBAL_MANAGER_FLAGS_YAW_IN_EARTH_FRAME)
#: GIMBAL_MANAGER_SET_PITCHYAW flags: yaw relative to the vehicle heading.
GIMBAL_VEHICLE_FRAME_FLAGS: int = mavlink.GIMBAL_MANAGER_FLAGS_YAW_IN_VEHICLE_FRAME

#: COMPONENT_ARM_DISARM param2 magic that forces arming/disarming (MAVLink common.xml).
FORCE_ARM_DISARM_MAGIC: float = 21196.0

_UINT32 = 1 << 32


def require_finite(name: str, value) -> np.ndarray:
    """``value`` as a float array, or ``ValueError`` naming ``name`` if any entry is NaN/inf."""
    arr = np.asarray(value, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return arr


def velocity_ned_setpoint(vel_ned_m_s, yaw_rate_rad_s: float, *, target_system: int,
                          target_component: int, time_boot_ms: int, yaw_rad: float | None = None,
                          accel_ne_m_s2=None) -> mavlink.MAVLink_set_position_target_local_ned_message:
    """SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_LOCAL_NED using (vx, vy, vz, yaw_rate) — and the
    yaw angle too when ``yaw_rad`` is given (:data:`VELOCITY_YAW_TYPE_MASK`), and a horizontal
    acceleration feed-forward (afx, afy; :data:`ACCEL_XY_BITS` cleared) when ``accel_ne_m_s2`` is.

    ``vel_ned_m_s`` is (north, east, down) in m/s; ``yaw_rate_rad_s`` positive turns clockwise
    seen from above; ``yaw_rad`` from north; ``accel_ne_m_s2`` (north, east) m/s². Ignored fields
    are sent as 0, never NaN. Raises ``ValueError`` on a non-finite or mis-shaped input.
    """
    v = require_finite("vel_ned_m_s", vel_ned_m_s)
    if v.shape != (3,):
        raise ValueError(f"vel_ned_m_s must have shape (3,), got {v.shape}")
    r = float(require_finite("yaw_rate_rad_s", yaw_rate_rad_s))
    yaw = 0.0 if yaw_rad is None else _wrap_pi(float(require_finite("yaw_rad", yaw_rad)))
    mask = VELOCITY_YAW_RATE_TYPE_MASK if yaw_rad is None else VELOCITY_YAW_TYPE_MASK
    a = (0.0, 0.0)
    if accel_ne_m_s2 is not None:
        a = require_finite("accel_ne_m_s2", accel_ne_m_s2)
        if a.shape != (2,):
            raise ValueError(f"accel_ne_m_s2 must have shape (2,), got {a.shape}")
        mask &= ~ACCEL_XY_BITS
    return mavlink.MAVLink_set_position_target_local_ned_message(
        int(time_boot_ms) % _UINT32, target_system, target_component, mavlink.MAV_FRAME_LOCAL_NED,
        mask,
        0.0, 0.0, 0.0,
        float(v[0]), float(v[1]), float(v[2]),
        float(a[0]), float(a[1]), 0.0,
        yaw, r)


def _finite_or_nan(name: str, value: float) -> float:
    x = float(value)
    if math.isinf(x):
        raise ValueError(f"{name} must be finite or NaN (= ignore), got {value!r}")
    return x


def gimbal_pitch_yaw_message(pitch_rad: float, yaw_rad: float, pitch_rate_rad_s: float,
                             yaw_rate_rad_s: float, *, target_system: int, target_component: int,
                             yaw_in_earth_frame: bool = True, gimbal_device_id: int = 0
                             ) -> mavlink.MAVLink_gimbal_manager_set_pitchyaw_message:
    """GIMBAL_MANAGER_SET_PITCHYAW (287): angles in rad, rates in rad/s, NaN = ignore the field.

    Pitch < 0 looks down (MAVLink). ``yaw_in_earth_frame`` selects an absolute (north-referenced)
    yaw, else yaw is relative to the vehicle heading. Infinite values raise ``ValueError``; an
    all-NaN command (nothing to do) also raises. ``gimbal_device_id`` 0 = all gimbals.
    """
    vals = {"pitch_rad": pitch_rad, "yaw_rad": yaw_rad, "pitch_rate_rad_s": pitch_rate_rad_s,
            "yaw_rate_rad_s": yaw_rate_rad_s}
    p, y, pr, yr = (_finite_or_nan(k, v) for k, v in vals.items())
    if all(math.isnan(x) for x in (p, y, pr, yr)):
        raise ValueError("gimbal command has every field NaN (nothing to command)")
    flags = GIMBAL_EARTH_FRAME_FLAGS if yaw_in_earth_frame else GIMBAL_VEHICLE_FRAME_FLAGS
    return mavlink.MAVLink_gimbal_manager_set_pitchyaw_message(
        target_system, target_component, flags, gimbal_device_id, p, y, pr, yr)


def gimbal_attitude_message(pitch_rad: float, yaw_rad: float = 0.0, pitch_rate_rad_s: float = math.nan, *,
                            target_system: int, target_component: int, yaw_in_earth_frame: bool = False,
                            gimbal_device_id: int = 0) -> mavlink.MAVLink_gimbal_manager_set_attitude_message:
    """GIMBAL_MANAGER_SET_ATTITUDE (282): the gimbal's attitude ``q = q_z(ψ) q_y(θ)`` (w, x, y, z),
    θ = ``pitch_rad`` (< 0 looks down), ψ = ``yaw_rad`` relative to the heading (earth frame with
    ``yaw_in_earth_frame``); ``pitch_rate_rad_s`` as angular_velocity_y (NaN = none).

    Real PX4 acts on this message (and on MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW) but ignores
    GIMBAL_MANAGER_SET_PITCHYAW (287) — its mavlink_receiver has no handler for it.
    Non-finite angles or an infinite rate raise ``ValueError``.
    """
    p, y = float(pitch_rad), float(yaw_rad)
    if not (math.isfinite(p) and math.isfinite(y)):
        raise ValueError(f"gimbal attitude must be finite, got pitch {pitch_rad!r}, yaw {yaw_rad!r}")
    rate = _finite_or_nan("pitch_rate_rad_s", pitch_rate_rad_s)
    cy, sy, cp, sp = math.cos(y / 2), math.sin(y / 2), math.cos(p / 2), math.sin(p / 2)
    q = [cy * cp, -sy * sp, cy * sp, sy * cp]  # q_z(ψ) ⊗ q_y(θ)
    flags = GIMBAL_EARTH_FRAME_FLAGS if yaw_in_earth_frame else GIMBAL_VEHICLE_FRAME_FLAGS
    return mavlink.MAVLink_gimbal_manager_set_attitude_message(
        target_system, target_component, flags, gimbal_device_id, q, math.nan, rate, math.nan)


def gimbal_earth_yaw_pitch(q_wxyz: Sequence[float], flags: int,
                           vehicle_yaw_rad: float | None) -> tuple[float | None, float]:
    """GIMBAL_DEVICE_ATTITUDE_STATUS quaternion -> earth-frame ``(yaw_rad, pitch_rad)``.

    ``R_NG = R(q)`` when the yaw is in the earth frame (flag YAW_IN_EARTH_FRAME, or legacy
    YAW_LOCK without YAW_IN_VEHICLE_FRAME), else ``R_NG = Rz(ψ_vehicle) · R(q)``; then
    ``(yaw, pitch, roll) = euler_zyx(R_NG)``. The yaw is None when it is vehicle-relative and the
    vehicle yaw is unknown. Raises ``ValueError`` (GeometryError) on a zero/non-finite quaternion.

    Closed form (q normalised first, as :func:`swarm_ctl.geometry.frames.rot_from_quat_wxyz` does)::

        yaw_q = atan2(2(wz + xy), 1 − 2(y² + z²))      pitch = asin(clip(2(wy − xz), −1, 1))
        yaw   = wrap(yaw_q)  (earth frame)   or   wrap(ψ_vehicle + yaw_q)  (Rz(ψ) only adds to yaw)

    (equal to the scipy ``as_euler("ZYX")`` path to rounding away from pitch = ±90°, where yaw is
    undefined anyway).
    """
    if len(q_wxyz) != 4:
        raise GeometryError(f"q_wxyz must have 4 components, got {len(q_wxyz)}")
    w, x, y, z = (float(v) for v in q_wxyz)
    n2 = w * w + x * x + y * y + z * z
    if not math.isfinite(n2):
        raise GeometryError(f"q_wxyz must be finite, got {list(q_wxyz)!r}")
    if n2 < 1e-18:
        raise GeometryError("q_wxyz has zero norm")
    # R(q) entries for a unit quaternion, scaled by 1/|q|²
    r10 = 2.0 * (x * y + w * z) / n2
    r00 = 1.0 - 2.0 * (y * y + z * z) / n2
    r20 = 2.0 * (x * z - w * y) / n2
    pitch = -math.asin(min(1.0, max(-1.0, r20)))
    yaw_q = math.atan2(r10, r00)
    earth = bool(flags & mavlink.GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME) or (
        bool(flags & mavlink.GIMBAL_DEVICE_FLAGS_YAW_LOCK)
        and not flags & mavlink.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME)
    if not earth:
        if vehicle_yaw_rad is None:
            return None, pitch
        psi = float(vehicle_yaw_rad)
        if not math.isfinite(psi):
            raise GeometryError(f"yaw_rad must be finite, got {vehicle_yaw_rad!r}")
        yaw_q += psi
    return _wrap_pi(yaw_q), pitch


def _wrap_pi(a: float) -> float:
    """Wrap to [−π, π) (scalar :func:`swarm_ctl.geometry.frames.wrap_pi`)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def command_long(command: int, params: Sequence[float], *, target_system: int, target_component: int,
                 confirmation: int = 0) -> mavlink.MAVLink_command_long_message:
    """COMMAND_LONG with ``params`` padded to seven with 0.0.

    NaN is allowed (many commands define NaN as "use current/default"); inf is refused.
    """
    if len(params) > 7:
        raise ValueError(f"COMMAND_LONG takes at most 7 params, got {len(params)}")
    p = [_finite_or_nan(f"param{i + 1}", v) for i, v in enumerate(params)] + [0.0] * (7 - len(params))
    return mavlink.MAVLink_command_long_message(target_system, target_component, int(command),
                                                int(confirmation) % 256, *p)


def message_id(message: int | str) -> int:
    """A MAVLink message id from an id or a name (``"HOME_POSITION"`` -> 242)."""
    if isinstance(message, int):
        return message
    mid = getattr(mavlink, f"MAVLINK_MSG_ID_{message.upper()}", None)
    if mid is None:
        raise ValueError(f"unknown MAVLink message name {message!r}")
    return int(mid)


def result_name(result: int | None) -> str:
    """``"TEMPORARILY_REJECTED"`` for MAV_RESULT 1; ``"no ACK"`` for None."""
    if result is None:
        return "no ACK"
    entry = mavlink.enums["MAV_RESULT"].get(result)
    return entry.name.removeprefix("MAV_RESULT_") if entry else str(result)


def command_name(command: int) -> str:
    """``"DO_SET_MODE"`` for MAV_CMD 176 (the number when unknown)."""
    entry = mavlink.enums["MAV_CMD"].get(command)
    return entry.name.removeprefix("MAV_CMD_") if entry else str(command)
