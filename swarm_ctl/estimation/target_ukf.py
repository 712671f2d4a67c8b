"""Target estimator: an unscented Kalman filter (filterpy) on pixel detections from known-pose cameras.

State (NED, m, m/s and m/s²)::

    x = [n, e, d, v_n, v_e, v_d]                      motion_model 'cv' (6)
    x = [n, e, d, v_n, v_e, v_d, a_n, a_e, a_d]       motion_model 'ca' (9)

Process model 'cv' — constant velocity driven by continuous white acceleration of power spectral
density ``q = σ_a²`` per axis (``σ_a = EstimatorConfig.accel_noise_m_s2``)::

    x(t+Δt) = F x(t),   F = [[I, Δt·I], [0, I]]
    Q(Δt)   = q · [[Δt³/3 · I, Δt²/2 · I], [Δt²/2 · I, Δt · I]]

Process model 'ca' — constant acceleration driven by continuous white jerk, ``q = σ_j²``
(``σ_j = jerk_noise_m_s3``)::

    F = [[I, Δt·I, Δt²/2·I], [0, I, Δt·I], [0, 0, I]]
    Q = q · [[Δt⁵/20, Δt⁴/8, Δt³/6], [Δt⁴/8, Δt³/3, Δt²/2], [Δt³/6, Δt²/2, Δt]] ⊗ I

A car on a curving road changes its acceleration slowly: the CA model follows it without the CV
model's lag, and its velocity — an integral of the estimated acceleration — carries much less
detection noise (a figure-eight at 3.5–7.4 m/s, 3 cameras at 10 Hz: velocity jitter at
0.25–0.9 Hz ≈ 3× lower than CV with σ_a = 3, docs/EST.md).  What neighbours share stays
``[p, v]`` (FOLLOW_TARGET); a 9-state filter fuses it on its ``[p, v]`` block
(:func:`partial_covariance_intersection`).

Why constant velocity: a ground vehicle's acceleration is unknown and bounded; the CV model with
white-acceleration noise is the standard minimal model that still estimates the velocity the
controller feeds forward (the paper's ``V_q``), and its continuous-time Q stays consistent for the
variable Δt of a dropout.  Caveat: the paper's test target *accelerates* hard
(``v_q = [|t sin t|, |t cos t|, 0]``: speed = t, ‖a‖ up to ≈ t m/s²), which no CV tuning follows
well — with 2 px noise at 10 Hz and 100 m range the velocity error over t = 6…20 s is ≈ 4 m/s RMS
for any ``σ_a`` in 3…30 m/s² (small σ_a lags, large σ_a passes noise), while position stays < 1 m
RMS (docs/EST.md); expect the velocity feed-forward to be noisy/lagging there.  When the target
moves as the model assumes, the filter is consistent (NEES test in tests/unit/test_ukf.py).

Measurement — the detection's pixel centre in each camera ``k`` with known pose
(``c_k`` = camera position NED, ``R_NC,k`` from :func:`swarm_ctl.geometry.frames.rot_ned_from_camera`)::

    p_C = R_NCᵀ (p − c)                       (frames.ned_to_camera)
    z_k = [u, v] = π(p_C)                     (geometry.camera.PinholeCamera.project_many)
    R_k = σ_px² I₂

where ``p`` is the *detected* point ``p = [n, e, d] − [0, 0, h]``, ``h = detection_height_m`` above the
target's ground point (a detector reports a box's centre, ≈ half its height up; the ground prior
stays on the state's ``d``, so the state is the ground point a GPS on the target would report).

Several cameras in one update are stacked: ``z = [z_1, …, z_K, (d_ground)]``, ``R = blkdiag(R_k, σ_g²)``.
The optional ground prior is the pseudo-measurement ``d = ground_down_m`` with ``σ_g = ground_sigma_m``
(the target is on the ground plane); it gives a single camera its range.

Per-camera Mahalanobis gating uses the 2×2 diagonal block ``S_k`` of the joint innovation
covariance (which equals the single-camera innovation covariance because R is block diagonal)::

    d²_k = (z_k − ẑ_k)ᵀ S_k⁻¹ (z_k − ẑ_k)  >  gate_chi2   ->  rejected ("gated")

Bad *data* never raises: non-finite values, stale or future time stamps, detections outside the
image, predictions behind the camera (``behind_camera``; ``depth_uncertain`` when only part of the
sigma-point spread is behind it, i.e. the uncertainty is of the order of the range) and gated
outliers are rejected and listed with a reason in the :class:`UpdateResult`.  Caller bugs (wrong
shapes, time running backwards) raise :class:`~swarm_ctl.errors.EstimatorError`.

Decentralised fusion of neighbours' estimates: :func:`covariance_intersection`.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import partial

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter, unscented_transform
from scipy.linalg import eigh
from scipy.linalg.lapack import dposv, dpotrf
from scipy.optimize import minimize_scalar

from swarm_ctl.config import EstimatorConfig
from swarm_ctl.errors import DegenerateGeometry, EstimatorError
from swarm_ctl.geometry.camera import MIN_DEPTH_M, PinholeCamera
from swarm_ctl.geometry.frames import ned_to_camera

log = logging.getLogger(__name__)

DIM_X = 6      # [p, v]: the CV state and what neighbours share
DIM_X_CA = 9   # [p, v, a]

#: Rejection reasons (machine-readable tags in :class:`Rejection`).
REASON_NONFINITE = "nonfinite"
REASON_STALE = "stale"
REASON_FUTURE = "future"
REASON_OUTSIDE_IMAGE = "outside_image"
REASON_BEHIND_CAMERA = "behind_camera"
REASON_DEPTH_UNCERTAIN = "depth_uncertain"
REASON_GATED = "gated"
REASON_NOT_INITIALISED = "not_initialised"

#: Initial horizontal position sigma at most this fraction of the distance to the nearest camera.
INIT_SIGMA_RANGE_FRACTION = 0.25

#: Observations whose time stamps differ by less than this are processed as one stacked update.
_SAME_TIME_S = 1e-6

# Merwe scaled sigma points: α = 0.5 keeps the points near the mean (13 points spread ±1.22σ),
# β = 2 is optimal for Gaussians, κ = 0.
_ALPHA, _BETA, _KAPPA = 0.5, 2.0, 0.0


def _upper_cholesky(a: np.ndarray) -> np.ndarray:
    """Upper factor ``U`` with ``Uᵀ U = a`` (filterpy adds the *rows* of U), LAPACK ``dpotrf`` directly
    (5× cheaper than numpy's wrapper for 6×6).  A matrix that lost definiteness to round-off is
    repaired by clipping its eigenvalues at ``1e-12·tr(a)`` instead of failing."""
    U, info = dpotrf(a, lower=0, clean=1)
    if info == 0:
        return U
    w, V = np.linalg.eigh(0.5 * (a + a.T))
    floor = 1e-12 * max(float(np.trace(a)), 1e-300)
    log.warning("covariance not positive definite (min eigenvalue %.3g); clipped", float(w.min()))
    U, info = dpotrf((V * np.maximum(w, floor)) @ V.T, lower=0, clean=1)
    if info != 0:
        raise EstimatorError("covariance is not positive definite and could not be repaired")
    return U


class _VectorisedSigmaPoints(MerweScaledSigmaPoints):
    """filterpy's Merwe scaled sigma points, generated without the per-row Python loop.

    ``X_0 = x,  X_{1..n} = x + U_k,  X_{n+1..2n} = x − U_k``,  ``Uᵀ U = (n + λ) P``  (same order and
    weights as :class:`filterpy.kalman.MerweScaledSigmaPoints`).
    """

    def __init__(self, n: int, alpha: float, beta: float, kappa: float) -> None:
        super().__init__(n, alpha, beta, kappa, sqrt_method=_upper_cholesky)
        self._scale = alpha**2 * (n + kappa)  # n + λ

    def sigma_points(self, x, P):
        U = _upper_cholesky(self._scale * P)
        return np.concatenate([x[None, :], x + U, x - U])


@dataclass(frozen=True, slots=True, eq=False)
class CameraObservation:
    """One detection: pixel centre ``uv_px`` (2,) seen by a camera at ``cam_pos_ned_m`` (3,) with
    attitude ``R_NC`` (3, 3) (camera -> NED) at time ``t_s``; ``sigma_px`` overrides the configured
    pixel noise (1-σ, px).

    Shapes are checked here (:class:`EstimatorError`); non-finite *values* are accepted and later
    rejected by the filter with reason ``"nonfinite"``.
    """

    uv_px: np.ndarray
    cam_pos_ned_m: np.ndarray
    R_NC: np.ndarray
    t_s: float
    sigma_px: float | None = None
    _finite: bool = field(init=False, repr=False, default=False)

    def __post_init__(self) -> None:
        for name, shape in (("uv_px", (2,)), ("cam_pos_ned_m", (3,)), ("R_NC", (3, 3))):
            try:
                arr = np.array(getattr(self, name), dtype=float)  # a private copy: frozen means frozen
            except (TypeError, ValueError) as exc:
                raise EstimatorError(f"CameraObservation.{name} is not numeric: {exc}") from None
            if arr.shape != shape:
                raise EstimatorError(f"CameraObservation.{name} must have shape {shape}, got {arr.shape}")
            arr.flags.writeable = False
            object.__setattr__(self, name, arr)
        try:
            object.__setattr__(self, "t_s", float(self.t_s))
        except (TypeError, ValueError):
            raise EstimatorError(f"CameraObservation.t_s must be a number, got {self.t_s!r}") from None
        if self.sigma_px is not None:
            s = float(self.sigma_px)
            if not s > 0:  # also catches NaN
                raise EstimatorError(f"CameraObservation.sigma_px must be > 0, got {self.sigma_px!r}")
            object.__setattr__(self, "sigma_px", s)

        # a sum of floats is finite iff every term is (inf − inf = nan); huge values count as non-finite
        total = float(self.uv_px.sum() + self.cam_pos_ned_m.sum() + self.R_NC.sum()) + self.t_s
        object.__setattr__(self, "_finite", math.isfinite(total))

    def finite(self) -> bool:
        """True if every value (pixels, pose, time) is finite."""
        return self._finite


@dataclass(frozen=True, slots=True)
class Rejection:
    """Observation ``index`` (position in the sequence given to :meth:`TargetUKF.update`) was not used."""

    index: int
    reason: str
    detail: str = ""


@dataclass(frozen=True, slots=True)
class UpdateResult:
    """Outcome of :meth:`TargetUKF.update`.

    ``accepted``: indices used; ``rejected``: the others, with reasons; ``mahalanobis2``: the gate
    statistic d² per index where it was computed (accepted and gated observations);
    ``initialised_now``: the filter was initialised from these observations (they were consumed
    by the initialisation, not applied as a measurement update); ``ground_prior``: the ground
    pseudo-measurement was applied.
    """

    t_s: float
    accepted: tuple[int, ...] = ()
    rejected: tuple[Rejection, ...] = ()
    mahalanobis2: dict[int, float] = field(default_factory=dict)
    initialised_now: bool = False
    ground_prior: bool = False

    @property
    def reasons(self) -> dict[int, str]:
        """``{index: reason}`` of the rejected observations."""
        return {r.index: r.reason for r in self.rejected}


@dataclass(frozen=True, slots=True, eq=False)
class TargetEstimate:
    """Snapshot of the estimate at ``t_s``: ``mean`` (6,) = [p_ned_m, v_ned_m_s] or (9,) with the
    acceleration, ``cov`` (n, n)."""

    t_s: float
    mean: np.ndarray
    cov: np.ndarray

    @property
    def pos_ned_m(self) -> np.ndarray:
        return self.mean[:3]

    @property
    def vel_ned_m_s(self) -> np.ndarray:
        return self.mean[3:6]


# --- pure model functions -------------------------------------------------------------------------
def cv_transition(dt_s: float) -> np.ndarray:
    """``F(Δt) = [[I, Δt I], [0, I]]`` (6, 6)."""
    F = np.eye(DIM_X)
    F[0, 3] = F[1, 4] = F[2, 5] = dt_s
    return F


def _kron_i3(block: list[list[float]]) -> np.ndarray:
    """``B ⊗ I₃`` (9, 9) of a 3 × 3 ``block``: three strided writes (``np.kron`` costs ≈ 10× more,
    and CA prediction builds two of these per predict)."""
    b = np.asarray(block, float)
    out = np.zeros((9, 9))
    for k in range(3):
        out[k::3, k::3] = b
    return out


def ca_transition(dt_s: float) -> np.ndarray:
    """``F(Δt) = [[I, Δt I, Δt²/2 I], [0, I, Δt I], [0, 0, I]]`` (9, 9)."""
    return _kron_i3([[1.0, dt_s, 0.5 * dt_s**2], [0.0, 1.0, dt_s], [0.0, 0.0, 1.0]])


def ca_process_noise(dt_s: float, jerk_noise_m_s3: float) -> np.ndarray:
    """``Q = σ_j² [[Δt⁵/20, Δt⁴/8, Δt³/6], [Δt⁴/8, Δt³/3, Δt²/2], [Δt³/6, Δt²/2, Δt]] ⊗ I`` (9, 9),
    continuous white jerk."""
    t, q = dt_s, jerk_noise_m_s3**2
    return _kron_i3([[q * t**5 / 20, q * t**4 / 8, q * t**3 / 6], [q * t**4 / 8, q * t**3 / 3, q * t**2 / 2],
                     [q * t**3 / 6, q * t**2 / 2, q * t]])


_Q_PP = np.kron(np.array([[1.0, 0.0], [0.0, 0.0]]), np.eye(3))
_Q_PV = np.kron(np.array([[0.0, 1.0], [1.0, 0.0]]), np.eye(3))
_Q_VV = np.kron(np.array([[0.0, 0.0], [0.0, 1.0]]), np.eye(3))


def cv_process_noise(dt_s: float, accel_noise_m_s2: float) -> np.ndarray:
    """``Q = σ_a² [[Δt³/3 I, Δt²/2 I], [Δt²/2 I, Δt I]]`` (6, 6), continuous white acceleration."""
    q = accel_noise_m_s2**2
    return (q * dt_s**3 / 3.0) * _Q_PP + (q * dt_s**2 / 2.0) * _Q_PV + (q * dt_s) * _Q_VV


def _linear_predict(mean, cov, dt_s: float, transition, process_noise) -> tuple[np.ndarray, np.ndarray]:
    """``(F x, F P Fᵀ + Q)`` with ``F = transition(Δt)``, ``Q = process_noise(Δt)`` (n from F)."""
    if not (math.isfinite(dt_s) and dt_s >= 0):
        raise EstimatorError(f"dt_s must be finite and >= 0, got {dt_s!r}")
    F = transition(dt_s)
    x = _check_vec("mean", mean, F.shape[0])
    P = _check_cov("cov", cov, F.shape[0])
    return F @ x, F @ P @ F.T + process_noise(dt_s)


def cv_predict(mean, cov, dt_s: float, accel_noise_m_s2: float) -> tuple[np.ndarray, np.ndarray]:
    """Linear CV prediction ``(F x, F P Fᵀ + Q)`` — e.g. to bring a neighbour's shared estimate to
    the local time before :func:`covariance_intersection`."""
    return _linear_predict(mean, cov, dt_s, cv_transition,
                           partial(cv_process_noise, accel_noise_m_s2=accel_noise_m_s2))


def kinematic_model(n: int, cfg: EstimatorConfig):
    """``(transition(Δt), process_noise(Δt))`` of an n-state estimate: 6 = [p, v] with the CV model
    (σ_a = ``accel_noise_m_s2``), 9 = [p, v, a] with the CA model (σ_j = ``jerk_noise_m_s3``)."""
    if n == DIM_X_CA:
        return ca_transition, partial(ca_process_noise, jerk_noise_m_s3=cfg.jerk_noise_m_s3)
    if n == DIM_X:
        return cv_transition, partial(cv_process_noise, accel_noise_m_s2=cfg.accel_noise_m_s2)
    raise EstimatorError(f"a kinematic estimate has 6 or 9 states, got {n}")


def kinematic_predict(mean, cov, dt_s: float, cfg: EstimatorConfig) -> tuple[np.ndarray, np.ndarray]:
    """Linear prediction ``(F x, F P Fᵀ + Q)`` of a [p, v] (6) estimate with the CV model
    (:func:`cv_predict`) or of a [p, v, a] (9) one with the CA model (:func:`kinematic_model`)."""
    return _linear_predict(mean, cov, dt_s, *kinematic_model(int(np.size(mean)), cfg))


def observation_ray_ned(obs: CameraObservation, camera: PinholeCamera) -> np.ndarray:
    """Unit ray direction in NED through the detection: ``R_NC [x1, x2, 1] / ‖·‖``."""
    d = obs.R_NC @ np.append(camera.normalized(obs.uv_px), 1.0)
    return d / np.linalg.norm(d)


def ray_observation(origin_ned_m, point_ned_m, t_s: float, camera: PinholeCamera) -> CameraObservation:
    """A detection ray (another camera's, shared over the bus) as an observation of a virtual camera
    at ``origin_ned_m`` looking along it, the target at its principal point::

        z_C = (p − o)/‖p − o‖,   y_C = unit(e_D − (e_D·z_C) z_C) (north if z_C ∥ e_D),   x_C = y_C × z_C
        R_NC = [x_C y_C z_C],   uv = (c_u, c_v)

    The virtual camera has ``camera``'s intrinsics, so its pixel noise is the sender's angular noise
    (the senders' cameras are configured alike). ``origin`` and ``point`` at least 1e-6 m apart.
    """
    o = np.asarray(origin_ned_m, float)
    # scalar arithmetic: one observation per neighbour ray and tick (np.cross / norm cost ≈ 10× more)
    zn, ze, zd = (float(a) for a in np.asarray(point_ned_m, float) - o)
    n = math.sqrt(zn * zn + ze * ze + zd * zd)
    if not n > 1e-6:
        raise EstimatorError(f"ray_observation: origin and point coincide ({n:.3g} m apart)")
    zn, ze, zd = zn / n, ze / n, zd / n
    yn, ye, yd = -zd * zn, -zd * ze, 1.0 - zd * zd
    ny = math.sqrt(yn * yn + ye * ye + yd * yd)
    yn, ye, yd = (yn / ny, ye / ny, yd / ny) if ny > 1e-9 else (1.0, 0.0, 0.0)
    xn, xe, xd = ye * zd - yd * ze, yd * zn - yn * zd, yn * ze - ye * zn  # x = y × z
    R_NC = np.array([[xn, yn, zn], [xe, ye, ze], [xd, yd, zd]])
    return CameraObservation(np.array([camera.cu_px, camera.cv_px]), o, R_NC, float(t_s))


def ground_point_pixel(uv_px, target_pos_ned_m, cam_pos_ned_m, R_NC, camera: PinholeCamera,
                       detection_height_m: float) -> np.ndarray:
    """The detection moved from the detected point to the target's ground point, by the estimate's geometry::

        uv_g = uv + π(R_NCᵀ (p̂ − c)) − π(R_NCᵀ (p̂ − [0, 0, h] − c))

    (``p̂`` = estimated ground point, ``h`` = ``detection_height_m``). Returns ``uv_px`` unchanged
    when ``h = 0`` or either projection is behind the camera.
    """
    uv = np.asarray(uv_px, float)
    if detection_height_m <= 0.0:
        return uv
    p = np.asarray(target_pos_ned_m, float)
    pts = np.stack([p, p - np.array([0.0, 0.0, detection_height_m])])
    proj, valid = camera.project_many(ned_to_camera(pts, np.asarray(cam_pos_ned_m, float), R_NC))
    if not valid.all():
        return uv
    return uv + proj[0] - proj[1]


def _check_vec(name: str, value, n: int) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (n,):
        raise EstimatorError(f"{name} must have shape ({n},), got {arr.shape}")
    if not np.isfinite(arr).all():
        raise EstimatorError(f"{name} must be finite, got {arr!r}")
    return arr


def _check_cov(name: str, value, n: int) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (n, n):
        raise EstimatorError(f"{name} must have shape ({n}, {n}), got {arr.shape}")
    if not np.isfinite(arr).all():
        raise EstimatorError(f"{name} must be finite")
    if np.abs(arr - arr.T).max() > 1e-9 + 1e-6 * np.abs(arr).max():
        raise EstimatorError(f"{name} must be symmetric")
    if dpotrf(arr, lower=0, clean=0)[1] != 0:
        raise EstimatorError(f"{name} must be positive definite")
    return arr


def covariance_intersection(mean_a, cov_a, mean_b, cov_b) -> tuple[np.ndarray, np.ndarray, float]:
    """Fuse two Gaussian estimates of the same state whose cross-correlation is unknown.

    Covariance intersection (Julier & Uhlmann 1997)::

        P⁻¹ = ω P_a⁻¹ + (1 − ω) P_b⁻¹
        x   = P (ω P_a⁻¹ x_a + (1 − ω) P_b⁻¹ x_b),      ω = argmin_{ω∈[0,1]} tr P(ω)

    Why it is safe: for *any* cross-covariance P_ab consistent with P_a and P_b, the CI result is
    consistent (P ⪰ the true error covariance), because the ellipsoid of P contains the
    intersection of the ellipsoids of P_a and P_b.  A plain Kalman/information sum assumes the two
    errors are independent; neighbours that exchange estimates repeatedly share the same detections
    (data incest), so that sum would double-count information and become over-confident.  CI never
    returns a covariance smaller than the better input's along every direction.

    Shapes: means (n,), covariances (n, n) symmetric positive definite. Returns ``(x, P, ω)``.
    """
    xa = np.asarray(mean_a, dtype=float)
    n = xa.shape[0] if xa.ndim == 1 else -1
    if n < 1:
        raise EstimatorError(f"mean_a must be a vector, got shape {xa.shape}")
    xa = _check_vec("mean_a", xa, n)
    xb = _check_vec("mean_b", mean_b, n)
    Pa = _check_cov("cov_a", cov_a, n)
    Pb = _check_cov("cov_b", cov_b, n)
    Ia = np.linalg.inv(Pa)
    Ib = np.linalg.inv(Pb)
    # Simultaneous diagonalisation (generalised eigenproblem P_a⁻¹ v = λ P_b⁻¹ v, Vᵀ P_b⁻¹ V = I) makes
    # tr P(ω) = Σ_i ‖v_i‖² / (ω λ_i + 1 − ω) a cheap scalar function for the 1-D search.
    lam, V = eigh(Ia, Ib)
    col2 = (V * V).sum(axis=0)

    def trace_of(w: float) -> float:
        # tr P(ω),  P(ω) = (ω P_a⁻¹ + (1 − ω) P_b⁻¹)⁻¹
        return float((col2 / (w * lam + (1.0 - w))).sum())

    res = minimize_scalar(trace_of, bounds=(0.0, 1.0), method="bounded", options={"xatol": 1e-6})
    w = float(res.x)
    # the end points are exact choices (one estimate dominates): prefer them if they are no worse
    for end in (0.0, 1.0):
        if trace_of(end) <= trace_of(w):
            w = end
    info = w * Ia + (1.0 - w) * Ib
    P = np.linalg.inv(info)
    P = 0.5 * (P + P.T)
    x = P @ (w * Ia @ xa + (1.0 - w) * Ib @ xb)
    return x, P, w


def partial_covariance_intersection(mean_a, cov_a, mean_b, cov_b) -> tuple[np.ndarray, np.ndarray, float]:
    """Fuse an estimate ``b`` (m,) of the first m components of a state ``a`` (n,) — a neighbour's
    [p, v] share into a [p, v, a] filter: covariance intersection on the shared block, the rest
    carried by its regression on that block (b says nothing about it)::

        (x₁', P₁₁', ω) = CI(x_a,1, P_a,11; x_b, P_b)                   (covariance_intersection)
        G = P_a,21 P_a,11⁻¹
        x₂' = x_a,2 + G (x₁' − x_a,1)
        P₂₁' = G P₁₁',   P₂₂' = P_a,22 − G P_a,12 + G P₁₁' Gᵀ

    Defined for every ω ∈ [0, 1] (ω = 0: b replaces the block). Returns ``(x, P, ω)``."""
    xa = np.asarray(mean_a, dtype=float)
    xb = np.asarray(mean_b, dtype=float)
    if xa.ndim != 1 or xb.ndim != 1 or not 1 <= xb.shape[0] <= xa.shape[0]:
        raise EstimatorError(f"mean_b must be a vector no longer than mean_a, got {xb.shape} and {xa.shape}")
    n, m = xa.shape[0], xb.shape[0]
    xa = _check_vec("mean_a", xa, n)
    Pa = _check_cov("cov_a", cov_a, n)
    x1, P11, w = covariance_intersection(xa[:m], Pa[:m, :m], xb, cov_b)
    G = np.linalg.solve(Pa[:m, :m], Pa[:m, m:]).T
    x = np.concatenate([x1, xa[m:] + G @ (x1 - xa[:m])])
    P = np.empty((n, n))
    P[:m, :m] = P11
    P[m:, :m] = G @ P11
    P[:m, m:] = P[m:, :m].T
    P[m:, m:] = Pa[m:, m:] - G @ Pa[:m, m:] + G @ P11 @ G.T
    return x, 0.5 * (P + P.T), w


class _VectorisedUKF(UnscentedKalmanFilter):
    """filterpy's UKF with the process sigma points propagated in one matrix product (a linear
    kinematic model: ``transition`` = :func:`cv_transition` or :func:`ca_transition`)."""

    transition = staticmethod(cv_transition)  # TargetUKF sets its model's

    def compute_process_sigmas(self, dt, fx=None, **fx_args):  # filterpy signature; fx is linear
        sigmas = self.points_fn.sigma_points(self.x, self.P)
        # X_f = X Fᵀ (each row is a sigma point)
        self.sigmas_f = sigmas @ self.transition(dt).T


def _fx_unused(x: np.ndarray, dt: float) -> np.ndarray:  # _VectorisedUKF propagates the sigma points
    raise AssertionError("unused")


def _hx_unused(x: np.ndarray) -> np.ndarray:  # the update is done in TargetUKF._update_group
    return x[:2]


class TargetUKF:
    """UKF of a ground target's NED position and velocity from pixel detections (see module doc).

    Typical use (one vehicle, 10 Hz)::

        ukf = TargetUKF(cfg.estimator, cfg.camera.model())
        ukf.initialise(pos_ned_m, vel_ned_m_s, t_s)             # or let update() initialise
        res = ukf.update([CameraObservation(uv, cam_pos, R_NC, t_s)], t_s)
        ukf.predict(t_next_s)                                     # dropout: predict only
        ukf.pos_ned_m, ukf.vel_ned_m_s, ukf.P, ukf.pos_sigma_m

    If :meth:`update` is called before initialisation it initialises from the finite observations
    (ray/ground-plane intersection for one, least-squares triangulation for several) and marks the
    result ``initialised_now``; it does the same when every detection has been gated for
    ``reinit_after_gated`` updates in a row (the estimate lost the target).
    """

    def __init__(self, cfg: EstimatorConfig, camera: PinholeCamera, reinit_after_gated: int = 10) -> None:
        """``reinit_after_gated``: after this many consecutive updates in which every screened
        detection was gated, the estimate is taken to have lost the target and is re-initialised
        from the detections (0 disables)."""
        if not isinstance(cfg, EstimatorConfig):
            raise EstimatorError(f"cfg must be an EstimatorConfig, got {type(cfg).__name__}")
        if not isinstance(camera, PinholeCamera):
            raise EstimatorError(f"camera must be a PinholeCamera, got {type(camera).__name__}")
        self.cfg = cfg
        self.camera = camera
        self._det_offset_ned = np.array([0.0, 0.0, -float(cfg.detection_height_m)])  # detected − ground point
        #: state dimension: 6 = [p, v] ('cv'), 9 = [p, v, a] ('ca')
        self.dim_x = DIM_X_CA if cfg.motion_model == "ca" else DIM_X
        points = _VectorisedSigmaPoints(self.dim_x, _ALPHA, _BETA, _KAPPA)
        self._ukf = _VectorisedUKF(dim_x=self.dim_x, dim_z=2, dt=0.1, hx=_hx_unused, fx=_fx_unused,
                                   points=points, sqrt_fn=_upper_cholesky)
        self._ukf.transition, self._process_noise = kinematic_model(self.dim_x, cfg)
        self._wm = points.Wm
        self._wc = points.Wc
        self._t_s = 0.0
        self._initialised = False
        self._sigmas_fresh = False
        if int(reinit_after_gated) < 0:
            raise EstimatorError(f"reinit_after_gated must be >= 0, got {reinit_after_gated!r}")
        self._reinit_after_gated = int(reinit_after_gated)
        self._gated_streak = 0

    # --- state access -------------------------------------------------------------------------
    @property
    def initialised(self) -> bool:
        return self._initialised

    @property
    def t_s(self) -> float:
        """Time of the current estimate (s)."""
        return self._t_s

    @property
    def x(self) -> np.ndarray:
        """State (dim_x,) = [n, e, d, v_n, v_e, v_d(, a_n, a_e, a_d)] (copy)."""
        return self._ukf.x.copy()

    @property
    def pos_ned_m(self) -> np.ndarray:
        return self._ukf.x[:3].copy()

    @property
    def vel_ned_m_s(self) -> np.ndarray:
        return self._ukf.x[3:6].copy()

    @property
    def accel_ned_m_s2(self) -> np.ndarray:
        """Estimated acceleration (3,); zeros for the CV model."""
        return self._ukf.x[6:9].copy() if self.dim_x == DIM_X_CA else np.zeros(3)

    @property
    def P(self) -> np.ndarray:
        """State covariance (dim_x, dim_x) (copy)."""
        return self._ukf.P.copy()

    @property
    def P_pv(self) -> np.ndarray:
        """Covariance of [p, v] (6, 6) (copy) — what is shared with neighbours."""
        return self._ukf.P[:DIM_X, :DIM_X].copy()

    @property
    def pos_sigma_m(self) -> np.ndarray:
        """1-σ of north, east, down (3,)."""
        return np.sqrt(np.diag(self._ukf.P)[:3])

    @property
    def vel_sigma_m_s(self) -> np.ndarray:
        return np.sqrt(np.diag(self._ukf.P)[3:6])

    @property
    def trace_pos_m2(self) -> float:
        return float(np.trace(self._ukf.P[:3, :3]))

    @property
    def trace_P(self) -> float:
        """Trace of the [p, v] covariance (the same quantity for both motion models)."""
        return float(np.trace(self._ukf.P[:DIM_X, :DIM_X]))

    def estimate(self) -> TargetEstimate:
        """Snapshot (mean, covariance, time) — what a vehicle shares with its neighbours."""
        return TargetEstimate(self._t_s, self._ukf.x.copy(), self._ukf.P.copy())

    # --- initialisation -----------------------------------------------------------------------
    def initialise(self, pos_ned_m, vel_ned_m_s, t_s: float, pos_sigma_m=None, vel_sigma_m_s=None) -> None:
        """Start from a prior: mean (p, v), diagonal covariance from the sigmas (scalars or (3,);
        defaults ``init_pos_sigma_m`` / ``init_vel_sigma_m_s``)."""
        p = _check_vec("pos_ned_m", pos_ned_m, 3)
        v = _check_vec("vel_ned_m_s", vel_ned_m_s, 3)
        cfg = self.cfg
        ps = self._sigma3("pos_sigma_m", cfg.init_pos_sigma_m if pos_sigma_m is None else pos_sigma_m)
        vs = self._sigma3("vel_sigma_m_s", cfg.init_vel_sigma_m_s if vel_sigma_m_s is None else vel_sigma_m_s)
        if not math.isfinite(float(t_s)):
            raise EstimatorError(f"t_s must be finite, got {t_s!r}")
        self.set_state(np.concatenate([p, v]), np.diag(np.concatenate([ps, vs]) ** 2), t_s)

    def set_state(self, mean, cov, t_s: float) -> None:
        """Overwrite the estimate (e.g. with a fused one); marks the filter initialised.  A [p, v]
        (6) state given to the CA filter starts at zero acceleration, σ = ``init_accel_sigma_m_s2``."""
        self._gated_streak = 0
        n = self.dim_x
        if n == DIM_X_CA and np.shape(mean) == (DIM_X,):
            x = np.zeros(n)
            x[:DIM_X] = _check_vec("mean", mean, DIM_X)
            P = np.eye(n) * self.cfg.init_accel_sigma_m_s2**2
            P[:DIM_X, :DIM_X] = _check_cov("cov", cov, DIM_X)
            self._ukf.x, self._ukf.P = x, P
        else:
            self._ukf.x = _check_vec("mean", mean, n).copy()
            self._ukf.P = _check_cov("cov", cov, n).copy()
        self._t_s = float(t_s)
        self._initialised = True
        self._sigmas_fresh = False

    @staticmethod
    def _sigma3(name: str, value) -> np.ndarray:
        arr = np.broadcast_to(np.asarray(value, dtype=float), (3,)).copy() if np.ndim(value) == 0 else \
            np.asarray(value, dtype=float)
        if arr.shape != (3,) or not np.isfinite(arr).all() or np.any(arr <= 0):
            raise EstimatorError(f"{name} must be a positive finite scalar or (3,), got {value!r}")
        return arr

    def initialise_from_observation(self, obs: CameraObservation | Sequence[CameraObservation]) -> None:
        """Initialise from detections: one -> intersection of its ray with the plane of the detected
        point ``d = ground_down_m − detection_height_m``; several -> least-squares intersection of their rays
        (``p = (Σ A_k)⁻¹ Σ A_k c_k``, ``A_k = I − r_k r_kᵀ``), falling back to the ground plane when
        the rays are nearly parallel.  Velocity starts at 0 with ``init_vel_sigma_m_s``.

        Raises :class:`DegenerateGeometry` (``reason``: ``nonfinite``, ``ray_misses_ground``,
        ``behind_camera``) when no position can be formed.
        """
        seq = [obs] if isinstance(obs, CameraObservation) else list(obs)
        if not seq or not all(isinstance(o, CameraObservation) for o in seq):
            raise EstimatorError("initialise_from_observation needs CameraObservation(s)")
        if not all(o.finite() for o in seq):
            raise DegenerateGeometry(REASON_NONFINITE, "observation has non-finite values")
        t_s = max(o.t_s for o in seq)
        rays = [observation_ray_ned(o, self.camera) for o in seq]
        sig_p = self.cfg.init_pos_sigma_m
        p = None
        sigmas = np.array([sig_p, sig_p, sig_p])
        if len(seq) >= 2:
            A = np.zeros((3, 3))
            b = np.zeros(3)
            for o, r in zip(seq, rays, strict=True):
                Ak = np.eye(3) - np.outer(r, r)
                A += Ak
                b += Ak @ o.cam_pos_ned_m
            if np.linalg.eigvalsh(A)[0] > 1e-3 * len(seq):
                p = np.linalg.solve(A, b) - self._det_offset_ned
                depths = [float((p + self._det_offset_ned - o.cam_pos_ned_m) @ r)
                          for o, r in zip(seq, rays, strict=True)]
                if min(depths) < MIN_DEPTH_M:
                    p = None
        if p is None:
            o, r = seq[0], rays[0]
            # c + s r with c_d + s r_d = ground_down_m
            if abs(r[2]) < 1e-9:
                raise DegenerateGeometry("ray_misses_ground", "detection ray is horizontal")
            s = (self.cfg.ground_down_m + self._det_offset_ned[2] - o.cam_pos_ned_m[2]) / r[2]
            if s < MIN_DEPTH_M:
                raise DegenerateGeometry("ray_misses_ground", "detection ray points away from the ground")
            p = o.cam_pos_ned_m + s * r - self._det_offset_ned
            sigmas[2] = self.cfg.ground_sigma_m
        # a close target: an init spread of init_pos_sigma_m would put sigma points behind the camera
        # (every later detection then 'depth_uncertain' and the filter never updates): cap the
        # horizontal sigma at INIT_SIGMA_RANGE_FRACTION of the nearest camera's distance
        dist = min(float(np.linalg.norm(p + self._det_offset_ned - o.cam_pos_ned_m)) for o in seq)
        sigmas[:2] = np.minimum(sigmas[:2], max(INIT_SIGMA_RANGE_FRACTION * dist, 0.5))
        vs = self.cfg.init_vel_sigma_m_s
        self.set_state(np.concatenate([p, np.zeros(3)]),
                       np.diag(np.concatenate([sigmas, [vs, vs, vs]]) ** 2), t_s)
        log.debug("initialised target estimate at %s from %d observation(s)", p, len(seq))

    # --- predict ------------------------------------------------------------------------------
    def predict(self, t_s: float) -> None:
        """Propagate to absolute time ``t_s`` (≥ current time; equal -> no-op) with the motion model."""
        self._require_initialised("predict")
        t_s = float(t_s)
        if not math.isfinite(t_s):
            raise EstimatorError(f"t_s must be finite, got {t_s!r}")
        dt = t_s - self._t_s
        if dt < -_SAME_TIME_S:
            raise EstimatorError(f"time went backwards: predict to {t_s} s, estimate at {self._t_s} s")
        if dt <= 0.0:
            return
        self._ukf.Q = self._process_noise(dt)
        self._ukf.predict(dt=dt)
        self._t_s = t_s
        self._sigmas_fresh = True  # filterpy left the sigma points of the prior in sigmas_f

    def _require_initialised(self, what: str) -> None:
        if not self._initialised:
            raise EstimatorError(f"{what}() before the filter was initialised")

    # --- update -------------------------------------------------------------------------------
    def update(self, observations: Sequence[CameraObservation], t_s: float) -> UpdateResult:
        """Predict to ``t_s`` and apply the valid detections; returns what was used and why not.

        Observations are screened (non-finite -> ``nonfinite``; ``t_s − obs.t_s > stale_after_s`` ->
        ``stale``; ``obs.t_s > t_s`` -> ``future``; pixel outside the image -> ``outside_image``),
        grouped by time stamp and applied in time order (a group older than the current estimate is
        applied at the estimate's time), each group as one stacked measurement plus the ground
        prior; inside a group, cameras whose prediction is behind them (``behind_camera``,
        ``depth_uncertain``) or whose d² exceeds ``gate_chi2`` (``gated``) are dropped.  An empty
        sequence is a prediction plus (if enabled) the ground prior.
        """
        if isinstance(observations, CameraObservation):
            raise EstimatorError("update() takes a sequence of CameraObservation, not a single one")
        obs_list = list(observations)
        for i, o in enumerate(obs_list):
            if not isinstance(o, CameraObservation):
                raise EstimatorError(f"observations[{i}] is {type(o).__name__}, not CameraObservation")
        t_s = float(t_s)
        if not math.isfinite(t_s):
            raise EstimatorError(f"t_s must be finite, got {t_s!r}")
        if self._initialised and t_s < self._t_s - _SAME_TIME_S:
            raise EstimatorError(f"time went backwards: update at {t_s} s, estimate at {self._t_s} s")

        rejected: list[Rejection] = []
        good: list[int] = []
        w_px, h_px = self.camera.width_px, self.camera.height_px
        for i, o in enumerate(obs_list):
            if not o.finite():
                rejected.append(Rejection(i, REASON_NONFINITE))
            elif t_s - o.t_s > self.cfg.stale_after_s:
                rejected.append(Rejection(i, REASON_STALE, f"{t_s - o.t_s:.3f} s old"))
            elif o.t_s > t_s + _SAME_TIME_S:
                rejected.append(Rejection(i, REASON_FUTURE, f"{o.t_s - t_s:.3f} s ahead"))
            elif not (0.0 <= o.uv_px[0] <= w_px and 0.0 <= o.uv_px[1] <= h_px):
                rejected.append(Rejection(i, REASON_OUTSIDE_IMAGE))
            else:
                good.append(i)

        if not self._initialised:
            return self._auto_initialise(obs_list, good, rejected, t_s)

        accepted: list[int] = []
        d2: dict[int, float] = {}
        used_ground = False
        # group by time stamp, oldest first
        good.sort(key=lambda i: obs_list[i].t_s)
        k = 0
        while k < len(good):
            t_group = obs_list[good[k]].t_s
            group = [good[k]]
            k += 1
            while k < len(good) and obs_list[good[k]].t_s - t_group < _SAME_TIME_S:
                group.append(good[k])
                k += 1
            self.predict(max(t_group, self._t_s))
            acc, rej, dd = self._update_group([obs_list[i] for i in group], group)
            accepted += acc
            rejected += rej
            d2.update(dd)
            used_ground |= self.cfg.ground_prior
        self.predict(t_s)
        if not good and self.cfg.ground_prior:
            self._update_group([], [])
            used_ground = True
        rejected.sort(key=lambda r: r.index)
        # detections that disagree with the estimate, or whose predicted uncertainty straddles the
        # camera (it grows while nothing is accepted): both count towards the re-initialisation
        gated = [r.index for r in rejected if r.reason in (REASON_GATED, REASON_DEPTH_UNCERTAIN)]
        if accepted:
            self._gated_streak = 0
        elif gated:
            self._gated_streak += 1
            if self._reinit_after_gated and self._gated_streak >= self._reinit_after_gated:
                result = self._reinitialise(obs_list, gated, rejected, d2, t_s)
                if result is not None:
                    return result
        return UpdateResult(t_s, tuple(sorted(accepted)), tuple(rejected), d2, False, used_ground)

    def _reinitialise(self, obs_list, gated, rejected, d2, t_s) -> UpdateResult | None:
        """The detections have disagreed with the estimate for ``reinit_after_gated`` updates in a
        row: restart from them (None if they cannot give a position)."""
        usable = [obs_list[i] for i in gated]
        if not (self.cfg.ground_prior or len(usable) >= 2):
            return None
        streak = self._gated_streak
        try:
            self.initialise_from_observation(usable)  # resets the streak
        except DegenerateGeometry:
            return None
        self.predict(t_s)
        log.warning("target estimate re-initialised after %d consecutive gated updates", streak)
        rest = tuple(r for r in rejected if r.reason not in (REASON_GATED, REASON_DEPTH_UNCERTAIN))
        return UpdateResult(t_s, tuple(sorted(gated)), rest, d2, True, False)

    def _auto_initialise(self, obs_list, good, rejected, t_s) -> UpdateResult:
        usable = [obs_list[i] for i in good]
        if usable and (self.cfg.ground_prior or len(usable) >= 2):
            try:
                self.initialise_from_observation(usable)
            except DegenerateGeometry as exc:
                rejected = rejected + [Rejection(i, exc.reason, "initialisation failed") for i in good]
                return UpdateResult(t_s, (), tuple(sorted(rejected, key=lambda r: r.index)))
            self.predict(t_s)  # initialised at the latest observation time (<= t_s)
            return UpdateResult(t_s, tuple(good), tuple(rejected), {}, True, False)
        why = "one detection gives no range without the ground prior"
        rejected = rejected + [Rejection(i, REASON_NOT_INITIALISED, why) for i in good]
        return UpdateResult(t_s, (), tuple(sorted(rejected, key=lambda r: r.index)))

    def _update_group(self, group: list[CameraObservation], indices: list[int]
                      ) -> tuple[list[int], list[Rejection], dict[int, float]]:
        """One stacked UKF update at the current time (all ``group`` observations taken now)."""
        ukf = self._ukf
        x, P = ukf.x, ukf.P
        # sigma points of (x, P), shape (2n + 1, n); predict() already computed them
        sigmas = ukf.sigmas_f if self._sigmas_fresh else ukf.points_fn.sigma_points(x, P)
        n_cam = len(group)
        rejected: list[Rejection] = []
        d2: dict[int, float] = {}
        if n_cam:
            if n_cam == 1:
                cam_pos, R_NC = group[0].cam_pos_ned_m[None], group[0].R_NC[None]
            else:
                cam_pos = np.stack([o.cam_pos_ned_m for o in group])  # (K, 3)
                R_NC = np.stack([o.R_NC for o in group])  # (K, 3, 3)
            # p_C = R_NCᵀ (p − c) for every camera k and sigma point j: (K, 13, 3)
            # the camera detects the point detection_height_m above the target's (ground) position
            p_det = sigmas[None, :, :3] + self._det_offset_ned
            p_cam = ned_to_camera(p_det, cam_pos[:, None, :], R_NC[:, None, :, :])
            uv, valid = self.camera.project_many(p_cam)  # (K, 13, 2), (K, 13)
            ok = valid.all(axis=1)
        else:
            ok = np.zeros(0, dtype=bool)
        cams = [k for k in range(n_cam) if ok[k]]
        for k in range(n_cam):
            if not ok[k]:
                if valid[k, 0]:  # sigma point 0 is the mean
                    rejected.append(Rejection(indices[k], REASON_DEPTH_UNCERTAIN,
                                              "part of the predicted uncertainty lies behind the camera"))
                else:
                    rejected.append(Rejection(indices[k], REASON_BEHIND_CAMERA,
                                              "predicted target is behind the camera"))
        if not cams and not self.cfg.ground_prior:
            return [], rejected, d2

        # stacked measurement sigma points Z (13, m), measurement z (m,), noise R (m, m)
        cols = [uv[k] for k in cams]
        z_parts = [group[k].uv_px for k in cams]
        r_diag = [np.full(2, (group[k].sigma_px or self.cfg.pixel_noise_px) ** 2) for k in cams]
        if self.cfg.ground_prior:
            cols.append(sigmas[:, 2:3])
            z_parts.append(np.array([self.cfg.ground_down_m]))
            r_diag.append(np.array([self.cfg.ground_sigma_m**2]))
        Z = np.concatenate(cols, axis=1)
        z = np.concatenate(z_parts)
        # ẑ = Σ W_m Z_j,  S = Σ W_c (Z_j − ẑ)(Z_j − ẑ)ᵀ + R,  R = diag(σ²)   (filterpy's unscented_transform)
        zp, S = unscented_transform(Z, self._wm, self._wc)
        m = S.shape[0]
        S.flat[:: m + 1] += np.concatenate(r_diag)
        # P_xz = Σ W_c (X_j − x)(Z_j − ẑ)ᵀ
        Pxz = ((sigmas - x).T * self._wc) @ (Z - zp)
        y = z - zp

        keep_rows: list[int] = []
        accepted: list[int] = []
        for slot, k in enumerate(cams):
            rows = slice(2 * slot, 2 * slot + 2)
            (a, b), (c, d) = S[rows, rows].tolist()
            y0, y1 = y[rows].tolist()
            # d² = yᵀ S_k⁻¹ y for the 2×2 block, in closed form
            dk = (d * y0 * y0 - (b + c) * y0 * y1 + a * y1 * y1) / (a * d - b * c)
            d2[indices[k]] = dk
            if dk > self.cfg.gate_chi2:
                rejected.append(Rejection(indices[k], REASON_GATED, f"d2={dk:.1f} > {self.cfg.gate_chi2}"))
            else:
                keep_rows += [2 * slot, 2 * slot + 1]
                accepted.append(indices[k])
        if self.cfg.ground_prior:
            keep_rows.append(Z.shape[1] - 1)
        if not keep_rows:
            return accepted, rejected, d2
        if len(keep_rows) != Z.shape[1]:
            S = S[np.ix_(keep_rows, keep_rows)]
            Pxz = Pxz[:, keep_rows]
            y = y[keep_rows]
        # K = P_xz S⁻¹ (S Kᵀ = P_xzᵀ solved by Cholesky, LAPACK dposv);  x⁺ = x + K y;  P⁺ = P − K S Kᵀ
        _, Kt, info = dposv(S, Pxz.T)
        if info != 0:  # S not positive definite (cannot happen with R > 0 unless round-off): skip
            log.warning("innovation covariance not positive definite; update skipped")
            return [], rejected + [Rejection(i, REASON_GATED, "singular S") for i in accepted], d2
        K = Kt.T
        x_new = x + K @ y
        P_new = P - K @ S @ K.T
        ukf.x = x_new
        ukf.P = 0.5 * (P_new + P_new.T)
        self._sigmas_fresh = False
        return accepted, rejected, d2

    # --- fusion -------------------------------------------------------------------------------
    def fuse(self, other: TargetEstimate) -> float:
        """Fuse a neighbour's shared estimate by covariance intersection; returns ω.

        The older of the two is first propagated with :func:`kinematic_predict` to the newer time
        (the local filter is advanced with :meth:`predict` if the neighbour's estimate is newer).  A
        [p, v] estimate fuses into a [p, v, a] filter on that block
        (:func:`partial_covariance_intersection`).
        """
        self._require_initialised("fuse")
        if not isinstance(other, TargetEstimate):
            raise EstimatorError(f"fuse() needs a TargetEstimate, got {type(other).__name__}")
        mean, cov = other.mean, other.cov
        if other.t_s > self._t_s:
            self.predict(other.t_s)
        elif other.t_s < self._t_s:
            mean, cov = kinematic_predict(mean, cov, self._t_s - other.t_s, self.cfg)
        if np.shape(mean) == (self.dim_x,):
            x, P, w = covariance_intersection(self._ukf.x, self._ukf.P, mean, cov)
        elif np.shape(mean) == (DIM_X,):
            x, P, w = partial_covariance_intersection(self._ukf.x, self._ukf.P, mean, cov)
        else:
            raise EstimatorError(f"fuse() needs a (6,) or ({self.dim_x},) estimate, got {np.shape(mean)}")
        self._ukf.x, self._ukf.P = x, P
        self._sigmas_fresh = False
        return w
