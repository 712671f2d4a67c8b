"""The IBVS model the law is stated in: features, the interaction matrix ``L_s``, the robot Jacobian
``J``, the actuator scale of the weighted pseudo-inverse, the one-level task and the look-at pointing.

Pure numpy, the equations in the docstrings (the whole law, and how
:func:`~swarm_ctl.control.ibvs.compute_command` composes these, is in :mod:`swarm_ctl.control.ibvs`'s
module doc). The public functions check their inputs; the underscored closed forms do not (the
controller's hot path calls them with checked values).
"""

from __future__ import annotations

import math

import numpy as np

from swarm_ctl.config import LimitsConfig
from swarm_ctl.control.checks import checked_array, checked_number
from swarm_ctl.control.task_priority import weighted_pinv
from swarm_ctl.errors import DegenerateGeometry, GeometryError
from swarm_ctl.geometry.camera import MIN_DEPTH_M, PinholeCamera

__all__ = ["acquisition_rates", "actuator_scale", "desired_feature", "feature_from_pixel",
           "feature_from_point",
           "interaction_matrix", "n_dof", "primary_task", "robot_jacobian"]


# --- geometry (unchecked internals) ----------------------------------------------------------------
def _rot_ned_from_camera(cam_yaw: float, pitch: float) -> np.ndarray:
    """Closed form of ``Rz(ψ) Ry(θ) R_GC`` (equal to frames.rot_ned_from_camera, 30× faster)."""
    cy, sy, cp, sp = math.cos(cam_yaw), math.sin(cam_yaw), math.cos(pitch), math.sin(pitch)
    return np.array([[-sy, cy * sp, cy * cp], [cy, sy * sp, sy * cp], [0.0, cp, -sp]])


def _L(x1: float, x2: float, x3: float) -> np.ndarray:
    return np.array([[-x3, 0.0, x1 * x3, x1 * x2, -(1.0 + x1 * x1), x2],
                     [0.0, -x3, x2 * x3, 1.0 + x2 * x2, -x1 * x2, -x1],
                     [0.0, 0.0, x3 * x3, x2 * x3, -x1 * x3, 0.0]])


def _J(R_CN: np.ndarray, pitch: float, n: int) -> np.ndarray:
    J = np.zeros((6, n))
    J[:3, :3] = R_CN
    # R_CN e_D = [0, cos θ, −sin θ];  R_CN Rz(ψ) e_y = [1, 0, 0]
    J[4, 3], J[5, 3] = math.cos(pitch), -math.sin(pitch)
    if n >= 5:  # n = 4: a fixed camera, no pitch axis
        J[3, 4] = 1.0
    if n == 6:
        J[4, 5], J[5, 5] = J[4, 3], J[5, 3]
    return J


# --- features -------------------------------------------------------------------------------------
def feature_from_point(p_cam_m) -> np.ndarray:
    """``s = [X/Z, Y/Z, 1/Z]`` for a camera-frame point (..., 3); ``Z < MIN_DEPTH_M`` raises
    :class:`DegenerateGeometry` (``behind_camera``)."""
    p = np.asarray(p_cam_m, dtype=float)
    if p.shape[-1:] != (3,):
        raise GeometryError(f"p_cam_m must have shape (..., 3), got {p.shape}")
    if not np.isfinite(p).all():
        raise GeometryError("p_cam_m must be finite")
    z = p[..., 2]
    if np.any(z < MIN_DEPTH_M):
        raise DegenerateGeometry("behind_camera", f"depth Z must be >= {MIN_DEPTH_M} m")
    return np.stack([p[..., 0] / z, p[..., 1] / z, 1.0 / z], axis=-1)


