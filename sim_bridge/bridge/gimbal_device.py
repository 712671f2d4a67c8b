"""A MAVLink gimbal *device* (gimbal protocol v2) for autopilots that run a gimbal manager (PX4).

PX4 with ``MNT_MODE_IN=4 MNT_MODE_OUT=2`` runs its gimbal manager in the autopilot (component 1) and
drives a gimbal device over its gimbal link (SITL: PX4 binds 13030+i): GIMBAL_DEVICE_SET_ATTITUDE
at ≈ 20 Hz, AUTOPILOT_STATE_FOR_GIMBAL_DEVICE, and REQUEST_MESSAGE(GIMBAL_DEVICE_INFORMATION) until
a device answers.  :class:`GimbalDevice` is that device: a horizon-stabilised 2-axis (pitch, yaw)
gimbal, roll held level, each axis slew-rate and range limited; it answers the request with
GIMBAL_DEVICE_INFORMATION and reports GIMBAL_DEVICE_ATTITUDE_STATUS (yaw in the vehicle frame)
at ``status_rate_hz`` (≥ 20 Hz).  Its own (slew-limited) state is what the bridge's camera looks
through.  Pure maths in :func:`slew` / :func:`setpoint_from_set_attitude`; I/O in the class.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from swarm_ctl.geometry.frames import (
    euler_zyx_from_rot,
    quat_wxyz_from_rot,
    rot_from_quat_wxyz,
    rot_ned_from_body,
)

__all__ = ["GimbalDevice", "GimbalLimits", "GimbalSetpoint", "setpoint_from_set_attitude", "slew",
           "wrap_pi"]

MAV_COMP_ID_GIMBAL = mavlink.MAV_COMP_ID_GIMBAL  # 154
_F = mavlink
_YAW_EARTH = _F.GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME  # 64
_YAW_VEHICLE = _F.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME  # 32
_YAW_LOCK = _F.GIMBAL_DEVICE_FLAGS_YAW_LOCK  # 16


def wrap_pi(a: float) -> float:
    """Angle wrapped to [−π, π)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def slew(current: float, target: float, max_step: float, lo: float, hi: float) -> float:
    """One slew-limited step: clip(current + clip(target − current, ±max_step), lo, hi).

    Angles of a range-limited axis (no wrap-around): the axis moves towards ``target`` by at most
    ``max_step`` and never leaves [lo, hi].
    """
    return min(max(current + min(max(target - current, -max_step), max_step), lo), hi)


@dataclass(frozen=True, slots=True)
class GimbalLimits:
    """Mechanical limits (rad, rad/s); yaw relative to the vehicle heading."""

    pitch_min_rad: float = -math.pi / 2
    pitch_max_rad: float = math.radians(30.0)
    yaw_min_rad: float = -math.pi
    yaw_max_rad: float = math.pi
    max_rate_rad_s: float = math.radians(90.0)


@dataclass(frozen=True, slots=True)
class GimbalSetpoint:
    """What the manager asked for: angles (NaN = none) or rates (NaN = none); yaw frame."""

    pitch_rad: float = math.nan
    yaw_rad: float = math.nan
    pitch_rate_rad_s: float = math.nan
    yaw_rate_rad_s: float = math.nan
    yaw_in_earth_frame: bool = False


def setpoint_from_set_attitude(q_wxyz, angular_velocity_xyz, flags: int) -> GimbalSetpoint:
    """Decode GIMBAL_DEVICE_SET_ATTITUDE (MAVLink common.xml).

    Yaw frame: YAW_IN_EARTH_FRAME (64) → earth; YAW_IN_VEHICLE_FRAME (32) → vehicle; neither →
    earth iff YAW_LOCK (16) (the spec's backwards-compatible rule).  A quaternion with a NaN or
    all zeros means "no angle" (use the rates); rate NaN = none.  Angles are the ZYX Euler angles
    (yaw, pitch, roll) of q; roll is ignored (the device stays level).
    """
    earth = bool(flags & _YAW_EARTH) or (not flags & _YAW_VEHICLE and bool(flags & _YAW_LOCK))
    q = [float(x) for x in q_wxyz]
    pitch = yaw = math.nan
    if all(math.isfinite(x) for x in q) and any(q):
        yaw, pitch, _roll = (float(a) for a in euler_zyx_from_rot(rot_from_quat_wxyz(q)))
    _wx, wy, wz = (float(w) if w is not None else math.nan for w in angular_velocity_xyz)
    return GimbalSetpoint(pitch, yaw, wy if math.isfinite(wy) else math.nan,
                          wz if math.isfinite(wz) else math.nan, earth)


