"""The estimator's motion models: state transition ``F(Δt)`` and process noise ``Q(Δt)``, linear prediction.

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
(:func:`swarm_ctl.estimation.fusion.partial_covariance_intersection`).

Why constant velocity: a ground vehicle's acceleration is unknown and bounded; the CV model with
white-acceleration noise is the standard minimal model that still estimates the velocity the
controller feeds forward (the paper's ``V_q``), and its continuous-time Q stays consistent for the
variable Δt of a dropout.  Caveat: the paper's test target *accelerates* hard
(``v_q = [|t sin t|, |t cos t|, 0]``: speed = t, ‖a‖ up to ≈ t m/s²), which no CV tuning follows
well — with 2 px noise at 10 Hz and 100 m range the velocity error over t = 6…20 s is ≈ 4 m/s RMS
for any ``σ_a`` in 3…30 m/s² (small σ_a lags, large σ_a passes noise), while position stays < 1 m
RMS (docs/EST.md); expect the velocity feed-forward to be noisy/lagging there.  When the target
moves as the model assumes, the filter is consistent (NEES test in tests/unit/test_ukf.py).

A new model is one ``transition(Δt)`` / ``process_noise(Δt)`` pair here and its case in
:func:`kinematic_model` (which :class:`~swarm_ctl.estimation.target_ukf.TargetUKF` asks for its model).
"""

from __future__ import annotations

import math
from functools import partial

import numpy as np

from swarm_ctl.config import EstimatorConfig
from swarm_ctl.errors import EstimatorError
from swarm_ctl.estimation.checks import check_cov, check_vec

DIM_X = 6      # [p, v]: the CV state and what neighbours share
DIM_X_CA = 9   # [p, v, a]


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
    x = check_vec("mean", mean, F.shape[0])
    P = check_cov("cov", cov, F.shape[0])
    return F @ x, F @ P @ F.T + process_noise(dt_s)


def cv_predict(mean, cov, dt_s: float, accel_noise_m_s2: float) -> tuple[np.ndarray, np.ndarray]:
    """Linear CV prediction ``(F x, F P Fᵀ + Q)`` — e.g. to bring a neighbour's shared estimate to
    the local time before :func:`~swarm_ctl.estimation.fusion.covariance_intersection`."""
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

