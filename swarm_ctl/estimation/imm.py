"""Interacting multiple models (IMM) of the target's motion: a smooth car and a manoeuvring one.

One constant-acceleration model cannot serve both a car on a curving road (small jerk: the velocity
it feeds forward is smooth) and a car that brakes hard, turns a corner or doubles back (large
jerk: a smooth model lags by metres per second and overshoots when the car stops).  The IMM
(Blom & Bar-Shalom 1988; Bar-Shalom, Li & Kirubarajan, *Estimation with Applications to Tracking
and Navigation*, §11.6) runs one filter per model on the same [p, v, a] state and mixes them by how
well each predicts the detections.  Per cycle, with mode probabilities μ and the Markov switching
matrix Π(Δt)::

    c_j     = Σ_i Π_ij μ_i                              predicted mode probability
    μ_i|j   = Π_ij μ_i / c_j                            mixing weights
    x0_j    = Σ_i μ_i|j x_i
    P0_j    = Σ_i μ_i|j (P_i + (x_i − x0_j)(x_i − x0_j)ᵀ)
    model j predicts (x0_j, P0_j) with its own Q_j and is updated with the detections
    μ_j     ∝ c_j · N(y_j; 0, S_j)                      (y_j, S_j: model j's innovation)
    x       = Σ_j μ_j x_j,   P = Σ_j μ_j (P_j + (x_j − x)(x_j − x)ᵀ)      what the agent uses

Two modes switching at rate r (1/s): ``Π = [[1 − p, p], [p, 1 − p]]``, ``p = (1 − e^{−2 r Δt}) / 2``
(the continuous-time two-state chain, so a dropout's long Δt is handled like many short ones).
Pure numpy; :class:`~swarm_ctl.estimation.target_ukf.TargetUKF` holds the models' states.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from swarm_ctl.estimation.fusion import innovation, kalman_update

__all__ = ["combine", "gaussian_log_likelihood", "mix", "mode_probabilities", "predict_models",
           "switch_matrix", "update_models"]

#: no mode probability falls below this (a model that never recovers is no model)
MIN_MODE_PROBABILITY = 1e-3


def switch_matrix(dt_s: float, switch_rate_hz: float) -> np.ndarray:
    """``Π(Δt) = [[1 − p, p], [p, 1 − p]]``, ``p = (1 − e^{−2 r Δt}) / 2`` (2, 2)."""
    p = 0.5 * (1.0 - math.exp(-2.0 * switch_rate_hz * max(dt_s, 0.0)))
    return np.array([[1.0 - p, p], [p, 1.0 - p]])


def mix(xs: np.ndarray, Ps: np.ndarray, mu: np.ndarray, Pi: np.ndarray
        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mixed initial conditions ``(x0 (M, n), P0 (M, n, n), c (M,))`` of models ``xs`` (M, n),
    ``Ps`` (M, n, n) with probabilities ``mu`` (M,) (module doc)."""
    c = Pi.T @ mu                                   # c_j = Σ_i Π_ij μ_i
    w = (Pi * mu[:, None]) / c[None, :]             # μ_i|j (M_i, M_j)
    x0 = w.T @ xs                                   # x0_j = Σ_i μ_i|j x_i
    d = xs[:, None, :] - x0[None, :, :]             # (i, j, n)
    P0 = np.einsum("ij,ikl->jkl", w, Ps) + np.einsum("ij,ijk,ijl->jkl", w, d, d)
    return x0, P0, c


def predict_models(xs: np.ndarray, Ps: np.ndarray, mu: np.ndarray, F: np.ndarray, Qs: Sequence[np.ndarray],
                   Pi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mix (:func:`mix`), then each model j predicts ``x_j = F x0_j``, ``P_j = F P0_j Fᵀ + Q_j``:
    ``(xs, Ps, c)`` with ``c`` the predicted mode probabilities."""
    x0, P0, c = mix(xs, Ps, mu, Pi)
    return x0 @ F.T, np.stack([F @ P0[j] @ F.T + Q for j, Q in enumerate(Qs)]), c


def update_models(xs: np.ndarray, Ps: np.ndarray, c: np.ndarray, sigma_points: Callable, measure: Callable,
                  z: np.ndarray, r_var: np.ndarray, rows: Sequence[int], wm: np.ndarray, wc: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each model's unscented update on the measurement ``rows`` that passed the gate, then
    ``μ_j ∝ c_j N(y_j; 0, S_j)``: ``(xs, Ps, μ)`` (new arrays).  ``sigma_points(x, P)`` gives a model's
    points, ``measure(points)`` their stacked measurements (NaN: part of the spread behind a camera —
    that model is not updated); ``r_var`` is the measurement noise's diagonal."""
    xs, Ps = xs.copy(), Ps.copy()
    log_l = np.full(len(xs), -math.inf)
    for j in range(len(xs)):
        sig = sigma_points(xs[j], Ps[j])
        Z = measure(sig)
        if not np.isfinite(Z).all():
            continue
        y, S, Pxz = innovation(sig, xs[j], Z, z, r_var, wm, wc)
        if len(rows) != Z.shape[1]:
            S, Pxz, y = S[np.ix_(rows, rows)], Pxz[:, rows], y[rows]
        post = kalman_update(xs[j], Ps[j], y, S, Pxz)
        if post is None:
            continue
        xs[j], Ps[j] = post
        log_l[j] = gaussian_log_likelihood(y, S)
    return xs, Ps, mode_probabilities(c, log_l)


def combine(xs: np.ndarray, Ps: np.ndarray, mu: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``x = Σ μ_j x_j``, ``P = Σ μ_j (P_j + (x_j − x)(x_j − x)ᵀ)``."""
    x = mu @ xs
    d = xs - x
    P = np.einsum("j,jkl->kl", mu, Ps) + np.einsum("j,jk,jl->kl", mu, d, d)
    return x, 0.5 * (P + P.T)


def gaussian_log_likelihood(y: np.ndarray, S: np.ndarray) -> float:
    """``ln N(y; 0, S) = −½ (yᵀ S⁻¹ y + ln det 2πS)`` (−inf if S is not positive definite)."""
    try:
        L = np.linalg.cholesky(S)
    except np.linalg.LinAlgError:
        return -math.inf
    z = np.linalg.solve(L, y)
    return float(-0.5 * (z @ z) - np.log(np.diag(L)).sum() - 0.5 * y.size * math.log(2.0 * math.pi))


def mode_probabilities(c: np.ndarray, log_l: np.ndarray) -> np.ndarray:
    """``μ_j ∝ c_j e^{ln L_j}`` (normalised, each ≥ :data:`MIN_MODE_PROBABILITY`); ``c`` where no
    model has a finite likelihood."""
    log_l = np.asarray(log_l, float)
    if not np.isfinite(log_l).any():
        return c / c.sum()
    w = c * np.exp(np.where(np.isfinite(log_l), log_l - log_l[np.isfinite(log_l)].max(), -np.inf))
    mu = np.maximum(w / w.sum(), MIN_MODE_PROBABILITY)
    return mu / mu.sum()