def feature_from_pixel(uv_px, range_m: float, camera: PinholeCamera) -> np.ndarray:
    """``s`` from a detection's pixel centre and a range estimate ‖p_q/c‖ (m):
    ``(x1, x2) = ((u − c_u)/f_x, (v − c_v)/f_y)``, ``Z = range / ‖[x1, x2, 1]‖``, ``x3 = 1/Z``."""
    uv = checked_array("uv_px", uv_px, (2,))
    r = checked_number("range_m", range_m)
    if r <= 0:
        raise GeometryError(f"range_m must be > 0, got {r}")
    x1 = (float(uv[0]) - camera.cu_px) / camera.fx_px
    x2 = (float(uv[1]) - camera.cv_px) / camera.fy_px
    return np.array([x1, x2, math.sqrt(x1 * x1 + x2 * x2 + 1.0) / r])


def desired_feature(desired_distance_m: float) -> np.ndarray:
    """``s* = [0, 0, 1/d_q]``; ``d_q`` must be positive."""
    d = checked_number("desired_distance_m", desired_distance_m)
    if d <= 0:
        raise GeometryError(f"desired_distance_m must be > 0, got {d}")
    return np.array([0.0, 0.0, 1.0 / d])


def interaction_matrix(s) -> np.ndarray:
    """The paper's ``L_s`` (3, 6) for ``s = [x1, x2, x3]`` (batch (..., 3) -> (..., 3, 6))::

        ⎡ −x3   0   x1·x3   x1·x2    −(1 + x1²)   x2 ⎤
        ⎢  0   −x3  x2·x3   1 + x2²  −x1·x2      −x1 ⎥      ṡ = L_s (V_c − V_q)
        ⎣  0    0   x3²     x2·x3    −x1·x3       0  ⎦

    Columns act on the camera twist ``[v_x, v_y, v_z, ω_x, ω_y, ω_z]`` in the camera frame.
    Raises :class:`GeometryError` on a bad shape or non-finite input and
    :class:`DegenerateGeometry` (``behind_camera``) when ``x3 ≤ 0`` (negative or infinite depth).
    """
    s = np.asarray(s, dtype=float)
    if s.shape[-1:] != (3,):
        raise GeometryError(f"s must have shape (..., 3), got {s.shape}")
    if not np.isfinite(s).all():
        raise GeometryError("s must be finite")
    if np.any(s[..., 2] <= 0):
        raise DegenerateGeometry("behind_camera", "x3 = 1/Z must be > 0")
    if s.ndim == 1:
        return _L(float(s[0]), float(s[1]), float(s[2]))
    x1, x2, x3 = s[..., 0], s[..., 1], s[..., 2]
    zero = np.zeros_like(x1)
    return np.stack([
        np.stack([-x3, zero, x1 * x3, x1 * x2, -(1.0 + x1 * x1), x2], axis=-1),
        np.stack([zero, -x3, x2 * x3, 1.0 + x2 * x2, -x1 * x2, -x1], axis=-1),
        np.stack([zero, zero, x3 * x3, x2 * x3, -x1 * x3, zero], axis=-1),
    ], axis=-2)


def n_dof(*, fixed_camera: bool = False, gimbal_yaw: bool = False) -> int:
    """Actuated DOF: 4 = ``[v_N, v_E, v_D, ψ̇]`` (fixed camera), 5 = + gimbal pitch, 6 = + gimbal yaw."""
    return 4 if fixed_camera else (6 if gimbal_yaw else 5)


def robot_jacobian(yaw_rad: float, gimbal_pitch_rad: float, gimbal_yaw_rad: float = 0.0,
                   *, gimbal_yaw: bool = False, fixed_camera: bool = False) -> np.ndarray:
    """``J`` (6, n) with ``V_c = J q̇`` (camera twist in the camera frame), n = :func:`n_dof`.

    ``q̇ = [v_N, v_E, v_D, ψ̇, θ̇ (, ψ̇_g)]``; the camera's earth yaw is ``ψ + ψ_g`` (``gimbal_yaw_rad``
    is the gimbal's yaw relative to the vehicle heading), its pitch ``θ``::

        J = ⎡ R_CN   0          0                   (0)       ⎤
            ⎣ 0      R_CN e_D   R_CN Rz(ψ+ψ_g) e_y   (R_CN e_D) ⎦

    A fixed camera (``fixed_camera``: levelled at a constant pitch θ, yaw = heading) has only the first
    four columns, ``q̇ = [v_N, v_E, v_D, ψ̇]``.
    """
    yaw = checked_number("yaw_rad", yaw_rad)
    pitch = checked_number("gimbal_pitch_rad", gimbal_pitch_rad)
    gyaw = 0.0 if fixed_camera else checked_number("gimbal_yaw_rad", gimbal_yaw_rad)
    return _J(_rot_ned_from_camera(yaw + gyaw, pitch).T, pitch,
              n_dof(fixed_camera=fixed_camera, gimbal_yaw=gimbal_yaw))


