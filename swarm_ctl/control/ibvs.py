"""Image-based visual servoing of one ground point through a multirotor + gimbal robot Jacobian.

Feature and error (paper §IV-B)::

    s  = [x1, x2, x3] = [X/Z, Y/Z, 1/Z]      p_C = [X, Y, Z] target in the camera frame (m)
    s* = [0, 0, 1/d_q]                        centred, at depth d_q
    e  = s − s*

Camera twist ``V_c = [v; ω]`` (camera frame C: x right, y down, z optical; m/s and rad/s).  For a
target moving with ``V_q = [R_CN v_q; 0]`` (no target rotation)::

    ṡ = L_s (V_c − V_q),

          ⎡ −x3   0   x1·x3   x1·x2    −(1 + x1²)   x2 ⎤
    L_s = ⎢  0   −x3  x2·x3   1 + x2²  −x1·x2      −x1 ⎥
          ⎣  0    0   x3²     x2·x3    −x1·x3       0  ⎦

Robot (what a PX4 multirotor with a stabilised pitch — optionally pitch+yaw — gimbal actuates)::

    q̇ = [v_N, v_E, v_D (m/s), ψ̇ (vehicle yaw rate), θ̇ (gimbal pitch rate) (, ψ̇_g gimbal yaw rate)]
    R_NC = Rz(ψ + ψ_g) · Ry(θ) · R_GC                 (frames.rot_ned_from_camera)
    V_c = J q̇,   J = ⎡ R_CN   0          0                   (0)       ⎤   (6 × n, ViSP's cVe·eJe)
                     ⎣ 0      R_CN e_D   R_CN Rz(ψ+ψ_g) e_y   (R_CN e_D) ⎦

``e_D = [0, 0, 1]`` (yaw is a rotation about NED down), ``e_y = [0, 1, 0]`` (the gimbal pitch axis
after yaw).  In the camera frame these columns are simply ``R_CN e_D = [0, cos θ, −sin θ]`` and
``R_CN Rz e_y = [1, 0, 0]`` (the pitch axis is the camera's x axis).  The camera is co-located with
the vehicle (the paper's point model).

Control law (``mode='nullspace'``, default) — feed-forward plus a weighted task-priority stack::

    q̇ = q̇_ff + q̇_1 + β₂ q̇_2 + β_sp q̇_sp + β₃ q̇_3 + q̇_sep
    q̇_ff = [v_q, 0, 0 (, 0)]     J q̇_ff = V_q exactly, so ė = L_e J (q̇ − q̇_ff)
    level 1  centring:  L_{1:2} J q̇_1 = −λ₁ e_{1:2}
    level 2  depth (+ altitude hold), in the null space of level 1:
             L_3 J q̇ = −λ₂ e_3,   v_D = k_h (−h* − p_D)
    spread   bearing spread (swarm.spread_velocity, ``swarm.spread_gain`` > 0), projected:
             q̇_sp = P [u_spread, 0, 0 (, 0)]; the depth level's horizontal budget leaves it room,
             ‖(q̇_ff + q̇_1 + β₂ q̇_2)_xy‖ ≤ max(sqrt(v_max² − ‖q̇_sp,xy‖²), ‖(q̇_ff + q̇_1)_xy‖)
             (tangential and radial motion are nearly orthogonal), then β_sp fills what is left
    level 3  swarm term, projected: q̇_3 = P [u_s, 0, 0 (, 0)],  P = null-space projector of 1 and 2
    q̇_sep   hard separation (not projected: safety overrides centring); finally the velocity
             relative to the target's may not close on a neighbour within
             2 d_min + ‖v_prev − v_q‖²/(2 a_max) (swarm.remove_approach)

Unsaturated (β = 1) every level is met exactly, so ``ė = −λ e`` — the paper's exponential decay —
exactly as with the one-level law ``q̇ = q̇_ff − λ (L_e J)⁺_W e + (I − (L_e J)⁺_W L_e J) q̇₂``.
The split matters under saturation: the depth correction (often hundreds of m/s when far away,
because ``x3 = 1/Z``) is scaled down (β₂ ≤ 1, also limited to a braking speed
``sqrt(a_max |‖p_q/c‖ − d_q|) + a_max Δt``) without touching the centring, which keeps the target in view.

Weighting: ``A⁺_W = D (A D)⁺`` with ``D = diag(v_xy,max, v_xy,max, v_z,max, ψ̇_max, θ̇_max (, ψ̇_g,max))``
— the least-norm solution in *fractions of each actuator's limit*, which makes m/s and rad/s
commensurable: the target is centred with the cheap rotations (1 rad/s moves the image by ~1,
1 m/s by only 1/Z) and the depth is regulated with translation; the vertical limit (the smaller of
up/down) discourages altitude changes.  The projector uses the same weighting, so ``L_e J P = 0``.

Gain: constant λ (the paper), or ViSP's adaptive gain (:func:`adaptive_gain`, ``λ(∞) = λ``) per level
on the dimensionless errors ``‖e_{1:2}‖∞`` and ``|d_q e_3| = |d_q/Z − 1|``.

``mode='paper'``: the paper's plain sum ``V_c = −λ L_e⁺ e + V_q + [R_CN u_s; 0]`` mapped by
least squares ``q̇ = J⁺ V_c`` (J's linear block is invertible; the camera's roll about its optical
axis is not actuated, so ω is matched in the least-squares sense).  No altitude hold.

Degenerate cases give a defined, finite command with a ``reason`` (never NaN): no detection and the
estimate outside the image or behind the camera -> look-at pointing (:func:`acquisition_rates`) plus
feed-forward (and, with ``control.acquire_approach``, :func:`approach_velocity` towards the d_q
ring); depth below :data:`MIN_CONTROL_DEPTH_M` -> ``too_close``; ``σ_min/σ_max`` of the weighted
centring Jacobian below :data:`RANK_TOL` -> ``rank_loss``; no / non-finite estimate ->
``no_estimate`` (hover).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from swarm_ctl.config import ControlConfig, CoreConfig, LimitsConfig
from swarm_ctl.control.saturation import saturate_unchecked
from swarm_ctl.control.swarm import remove_approach, spread_unchecked, swarm_and_separation
from swarm_ctl.errors import DegenerateGeometry, GeometryError
from swarm_ctl.geometry.camera import MIN_DEPTH_M, PinholeCamera

log = logging.getLogger(__name__)

#: Below this depth (m) the 1/Z feature explodes: the controller only points and feeds forward.
MIN_CONTROL_DEPTH_M = 1.0
#: Relative smallest singular value of the weighted centring Jacobian below which rank is lost.
RANK_TOL = 1e-6

REASON_TRACK = "track"                      # detection used
REASON_TRACK_ESTIMATE = "track_estimate"    # no detection: projection of the estimate used
REASON_ACQUIRE = "acquire"                  # estimate outside the image: look-at pointing
REASON_BEHIND = "behind_camera"             # estimate behind the camera: look-at pointing
REASON_TOO_CLOSE = "too_close"
REASON_RANK_LOSS = "rank_loss"
REASON_NO_ESTIMATE = "no_estimate"
REASONS = (REASON_TRACK, REASON_TRACK_ESTIMATE, REASON_ACQUIRE, REASON_BEHIND, REASON_TOO_CLOSE,
           REASON_RANK_LOSS, REASON_NO_ESTIMATE)


@dataclass(frozen=True, slots=True, eq=False)
class Command:
    """One actuator command (all finite).

    ``vel_ned_m_s`` (3,) NED velocity; ``yaw_rate_rad_s`` vehicle yaw rate (about NED down, positive
    from north towards east); ``gimbal_pitch_rate_rad_s`` (positive raises the camera);
    ``gimbal_yaw_rate_rad_s`` (0 unless ``control.gimbal_yaw``); ``reason`` one of :data:`REASONS`;
    ``e`` (3,) the feature error ``s − s*`` used (zeros when none); ``source``
    ``'detection' | 'estimate' | 'none'``.
    """

    vel_ned_m_s: np.ndarray
    yaw_rate_rad_s: float
    gimbal_pitch_rate_rad_s: float
    gimbal_yaw_rate_rad_s: float
    reason: str
    e: np.ndarray
    source: str = "none"

    @property
    def qdot(self) -> np.ndarray:
        """``[v_N, v_E, v_D, ψ̇, θ̇, ψ̇_g]`` (6,)."""
        return np.array([*self.vel_ned_m_s, self.yaw_rate_rad_s, self.gimbal_pitch_rate_rad_s,
                         self.gimbal_yaw_rate_rad_s])


# --- input checks -----------------------------------------------------------------------------------
def _arr(name: str, value, shape: tuple[int, ...]) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise GeometryError(f"{name} must be numeric with shape {shape}, got {value!r}") from None
    if a.shape != shape:
        raise GeometryError(f"{name} must have shape {shape}, got {a.shape}")
    if not np.isfinite(a).all():
        raise GeometryError(f"{name} must be finite, got {a!r}")
    return a


def _num(name: str, value) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise GeometryError(f"{name} must be a real number, got {value!r}") from None
    if not math.isfinite(x):
        raise GeometryError(f"{name} must be finite, got {value!r}")
    return x


def _finite_or_none(name: str, value, shape: tuple[int, ...]) -> np.ndarray | None:
    """``None`` for missing or non-finite *data*; raises on a wrong shape (a caller bug)."""
    if value is None:
        return None
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise GeometryError(f"{name} must be numeric with shape {shape}, got {value!r}") from None
    if a.shape != shape:
        raise GeometryError(f"{name} must have shape {shape}, got {a.shape}")
    return a if np.isfinite(a).all() else None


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
    uv = _arr("uv_px", uv_px, (2,))
    r = _num("range_m", range_m)
    if r <= 0:
        raise GeometryError(f"range_m must be > 0, got {r}")
    x1 = (float(uv[0]) - camera.cu_px) / camera.fx_px
    x2 = (float(uv[1]) - camera.cv_px) / camera.fy_px
    return np.array([x1, x2, math.sqrt(x1 * x1 + x2 * x2 + 1.0) / r])


def desired_feature(desired_distance_m: float) -> np.ndarray:
    """``s* = [0, 0, 1/d_q]``; ``d_q`` must be positive."""
    d = _num("desired_distance_m", desired_distance_m)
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
    yaw = _num("yaw_rad", yaw_rad)
    pitch = _num("gimbal_pitch_rad", gimbal_pitch_rad)
    gyaw = 0.0 if fixed_camera else _num("gimbal_yaw_rad", gimbal_yaw_rad)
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


def weighted_pinv(A, scale) -> tuple[np.ndarray, float]:
    """``A⁺_W = D (A D)⁺`` (n, m) and ``σ_min/σ_max`` of ``A D``; raises ``DegenerateGeometry('rank_loss')``.

    ``A⁺_W b`` minimises ``‖D⁻¹ q̇‖`` subject to ``A q̇ = b`` (A of full row rank).
    """
    A = np.asarray(A, dtype=float)
    D = np.asarray(scale, dtype=float)
    if A.ndim != 2 or D.shape != (A.shape[1],):
        raise GeometryError(f"A (m, n) and scale (n,) do not match: {A.shape}, {D.shape}")
    if not (np.isfinite(A).all() and np.isfinite(D).all() and np.all(D > 0)):
        raise GeometryError("A must be finite and scale positive and finite")
    AD = A * D[None, :]
    U, S, Vt = np.linalg.svd(AD, full_matrices=False)
    if S.size == 0 or S[0] <= 0 or S[-1] < RANK_TOL * S[0]:
        raise DegenerateGeometry("rank_loss", f"singular values {S}")
    # (AD)⁺ = V diag(1/σ) Uᵀ
    return D[:, None] * ((Vt.T / S[None, :]) @ U.T), float(S[-1] / S[0])


def _row_pinv(A: np.ndarray, rel_tol: float, ref_sq: float | None) -> np.ndarray:
    """Pseudo-inverse of a 1- or 2-row matrix through its Gram matrix ``G = A Aᵀ``: ``A⁺ = Aᵀ G⁺``.

    Eigenvalues of G (σ²) at or below ``rel_tol² · ref_sq`` are truncated (rank 1: ``G⁺ = G / λ₁²``).
    ``ref_sq=None`` is the strict mode of the first level: the reference is G's own largest
    eigenvalue and any truncation raises ``DegenerateGeometry('rank_loss')``.
    """
    m = A.shape[0]
    strict = ref_sq is None
    if m > 2:
        U, S, Vt = np.linalg.svd(A, full_matrices=False)
        ref = S[0] if strict and S.size else math.sqrt(ref_sq or 0.0)
        keep = S > rel_tol * ref
        if strict and not keep.all():
            raise DegenerateGeometry("rank_loss", f"singular values {S}")
        return (Vt[keep].T / S[keep][None, :]) @ U[:, keep].T
    G = A @ A.T
    if m == 1:
        g = float(G[0, 0])
        if g <= (0.0 if strict else rel_tol * rel_tol * ref_sq):
            if strict:
                raise DegenerateGeometry("rank_loss", "zero task row")
            return np.zeros((A.shape[1], 1))
        return A.T / g
    a, b, c = float(G[0, 0]), float(G[0, 1]), float(G[1, 1])
    mean, half = 0.5 * (a + c), math.hypot(0.5 * (a - c), b)
    l1, l2 = mean + half, mean - half
    tol = rel_tol * rel_tol * (l1 if strict else ref_sq)
    if l1 <= tol or l1 <= 0.0:
        if strict:
            raise DegenerateGeometry("rank_loss", "zero task matrix")
        return np.zeros((A.shape[1], 2))
    if l2 > tol:
        Ginv = np.array([[c, -b], [-b, a]]) / (a * c - b * b)
    elif strict:
        raise DegenerateGeometry("rank_loss", f"Gram eigenvalues {l1:.3g}, {l2:.3g}")
    else:
        Ginv = G / (l1 * l1)
    return A.T @ Ginv


def task_priority(tasks, scale) -> tuple[list[np.ndarray], np.ndarray]:
    """Weighted task-priority resolution (Siciliano–Slotine), level 1 first.

    ``tasks`` = [(A_1, b_1), (A_2, b_2), ...] with ``A_k`` (m_k, n), ``b_k`` (m_k,); ``D = diag(scale)``.
    In ``y = D⁻¹ q̇`` (fractions of each actuator's limit), with ``Ã_k = A_k D`` and ``N_0 = I``::

        y_k = (Ã_k N_{k−1})⁺ (b_k − Ã_k Σ_{j<k} y_j),     N_k = N_{k−1} − (Ã_k N_{k−1})⁺ (Ã_k N_{k−1})

    Returns the per-level contributions ``q̇_k = D y_k`` and the remaining null-space projector in
    q̇-space ``P = D N_K D⁻¹`` (``A_k P = 0`` for every k).  Level 1 must have full row rank
    (``σ_min/σ_max ≥ RANK_TOL``, else :class:`DegenerateGeometry` ``rank_loss``); lower levels use a
    truncated pseudo-inverse, i.e. they are met in the least-squares sense where they conflict with
    higher ones.
    """
    D = np.asarray(scale, dtype=float)
    n = D.size
    N = np.eye(n)
    y_acc = np.zeros(n)
    out: list[np.ndarray] = []
    for level, (A, b) in enumerate(tasks):
        At = np.asarray(A, dtype=float) * D[None, :]
        if level == 0:
            AN = At
            Apinv = _row_pinv(AN, RANK_TOL, None)
        else:
            AN = At @ N
            Apinv = _row_pinv(AN, RANK_TOL, float((At * At).sum()))
        y = Apinv @ (np.asarray(b, dtype=float) - At @ y_acc)
        out.append(D * y)
        y_acc = y_acc + y
        N = N - Apinv @ AN
    return out, D[:, None] * N / D[None, :]


def primary_task(e, L, J, lambda_gain: float, scale) -> tuple[np.ndarray, np.ndarray]:
    """One-level law: ``q̇_e = −λ (L J)⁺_W e`` (n,) and projector ``P = I − (L J)⁺_W L J`` (n, n)."""
    e = _arr("e", e, (3,))
    lam = _num("lambda_gain", lambda_gain)
    if lam <= 0:
        raise GeometryError(f"lambda_gain must be > 0, got {lam}")
    A = np.asarray(L, dtype=float) @ np.asarray(J, dtype=float)
    Ainv, _ = weighted_pinv(A, scale)
    return -lam * (Ainv @ e), np.eye(A.shape[1]) - Ainv @ A


def adaptive_gain(err: float, lambda_inf: float, lambda_zero: float | None, slope: float) -> float:
    """ViSP's ``vpAdaptiveGain``: ``λ(x) = (λ₀ − λ∞) exp(−λ'₀ x / (λ₀ − λ∞)) + λ∞`` for ``x = err ≥ 0``.

    ``λ(0) = λ₀``, ``λ(∞) = λ∞``, ``−dλ/dx(0) = λ'₀``.  ``lambda_zero`` None or ≤ ``lambda_inf`` gives
    the constant ``λ∞`` (the paper's law).
    """
    x = _num("err", err)
    if x < 0:
        raise GeometryError(f"err must be >= 0, got {x}")
    if lambda_zero is None or lambda_zero <= lambda_inf:
        return float(lambda_inf)
    dl = lambda_zero - lambda_inf
    return float(dl * math.exp(-slope * x / dl) + lambda_inf)


def centring_lambda(control: ControlConfig, fixed_camera: bool = True) -> float:
    """λ₁ of the centring rows: with a gimbal ``control.gimbal_centring_gain`` if set, else
    ``control.centring_gain`` if set, else ``control.lambda_gain``.

    Per-row gains keep the exponential decay per feature, ``ė_i = −λ_i e_i`` with
    ``Λ = diag(λ₁, λ₁, λ₂)``; unsaturated, a target-velocity error δv (m/s, across the line of sight)
    leaves a steady centring error ``e ≈ δv / (λ₁ Z)`` — λ₁ = 2 halves it — while the depth row keeps
    λ₂ = ``lambda_gain`` (its correction is flown through the vehicle's lagging velocity loop).
    """
    if not fixed_camera and control.gimbal_centring_gain is not None:
        return float(control.gimbal_centring_gain)
    return control.lambda_gain if control.centring_gain is None else float(control.centring_gain)


def depth_lambda(control: ControlConfig, fixed_camera: bool = True) -> float:
    """λ₂ of the depth row: ``control.gimbal_lambda_gain`` with a gimbal if set, else ``lambda_gain``."""
    if not fixed_camera and control.gimbal_lambda_gain is not None:
        return float(control.gimbal_lambda_gain)
    return control.lambda_gain


def _max_fraction(a: np.ndarray, b: np.ndarray, lim: LimitsConfig, r_xy: float | None = None) -> float:
    """Largest β ∈ [0, 1] such that the command ``a + β b`` (n,) respects the speed and rate limits;
    0 if ``a`` itself does not.  (Acceleration is limited afterwards by the rate limiter.)
    ``r_xy`` replaces the horizontal speed limit (a budget with room reserved for another term)."""
    beta = 1.0
    # horizontal speed disc ‖a_xy + β b_xy‖ ≤ r:  |b|² β² + 2 (a·b) β + |a|² − r² ≤ 0
    r = lim.max_speed_xy_m_s if r_xy is None else r_xy
    a0, a1, b0, b1 = float(a[0]), float(a[1]), float(b[0]), float(b[1])
    g = a0 * a0 + a1 * a1 - r * r
    if g > 1e-9 * r * r:
        return 0.0
    bb = b0 * b0 + b1 * b1
    if bb > 0:
        pb = a0 * b0 + a1 * b1
        beta = min(beta, (-pb + math.sqrt(max(pb * pb - bb * g, 0.0))) / bb)
    # linear bounds lo ≤ a_i + β b_i ≤ hi
    ymax, gmax = lim.max_yaw_rate_rad_s, lim.max_gimbal_rate_rad_s
    bounds = [(2, -lim.max_speed_up_m_s, lim.max_speed_down_m_s), (3, -ymax, ymax)]
    if a.size > 4:
        bounds.append((4, -gmax, gmax))
    if a.size > 5:
        bounds.append((5, -gmax, gmax))
    for i, lo, hi in bounds:
        ai, bi = float(a[i]), float(b[i])
        if ai < lo - 1e-12 or ai > hi + 1e-12:
            return 0.0
        if bi > 0:
            beta = min(beta, (hi - ai) / bi)
        elif bi < 0:
            beta = min(beta, (lo - ai) / bi)
    return min(max(beta, 0.0), 1.0)


def _lag_compensation(A12: np.ndarray, dv_ned: np.ndarray, lim: LimitsConfig, n: int) -> np.ndarray | None:
    """Rates ``ω = −(A_ω)⁺_W A_v Δv`` that cancel the centring-image motion of a velocity change Δv
    (saturation or a lagging velocity loop).

    ``A12`` (2, n) is ``L_{1:2} J``; ``A_v`` its NED-velocity columns, ``A_ω`` its rate columns.  None
    when ``A_ω`` is ill-conditioned (σ_min/σ_max < 0.05), e.g. a yaw-only camera looking straight down.
    A fixed camera (n = 4, yaw only) cancels what it can in the least-squares sense,
    ``ω = −A_ωᵀ A_v Δv / ‖A_ω‖²`` (the horizontal image motion).
    """
    Av, Aw = A12[:, :3], A12[:, 3:]
    if n == 4:
        a = Aw[:, 0]
        aa = float(a @ a)
        return None if aa < 1e-12 else np.array([-float(a @ (Av @ dv_ned)) / aa])
    rates = [lim.max_yaw_rate_rad_s, lim.max_gimbal_rate_rad_s]
    D = np.array(rates + [lim.max_gimbal_rate_rad_s] if n == 6 else rates)
    AwD = Aw * D[None, :]
    G = AwD @ AwD.T
    a, b, c = float(G[0, 0]), float(G[0, 1]), float(G[1, 1])
    half = math.hypot(0.5 * (a - c), b)
    l1, l2 = 0.5 * (a + c) + half, 0.5 * (a + c) - half
    if not (l1 > 0.0 and l2 > 0.05**2 * l1):
        return None
    Ginv = np.array([[c, -b], [-b, a]]) / (a * c - b * b)
    return -(D[:, None] * (AwD.T @ Ginv)) @ (Av @ dv_ned)


def _buffer_m(prev_vel: np.ndarray | None, v_ff: np.ndarray, cfg: CoreConfig) -> float:
    """No-approach radius ``2 d_min + s²/(2 a_max)``, ``s = ‖v_prev − v_ff‖`` (own speed relative to
    the common target motion): the vehicle can still brake to a stop before ``d_min``."""
    d = 2.0 * cfg.swarm.min_separation_m
    if prev_vel is None:
        return d
    r = prev_vel - v_ff
    return d + float(r @ r) / (2.0 * cfg.limits.max_accel_xy_m_s2)


def acquisition_rates(cam_pos_ned_m, cam_yaw_rad: float, gimbal_pitch_rad: float, target_ned_m,
                      gain_1_s: float, limits: LimitsConfig) -> tuple[float, float]:
    """Look-at P-controller ``(ψ̇, θ̇) = sat(k · (wrap(ψ* − ψ), θ* − θ))``.

    ``ψ* = atan2(dE, dN)``, ``θ* = atan2(−dD, ‖(dN, dE)‖)`` clipped to the gimbal range (as
    :func:`~swarm_ctl.geometry.frames.look_at_yaw_pitch`), ``d = target − camera``; rates saturated
    at the yaw / gimbal limits.
    """
    c = _arr("cam_pos_ned_m", cam_pos_ned_m, (3,))
    t = _arr("target_ned_m", target_ned_m, (3,))
    return _acquire(c, t, _num("cam_yaw_rad", cam_yaw_rad), _num("gimbal_pitch_rad", gimbal_pitch_rad),
                    _num("gain_1_s", gain_1_s), limits)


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


def approach_velocity(pos_ned_m: np.ndarray, target_ned_m: np.ndarray, desired_distance_m: float,
                      limits: LimitsConfig) -> np.ndarray:
    """Horizontal approach to the d_q ring while the target is not in view (``control.acquire_approach``)::

        ρ* = sqrt(max(d_q² − Δd², 0)),   ε = ‖Δ_NE‖ − ρ*,   Δ = p_q − p
        v = sign(ε) · min(sqrt(a_max |ε|), v_xy,max) · Δ_NE / ‖Δ_NE‖

    (the depth task's braking shape: half the acceleration limit brakes to rest at ρ*).  Zeros
    straight above the target (‖Δ_NE‖ < 1e-6 m).  No input checks (the controller's hot path).
    """
    dn, de = float(target_ned_m[0] - pos_ned_m[0]), float(target_ned_m[1] - pos_ned_m[1])
    dd = float(target_ned_m[2] - pos_ned_m[2])
    r = math.hypot(dn, de)
    if r < 1e-6:
        return np.zeros(3)
    eps = r - math.sqrt(max(desired_distance_m**2 - dd * dd, 0.0))
    v = math.copysign(min(math.sqrt(limits.max_accel_xy_m_s2 * abs(eps)), limits.max_speed_xy_m_s), eps)
    return np.array([v * dn / r, v * de / r, 0.0])


def ring_range_m(height_m: float, held_height_m: float, desired_distance_m: float) -> float:
    """Slant range that puts the camera on the final ring at its current height (``control.depth_reference
    = 'ring'``)::

        ρ* = sqrt(d_q² − h*²),   d* = sqrt(ρ*² + Δh²)

    ``height_m`` Δh and ``held_height_m`` h* are heights above the target (m).  At h* it is d_q; while
    climbing it is less, so the range correction flies to ρ* instead of past it.  ``d_q`` where the
    held height is not below d_q (no ring) or the camera is higher than the ring's own height.
    """
    if held_height_m >= desired_distance_m or abs(height_m) >= held_height_m:
        return desired_distance_m
    return math.sqrt(desired_distance_m**2 - held_height_m**2 + height_m * height_m)


def altitude_hold_velocity(pos_down_m: float, altitude_m: float, gain_1_s: float) -> float:
    """``v_D = k_h · (−h* − p_D)`` (m/s, NED down) towards altitude ``h*`` above the origin."""
    return gain_1_s * (-altitude_m - pos_down_m)


# --- the one high-level entry ---------------------------------------------------------------------
def compute_command(pos_ned_m, yaw_rad: float, gimbal_pitch_rad: float, feature_uv_px,
                    target_pos_ned_m, target_vel_ned_m_s, neighbours_ned_m, cfg: CoreConfig, *,
                    gimbal_yaw_rad: float = 0.0, prev_vel_ned_m_s=None,
                    vel_meas_ned_m_s=None, fixed_camera: bool | None = None) -> Command:
    """One control step for one vehicle (pure; used by the pure sim, the agent and the benchmark).

    Inputs: own ``pos_ned_m`` (3,), vehicle ``yaw_rad``, gimbal ``gimbal_pitch_rad`` (earth frame,
    < 0 looks down) and ``gimbal_yaw_rad`` (relative to the heading; 0 without a yaw axis);
    ``feature_uv_px`` (2,) the detection's pixel centre or ``None``; the target estimate
    ``target_pos_ned_m`` (3,) and ``target_vel_ned_m_s`` (3,) (``None`` if there is none);
    ``neighbours_ned_m`` (k, 3) positions of the neighbours within range (k may be 0; non-finite
    rows are dropped); ``prev_vel_ned_m_s`` (3,) the previous velocity command, to limit the
    acceleration over ``cfg.control.dt_s``; ``vel_meas_ned_m_s`` (3,) the vehicle's measured
    velocity, if its velocity loop lags (PX4).  The camera rates compensate the centring image motion
    of the difference between the translation they were solved for (``q̇[:3]`` before saturation)
    and the one the vehicle will fly (the saturated command, or ``vel_meas_ned_m_s``):
    ``ω_c = −(L_{1:2} J_ω)⁺_W L_{1:2} J_v Δv`` (rotation-only, skipped when that 2-row Jacobian is
    ill-conditioned, e.g. a yaw-only camera looking straight down).

    Feature used: the detection if finite (depth from the estimate's range along the detected ray);
    otherwise the projection of the estimate if it falls inside the image; otherwise look-at
    pointing (reason ``acquire`` / ``behind_camera``) with feed-forward, swarm term and altitude
    hold.  The result is saturated (:mod:`swarm_ctl.control.saturation`).

    ``fixed_camera`` (default: ``cfg.camera.mount == 'fixed'``): the camera is levelled at the fixed
    pitch ``gimbal_pitch_rad`` with yaw = heading; the robot Jacobian then has only
    ``[v_N, v_E, v_D, ψ̇]`` (no gimbal rates in the result), the vertical image error and the depth
    are regulated by translation, the altitude follows from the geometry (no altitude-hold task;
    while acquiring, the vehicle climbs/descends to ``d_q·sin(−θ)`` above the target).

    Raises :class:`GeometryError` for wrong shapes or a non-finite own state (caller bugs);
    non-finite *data* (detection, estimate, neighbour rows) is treated as missing.
    """
    p = _arr("pos_ned_m", pos_ned_m, (3,))
    yaw = _num("yaw_rad", yaw_rad)
    pitch = _num("gimbal_pitch_rad", gimbal_pitch_rad)
    gyaw = _num("gimbal_yaw_rad", gimbal_yaw_rad)
    ctl, lim, cc = cfg.control, cfg.limits, cfg.camera
    uv = _finite_or_none("feature_uv_px", feature_uv_px, (2,))
    tq = _finite_or_none("target_pos_ned_m", target_pos_ned_m, (3,))
    tv = _finite_or_none("target_vel_ned_m_s", target_vel_ned_m_s, (3,))
    nb = np.asarray(neighbours_ned_m if neighbours_ned_m is not None else (), dtype=float)
    if nb.size == 0:
        nb = np.zeros((0, 3))
    elif nb.ndim != 2 or nb.shape[1] != 3:
        raise GeometryError(f"neighbours_ned_m must have shape (k, 3), got {nb.shape}")
    elif not np.isfinite(nb).all():
        nb = nb[np.isfinite(nb).all(axis=1)]
    prev = None if prev_vel_ned_m_s is None else _arr("prev_vel_ned_m_s", prev_vel_ned_m_s, (3,))
    v_meas = None if vel_meas_ned_m_s is None else _arr("vel_meas_ned_m_s", vel_meas_ned_m_s, (3,))

    fixed = cfg.camera.mount == "fixed" if fixed_camera is None else bool(fixed_camera)
    if fixed:
        gyaw = 0.0
    n = n_dof(fixed_camera=fixed, gimbal_yaw=ctl.gimbal_yaw)
    u_s, sep = swarm_and_separation(p, nb, cfg.swarm, lim.max_speed_xy_m_s)

    p_lo, p_hi = math.radians(lim.gimbal_pitch_min_deg), math.radians(lim.gimbal_pitch_max_deg)

    def finish(q: np.ndarray, reason: str, e: np.ndarray, source: str,
               A12: np.ndarray | None = None, v_assumed: np.ndarray | None = None) -> Command:
        v, yr, pr, gr = saturate_unchecked(q[:3], float(q[3]), float(q[4]) if n >= 5 else 0.0,
                                           float(q[5]) if n == 6 else 0.0, lim, pitch, ctl.dt_s, prev)
        if A12 is not None:
            # the rates were solved for the translation v_assumed; the vehicle flies v (saturated) or v_meas
            dv = (v_meas if v_meas is not None else v) - (q[:3] if v_assumed is None else v_assumed)
            w = _lag_compensation(A12, dv, lim, n) if float(dv @ dv) > 1e-18 else None
            if w is not None:
                ymax, gmax = lim.max_yaw_rate_rad_s, lim.max_gimbal_rate_rad_s
                yr = min(max(yr + float(w[0]), -ymax), ymax)
                if n >= 5:
                    pr = min(max(pr + float(w[1]), -gmax), gmax, max((p_hi - pitch) / ctl.dt_s, 0.0))
                    pr = max(pr, min((p_lo - pitch) / ctl.dt_s, 0.0))
                if n == 6:
                    gr = min(max(gr + float(w[2]), -gmax), gmax)
        return Command(v, yr, pr, gr, reason, e, source)

    if tq is None:
        # no estimate: hover (keep separation)
        q = np.zeros(n)
        q[:3] = sep
        return finish(q, REASON_NO_ESTIMATE, np.zeros(3), "none")
    v_ff = tv if tv is not None else np.zeros(3)
    u_sp = spread_unchecked(p, tq, nb, cfg.swarm)

    def no_approach(v: np.ndarray) -> np.ndarray:
        # never towards a close neighbour, relative to the swarm's common motion (the feed-forward)
        return v_ff + remove_approach(v - v_ff, p, nb, _buffer_m(prev, v_ff, cfg),
                                      horizontal=cfg.swarm.horizontal_only)
    if fixed:
        # a fixed camera centres the target at range d_q only from d_q·sin(−θ) above it
        v_alt = ctl.altitude_gain * (float(tq[2]) + ctl.desired_distance_m * math.sin(pitch) - float(p[2]))
    else:
        v_alt = altitude_hold_velocity(float(p[2]), ctl.altitude_m, ctl.altitude_gain)

    cam_yaw = yaw + gyaw
    R_CN = _rot_ned_from_camera(cam_yaw, pitch).T
    d_n = tq - p
    p_cam = R_CN @ d_n
    rng = math.sqrt(float(d_n @ d_n))

    def pointing(reason: str) -> Command:
        yr, pr = _acquire(p, tq, cam_yaw, pitch, ctl.acquire_gain, lim)
        q = np.zeros(n)
        q[:3] = v_ff + u_s + sep + u_sp
        q[2] += v_alt
        if ctl.acquire_approach and reason != REASON_TOO_CLOSE:
            q[:3] += approach_velocity(p, tq, ctl.desired_distance_m, lim)
        if nb.shape[0]:
            q[:3] = no_approach(q[:3])
        q[3] = yr
        if n >= 5:
            q[4] = pr
        return finish(q, reason, np.zeros(3), "none")

    Xc, Yc, Zc = float(p_cam[0]), float(p_cam[1]), float(p_cam[2])
    if rng < MIN_CONTROL_DEPTH_M:
        return pointing(REASON_TOO_CLOSE)
    if uv is not None:
        x1 = (float(uv[0]) - cc.cu_px) / cc.fx_px
        x2 = (float(uv[1]) - cc.cv_px) / cc.fy_px
        x3 = math.sqrt(x1 * x1 + x2 * x2 + 1.0) / rng  # Z = range / ‖[x1, x2, 1]‖
        source = "detection"
    elif Zc < MIN_DEPTH_M:
        return pointing(REASON_BEHIND)
    else:
        x1, x2, x3 = Xc / Zc, Yc / Zc, 1.0 / Zc
        u_px, v_px = cc.cu_px + cc.fx_px * x1, cc.cv_px + cc.fy_px * x2
        if not (0.0 <= u_px <= cc.width_px and 0.0 <= v_px <= cc.height_px):
            return pointing(REASON_ACQUIRE)
        source = "estimate"
    if x3 > 1.0 / MIN_CONTROL_DEPTH_M:
        return pointing(REASON_TOO_CLOSE)
    reason = REASON_TRACK if source == "detection" else REASON_TRACK_ESTIMATE

    d_q = ctl.desired_distance_m
    alt_row = ctl.altitude_gain > 0 and not fixed  # a fixed camera's altitude follows from centring + depth
    d_ref = d_q
    if alt_row and ctl.depth_reference == "ring" and ctl.mode != "paper":
        d_ref = ring_range_m(float(d_n[2]), ctl.altitude_m + float(tq[2]), d_q)
    e = np.array([x1, x2, x3 - 1.0 / d_ref])
    L = _L(x1, x2, x3)
    J = _J(R_CN, pitch, n)
    if ctl.mode == "paper":
        # V_c = −λ L⁺ e + V_q + [R_CN u_s; 0];  q̇ = J⁺ V_c
        lam_c = centring_lambda(ctl, fixed)
        V = -(np.linalg.pinv(L) @ (np.array([lam_c, lam_c, depth_lambda(ctl, fixed)]) * e))
        V[:3] += R_CN @ (v_ff + u_s + u_sp)
        q = np.linalg.lstsq(J, V, rcond=None)[0]
        q[:3] += sep
        return finish(q, reason, e, source, (L @ J)[:2])

    # priority 1: centring (x1, x2); 2: depth x3 (+ altitude hold); 3: swarm term (null space)
    A = L @ J
    lam1 = adaptive_gain(max(abs(x1), abs(x2)), centring_lambda(ctl, fixed), ctl.lambda_zero,
                         ctl.lambda_slope)
    lam2 = adaptive_gain(abs(float(e[2])) * d_q, depth_lambda(ctl, fixed), ctl.lambda_zero, ctl.lambda_slope)
    decouple = alt_row and ctl.altitude_decoupled
    if alt_row:
        if decouple:  # a feasible climb: the depth level is not scaled down by the vertical limit
            v_alt = min(max(v_alt, -lim.max_speed_up_m_s), lim.max_speed_down_m_s)
        A2 = np.zeros((2, n))
        A2[0] = A[2]
        A2[1, 2] = 1.0
        b2 = np.array([-lam2 * e[2], v_alt - v_ff[2]])
    else:
        A2, b2 = A[2:3], np.array([-lam2 * e[2]])
    try:
        (q1, q2), P = task_priority([(A[:2], -lam1 * e[:2]), (A2, b2)],
                                    actuator_scale(lim, gimbal_yaw=ctl.gimbal_yaw, fixed_camera=fixed))
    except DegenerateGeometry:
        return pointing(REASON_RANK_LOSS)
    q_s = np.zeros(n)
    q_s[:3] = u_s
    q3 = P @ q_s
    # q̇ = q̇_ff + q̇_1 + β₂ q̇_2 + β₃ q̇_3 + q̇_sep, β scaled down (lower levels first) to respect the limits
    q = np.zeros(n)
    q[:3] = v_ff + sep
    q += q1
    # the bearing spread (tangential) in the null space of levels 1–2; the depth level leaves it room:
    # ‖depth's share‖ ≤ sqrt(v_max² − ‖q̇_sp,xy‖²) (the two are nearly orthogonal: radial vs tangential)
    r_depth = None
    q_sp = None
    if u_sp[0] != 0.0 or u_sp[1] != 0.0:
        y_sp = np.zeros(n)
        y_sp[:3] = u_sp
        q_sp = P @ y_sp
        vmax = lim.max_speed_xy_m_s
        r_depth = math.sqrt(max(vmax * vmax - float(q_sp[0] ** 2 + q_sp[1] ** 2), 0.0))
        r_depth = max(r_depth, math.hypot(float(q[0]), float(q[1])))
    # braking shaping: the depth correction's horizontal speed ≤ sqrt(2 · a_max/2 · |‖p_q/c‖ − d_q|)
    # (+ one step of acceleration), so the vehicle can stop at d_q under the acceleration limit
    # (half of it is left to the feed-forward)
    v2 = math.hypot(float(q2[0]), float(q2[1]))
    a_max = lim.max_accel_xy_m_s2
    a_brake = 0.5 * a_max if ctl.depth_brake_accel_m_s2 is None else ctl.depth_brake_accel_m_s2
    v_brake = math.sqrt(2.0 * a_brake * abs(rng - d_ref)) + a_max * ctl.dt_s
    if decouple:
        # the vertical (altitude row) whole, β₂ on the rest: q_D = (q̇_ff + q̇_1 + q̇_2)_D = v_alt
        q[2] += float(q2[2])
        q2 = q2.copy()
        q2[2] = 0.0
    beta_brake = 1.0 if v2 <= v_brake else v_brake / v2
    if q_sp is not None and ctl.depth_budget == "shared" and alt_row:
        # one common fraction s for both, then the depth, then the spread fill what is left
        d = beta_brake * q2
        s_common = _max_fraction(q, d + q_sp, lim)
        q += s_common * (d + q_sp)
        f = _max_fraction(q, (1.0 - s_common) * d, lim)
        q += f * (1.0 - s_common) * d
        beta2 = beta_brake * (s_common + f * (1.0 - s_common))
        q += _max_fraction(q, (1.0 - s_common) * q_sp, lim) * (1.0 - s_common) * q_sp
    else:
        # depth_first where the depth correction is horizontal (the altitude row holds v_D); a fixed
        # camera's depth moves along its line of sight and needs the vertical: the spread keeps its reserve
        r = None if ctl.depth_budget == "depth_first" and alt_row else r_depth
        beta2 = min(beta_brake, _max_fraction(q, q2, lim, r))
        q += beta2 * q2
        if q_sp is not None:
            q += _max_fraction(q, q_sp, lim) * q_sp
    if beta2 >= 1.0:
        q += _max_fraction(q, q3, lim) * q3
    v_assumed = q[:3].copy()
    if nb.shape[0]:
        q[:3] = no_approach(q[:3])
    return finish(q, reason, e, source, A[:2], v_assumed)