class GimbalDevice:
    """One gimbal device of vehicle ``system_id`` (component 154), driven by :meth:`step`.

    State: ``pitch_rad`` (horizon-referenced, < 0 looks down) and ``yaw_rel_rad`` (relative to the
    vehicle heading).  ``send(msg)`` transmits as (system_id, 154) towards the gimbal manager.
    """

    def __init__(self, system_id: int, send, *, limits: GimbalLimits | None = None,
                 pitch_rad: float = math.radians(-30.0), status_rate_hz: float = 30.0) -> None:
        if status_rate_hz < 20.0:
            raise ValueError(f"status_rate_hz must be ≥ 20 Hz, got {status_rate_hz}")
        self.system_id = system_id
        self.limits = limits or GimbalLimits()
        self._send = send
        self.pitch_rad = float(pitch_rad)
        self.yaw_rel_rad = 0.0
        self.pitch_rate_rad_s = 0.0
        self.yaw_rate_rad_s = 0.0
        self.setpoint = GimbalSetpoint(pitch_rad=self.pitch_rad, yaw_rad=0.0)
        self.status_period_s = 1.0 / status_rate_hz
        self.vehicle_yaw_rad = 0.0
        self.counts = {"set_attitude": 0, "info_requests": 0, "status_sent": 0}
        self._last_step_s: float | None = None
        self._yaw_from_attitude_s = -math.inf
        self._next_status_s = 0.0
        self._next_hb_s = 0.0

    # ---- inputs --------------------------------------------------------------------------------
    def on_message(self, msg, now_s: float, boot_ms: int) -> bool:
        """Handle a message from the autopilot; True if it was for the gimbal device."""
        t = msg.get_type()
        if t == "GIMBAL_DEVICE_SET_ATTITUDE":
            if not self._for_me(msg):
                return False
            self.setpoint = setpoint_from_set_attitude(
                msg.q, (msg.angular_velocity_x, msg.angular_velocity_y, msg.angular_velocity_z), msg.flags)
            self.counts["set_attitude"] += 1
            return True
        if t == "AUTOPILOT_STATE_FOR_GIMBAL_DEVICE":
            q = list(msg.q)
            # PX4 sends it at ≈ 15 Hz: ATTITUDE (set_vehicle_yaw), when it flows, is fresher
            if all(math.isfinite(x) for x in q) and any(q) and now_s - self._yaw_from_attitude_s > 0.5:
                self.vehicle_yaw_rad = float(euler_zyx_from_rot(rot_from_quat_wxyz(q))[0])
            return True
        if (t == "COMMAND_LONG" and msg.command == mavlink.MAV_CMD_REQUEST_MESSAGE
                and int(msg.param1) == mavlink.MAVLINK_MSG_ID_GIMBAL_DEVICE_INFORMATION
                and self._for_me(msg)):
            self.counts["info_requests"] += 1
            self._send(self.information_message(boot_ms))
            if msg.target_component == MAV_COMP_ID_GIMBAL:  # a broadcast request is not ACKed
                self._send(mavlink.MAVLink_command_ack_message(msg.command, mavlink.MAV_RESULT_ACCEPTED, 0, 0,
                                                               msg.get_srcSystem(), msg.get_srcComponent()))
            return True
        return False

    def _for_me(self, msg) -> bool:
        return msg.target_system in (0, self.system_id) and msg.target_component in (0, MAV_COMP_ID_GIMBAL)

    def set_vehicle_yaw(self, yaw_rad: float, now_s: float = math.inf) -> None:
        """Vehicle heading from the autopilot's ATTITUDE (preferred over AUTOPILOT_STATE_FOR_GIMBAL_DEVICE
        for 0.5 s after ``now_s``)."""
        if math.isfinite(yaw_rad):
            self.vehicle_yaw_rad = float(yaw_rad)
            if math.isfinite(now_s):
                self._yaw_from_attitude_s = now_s

    # ---- dynamics ------------------------------------------------------------------------------
    def step(self, now_s: float) -> None:
        """Advance both axes towards the setpoint, slew-rate and range limited."""
        dt = 0.0 if self._last_step_s is None else max(0.0, now_s - self._last_step_s)
        self._last_step_s = now_s
        lim, sp = self.limits, self.setpoint
        max_step = lim.max_rate_rad_s * dt
        p0, y0 = self.pitch_rad, self.yaw_rel_rad
        p_lo, p_hi, y_lo, y_hi = lim.pitch_min_rad, lim.pitch_max_rad, lim.yaw_min_rad, lim.yaw_max_rad
        if math.isfinite(sp.pitch_rad):
            self.pitch_rad = slew(p0, sp.pitch_rad, max_step, p_lo, p_hi)
        elif math.isfinite(sp.pitch_rate_rad_s):
            self.pitch_rad = slew(p0, p0 + sp.pitch_rate_rad_s * dt, max_step, p_lo, p_hi)
        if math.isfinite(sp.yaw_rad):
            rel = sp.yaw_rad - self.vehicle_yaw_rad if sp.yaw_in_earth_frame else sp.yaw_rad
            # shortest way round, then the mechanical range
            self.yaw_rel_rad = slew(y0, y0 + wrap_pi(rel - y0), max_step, y_lo, y_hi)
        elif math.isfinite(sp.yaw_rate_rad_s):
            self.yaw_rel_rad = slew(y0, y0 + sp.yaw_rate_rad_s * dt, max_step, y_lo, y_hi)
        if dt > 0:
            self.pitch_rate_rad_s = (self.pitch_rad - p0) / dt
            self.yaw_rate_rad_s = (self.yaw_rel_rad - y0) / dt

    @property
    def earth_yaw_rad(self) -> float:
        return wrap_pi(self.vehicle_yaw_rad + self.yaw_rel_rad)

    def camera_attitude(self) -> tuple[float, float]:
        """Earth-frame (yaw, pitch) the camera looks along."""
        return self.earth_yaw_rad, self.pitch_rad

    # ---- outputs -------------------------------------------------------------------------------
    def information_message(self, boot_ms: int):
        lim = self.limits
        cap = (_F.GIMBAL_DEVICE_CAP_FLAGS_HAS_PITCH_AXIS | _F.GIMBAL_DEVICE_CAP_FLAGS_HAS_PITCH_FOLLOW
               | _F.GIMBAL_DEVICE_CAP_FLAGS_HAS_PITCH_LOCK | _F.GIMBAL_DEVICE_CAP_FLAGS_HAS_YAW_AXIS
               | _F.GIMBAL_DEVICE_CAP_FLAGS_HAS_YAW_FOLLOW | _F.GIMBAL_DEVICE_CAP_FLAGS_HAS_YAW_LOCK)
        return mavlink.MAVLink_gimbal_device_information_message(
            boot_ms, b"swarm-ctl", b"sim-bridge gimbal", b"", 1, 1, self.system_id, cap, 0,
            0.0, 0.0, lim.pitch_min_rad, lim.pitch_max_rad, lim.yaw_min_rad, lim.yaw_max_rad, 0)

    def status_message(self, boot_ms: int):
        """GIMBAL_DEVICE_ATTITUDE_STATUS, q with yaw in the vehicle frame (flag 32), delta_yaw = heading."""
        flags = (_F.GIMBAL_DEVICE_FLAGS_ROLL_LOCK | _F.GIMBAL_DEVICE_FLAGS_PITCH_LOCK | _YAW_VEHICLE
                 | (_YAW_LOCK if self.setpoint.yaw_in_earth_frame else 0))
        q = quat_wxyz_from_rot(rot_ned_from_body(self.yaw_rel_rad, self.pitch_rad, 0.0))
        return mavlink.MAVLink_gimbal_device_attitude_status_message(
            0, 0, boot_ms, flags, [float(x) for x in q], 0.0, float(self.pitch_rate_rad_s),
            float(self.yaw_rate_rad_s), 0, float(self.vehicle_yaw_rad), math.nan, 0)

    def heartbeat_message(self):
        return mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GIMBAL, mavlink.MAV_AUTOPILOT_INVALID,
                                                 0, 0, mavlink.MAV_STATE_ACTIVE, 3)

    def tick(self, now_s: float, boot_ms: int) -> None:
        """Step, then send the status when due (and a HEARTBEAT at 1 Hz)."""
        self.step(now_s)
        if now_s >= self._next_hb_s:
            self._send(self.heartbeat_message())
            self._next_hb_s = now_s + 1.0
        if now_s >= self._next_status_s:
            self._send(self.status_message(boot_ms))
            self.counts["status_sent"] += 1
            self._next_status_s = max(self._next_status_s + self.status_period_s, now_s)