def actuator_scale(limits: LimitsConfig, *, gimbal_yaw: bool = False,
                   fixed_camera: bool = False) -> np.ndarray:
    """``D`` diagonal (n,) of the weighted pseudo-inverse: each DOF's saturation limit (see module doc)."""
    v_xy = limits.max_speed_xy_m_s
    v_z = min(limits.max_speed_up_m_s, limits.max_speed_down_m_s)
    d = [v_xy, v_xy, v_z, limits.max_yaw_rate_rad_s]
    if not fixed_camera:
        d.append(limits.max_gimbal_rate_rad_s)
        if gimbal_yaw:
            d.append(limits.max_gimbal_rate_rad_s)
    return np.array(d)


def primary_task(e, L, J, lambda_gain: float, scale) -> tuple[np.ndarray, np.ndarray]:
    """One-level law: ``q̇_e = −λ (L J)⁺_W e`` (n,) and projector ``P = I − (L J)⁺_W L J`` (n, n)."""
    e = checked_array("e", e, (3,))
    lam = checked_number("lambda_gain", lambda_gain)
    if lam <= 0:
        raise GeometryError(f"lambda_gain must be > 0, got {lam}")
    A = np.asarray(L, dtype=float) @ np.asarray(J, dtype=float)
    Ainv, _ = weighted_pinv(A, scale)
    return -lam * (Ainv @ e), np.eye(A.shape[1]) - Ainv @ A


def acquisition_rates(cam_pos_ned_m, cam_yaw_rad: float, gimbal_pitch_rad: float, target_ned_m,
                      gain_1_s: float, limits: LimitsConfig) -> tuple[float, float]:
    """Look-at P-controller ``(ψ̇, θ̇) = sat(k · (wrap(ψ* − ψ), θ* − θ))``.

    ``ψ* = atan2(dE, dN)``, ``θ* = atan2(−dD, ‖(dN, dE)‖)`` clipped to the gimbal range (as
    :func:`~swarm_ctl.geometry.frames.look_at_yaw_pitch`), ``d = target − camera``; rates saturated
    at the yaw / gimbal limits.
    """
    c = checked_array("cam_pos_ned_m", cam_pos_ned_m, (3,))
    t = checked_array("target_ned_m", target_ned_m, (3,))
    yaw = checked_number("cam_yaw_rad", cam_yaw_rad)
    pitch = checked_number("gimbal_pitch_rad", gimbal_pitch_rad)
    return _acquire(c, t, yaw, pitch, checked_number("gain_1_s", gain_1_s), limits)


def _acquire(c: np.ndarray, t: np.ndarray, psi: float, theta: float, k: float,
             limits: LimitsConfig) -> tuple[float, float]:
    dn, de, dd = float(t[0] - c[0]), float(t[1] - c[1]), float(t[2] - c[2])
    yaw_star = math.atan2(de, dn)
    pitch_star = math.atan2(-dd, math.hypot(dn, de))
    pitch_star = min(max(pitch_star, math.radians(limits.gimbal_pitch_min_deg)),
                     math.radians(limits.gimbal_pitch_max_deg))
    yaw_err = (yaw_star - psi + math.pi) % (2.0 * math.pi) - math.pi
    ymax, gmax = limits.max_yaw_rate_rad_s, limits.max_gimbal_rate_rad_s
    return min(max(k * yaw_err, -ymax), ymax), min(max(k * (pitch_star - theta), -gmax), gmax)
