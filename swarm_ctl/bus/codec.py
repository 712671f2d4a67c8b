"""The swarm bus's codec (pure): an agent's own state ↔ MAVLink 2 messages ↔ the neighbour table.

Wire format — standard MAVLink 2 messages (pymavlink codec), source system = the agent's vehicle
system id, source component = ``bus.component_id`` (191, onboard computer):

* ``GLOBAL_POSITION_INT`` (33) — the agent's own position (lat/lon degE7, alt mm AMSL) and NED
  velocity (cm/s). Geodetic because each vehicle's local NED has its own origin (its home).
* ``FOLLOW_TARGET`` (144) — the agent's target estimate: lat/lon/alt, NED velocity, and
  ``position_cov`` = variances (m²) of the north, east, down position; ``custom_state`` bit 0 = the
  agent's own camera sees the target now. ``est_capabilities`` = POS | VEL. FOLLOW_TARGET has no
  velocity covariance, so ``acc`` carries the variances of v_N, v_E, v_D (m²/s²) — ACCEL is *not*
  set in ``est_capabilities``, so a standard reader ignores the field.

  The variances are a *conservative diagonal bound* of the full 6×6 covariance P:
  ``c · diag(P)`` with ``c = λ_max(D^{-1/2} P D^{-1/2})`` (D = diag P), the smallest c with
  ``c·D ⪰ P``. A receiver fusing it by covariance intersection therefore never becomes
  over-confident, although the cross-correlations are not transmitted.
* ``CAMERA_TRACKING_GEO_STATUS`` (276) — the agent's *own* detection of this tick (``bus.share_detections``),
  right after its GLOBAL_POSITION_INT in the same datagram: ``lat``/``lon``/``alt`` = a point on the
  detection's ray, ``dist`` (m) its distance from the camera, i.e. the ray runs from the position just
  sent (the camera is co-located with the vehicle) through that point. A receiver updates its own
  filter with the ray (:func:`swarm_ctl.estimation.observation.ray_observation`): the cameras see the
  target from different sides, so one's poorly observed range is another's well observed bearing.
  ``h_acc``/``v_acc``/``vel_*``/``hdg`` are NaN (unknown).
* Times: ``time_boot_ms`` / ``timestamp`` are the sender's vehicle time (ms). The receiver reads
  them in its own clock (:class:`swarm_ctl.bus.peer_clock.PeerClock`: the smallest
  ``received − sent`` of the last seconds), so a neighbour's ray and estimate carry the time they
  were taken, not the time they arrived (a radio delivers them up to ≈ 0.7 s late).
* ``HEARTBEAT`` (0) at 1 Hz — MAV_TYPE_ONBOARD_CONTROLLER; ``custom_mode`` = agent phase code,
  ``system_status`` = MAV_STATE (ACTIVE tracking, CRITICAL in a failsafe).

Positions go through :class:`swarm_ctl.geometry.frames.LocalGeodetic` about each vehicle's own origin
(:class:`~swarm_ctl.geometry.frames.Home`): on the wire everything is geodetic.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from swarm_ctl.bus.table import PeerTable, TargetShare
from swarm_ctl.geometry.frames import Home, LocalGeodetic

FOLLOW_TARGET_POS = 1
FOLLOW_TARGET_VEL = 2
CUSTOM_STATE_SEES_TARGET = 1


@dataclass(frozen=True, slots=True)
class OwnState:
    """What an agent publishes about itself (own NED frame)."""

    pos_ned_m: np.ndarray
    vel_ned_m_s: np.ndarray
    yaw_rad: float = 0.0
    target_pos_ned_m: np.ndarray | None = None
    target_vel_ned_m_s: np.ndarray | None = None
    target_cov: np.ndarray | None = None  # (6, 6) full covariance of [pos, vel]
    sees_target: bool = False
    status: int = 0
    system_status: int = mavlink2.MAV_STATE_ACTIVE
    #: this tick's own detection: camera → a point on its ray (NED m), relative to ``pos_ned_m``
    ray_ned_m: np.ndarray | None = None


def _local(home: Home) -> LocalGeodetic:
    return home if isinstance(home, LocalGeodetic) else LocalGeodetic.about(home)


def conservative_diagonal(cov) -> np.ndarray:
    """Variances ``c · diag(P)`` with ``c = λ_max(D^{-1/2} P D^{-1/2})`` so that ``diag(c·d) ⪰ P``.

    Non-finite or non-positive diagonals become a large variance (1e4) — never NaN on the wire.
    """
    P = np.asarray(cov, float)
    d = np.diag(P).copy()
    if not np.all(np.isfinite(P)) or np.any(d <= 0):
        return np.full(P.shape[0], 1e4)
    s = 1.0 / np.sqrt(d)
    corr = 0.5 * (P + P.T) * s[:, None] * s[None, :]
    c = max(1.0, float(np.linalg.eigvalsh(corr)[-1]))
    return np.minimum(c * d, 1e8)


def _finite_list(x) -> list[float]:
    """``np.nan_to_num(x).tolist()`` for a short vector (NaN → 0, ±inf → ±float max), without numpy."""
    out = []
    for c in x:
        c = float(c)
        out.append(c if c - c == 0.0 else (0.0 if c != c else math.copysign(_FLOAT_MAX, c)))
    return out


_FLOAT_MAX = float(np.finfo(float).max)


def encode_own_state(own: OwnState, home: Home | LocalGeodetic,
                     time_boot_ms: int) -> list[mavlink2.MAVLink_message]:
    """OwnState -> GLOBAL_POSITION_INT (+ FOLLOW_TARGET when there is an estimate)."""
    geo = _local(home)
    lat, lon, alt = geo.to_geodetic(own.pos_ned_m)
    v = _finite_list(own.vel_ned_m_s)
    hdg = int(round(math.degrees(float(own.yaw_rad)) % 360.0 * 100)) % 36000
    t_ms = int(time_boot_ms) & 0xFFFFFFFF
    msgs: list[mavlink2.MAVLink_message] = [mavlink2.MAVLink_global_position_int_message(
        t_ms, int(round(float(lat) * 1e7)), int(round(float(lon) * 1e7)), int(round(float(alt) * 1000)),
        int(round(-float(own.pos_ned_m[2]) * 1000)),
        *(int(round(min(max(c * 100.0, -32768.0), 32767.0))) for c in v), hdg)]
    if own.target_pos_ned_m is not None:
        tlat, tlon, talt = geo.to_geodetic(own.target_pos_ned_m)
        tv = [0.0, 0.0, 0.0] if own.target_vel_ned_m_s is None else _finite_list(own.target_vel_ned_m_s)
        var = np.full(6, 1e4) if own.target_cov is None else conservative_diagonal(own.target_cov)
        msgs.append(mavlink2.MAVLink_follow_target_message(
            t_ms, FOLLOW_TARGET_POS | FOLLOW_TARGET_VEL, int(round(float(tlat) * 1e7)),
            int(round(float(tlon) * 1e7)), float(talt), [float(x) for x in tv], [float(x) for x in var[3:]],
            [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [float(x) for x in var[:3]],
            CUSTOM_STATE_SEES_TARGET if own.sees_target else 0))
    if own.ray_ned_m is not None:
        ray = np.asarray(own.ray_ned_m, float)
        dist = float(np.linalg.norm(ray))
        if math.isfinite(dist) and dist > 1.0:
            plat, plon, palt = geo.to_geodetic(np.asarray(own.pos_ned_m, float) + ray)
            nan = math.nan
            msgs.append(mavlink2.MAVLink_camera_tracking_geo_status_message(
                mavlink2.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE, int(round(float(plat) * 1e7)),
                int(round(float(plon) * 1e7)), float(palt), nan, nan, nan, nan, nan, nan, dist, nan, nan))
    return msgs


def encode_status(own: OwnState) -> mavlink2.MAVLink_message:
    return mavlink2.MAVLink_heartbeat_message(
        mavlink2.MAV_TYPE_ONBOARD_CONTROLLER, mavlink2.MAV_AUTOPILOT_INVALID, 0, int(own.status) & 0xFFFFFFFF,
        int(own.system_status), 3)


def decode_into(table: PeerTable, msg: mavlink2.MAVLink_message, home: Home | LocalGeodetic,
                now_s: float) -> bool:
    """Apply one bus message to ``table`` (positions converted into our NED about ``home``)."""
    sid = msg.get_srcSystem()
    mid = msg.get_msgId()
    if mid == mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
        pos = _local(home).to_ned(msg.lat / 1e7, msg.lon / 1e7, msg.alt / 1000.0)
        table.update_position(sid, now_s, pos, np.array([msg.vx / 100.0, msg.vy / 100.0, msg.vz / 100.0]),
                              sent_s=msg.time_boot_ms / 1000.0)
        return True
    if mid == mavlink2.MAVLINK_MSG_ID_FOLLOW_TARGET:
        if not msg.est_capabilities & FOLLOW_TARGET_POS:
            return False
        vel_l = list(msg.vel) if msg.est_capabilities & FOLLOW_TARGET_VEL else [0.0, 0.0, 0.0]
        if not (math.isfinite(msg.alt) and all(math.isfinite(v) for v in vel_l)):
            return False
        pos = _local(home).to_ned(msg.lat / 1e7, msg.lon / 1e7, msg.alt)
        vel = np.array(vel_l, float)
        # variances: NaN → large, clipped to [1e-6, 1e8] (never NaN into the filter)
        var = [min(max(v, 1e-6), 1e8) if math.isfinite(v) else (1e8 if v > 0 else 1e4)
               for v in (*msg.position_cov, *msg.acc)]
        cov = np.diag(var)
        taken = table.taken_s(sid, msg.timestamp / 1000.0, now_s)  # the estimate's time, in ours
        table.update_target(sid, TargetShare(taken, pos, vel, cov, bool(msg.custom_state & 1)))
        return True
    if mid == mavlink2.MAVLINK_MSG_ID_CAMERA_TRACKING_GEO_STATUS:
        if msg.tracking_status != mavlink2.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE or not (
                math.isfinite(msg.alt) and math.isfinite(msg.dist) and 1.0 < msg.dist < 1e4):
            return False
        point = _local(home).to_ned(msg.lat / 1e7, msg.lon / 1e7, msg.alt)
        return table.update_ray(sid, now_s, point, float(msg.dist))
    if mid == mavlink2.MAVLINK_MSG_ID_HEARTBEAT and msg.type == mavlink2.MAV_TYPE_ONBOARD_CONTROLLER:
        table.update_status(sid, now_s, msg.custom_mode, msg.system_status)
        return True
    return False
