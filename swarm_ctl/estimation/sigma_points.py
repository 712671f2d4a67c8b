"""filterpy's UKF, vectorised for a linear motion model: Merwe scaled sigma points generated and
propagated in one matrix product each, and the Cholesky factor they need straight from LAPACK.

:class:`~swarm_ctl.estimation.target_ukf.TargetUKF` holds a :class:`VectorisedUKF` for its state and
its prediction; it does the measurement update itself (per-camera gating inside a stacked update).
"""

from __future__ import annotations

import logging

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter
from scipy.linalg.lapack import dpotrf

from swarm_ctl.errors import EstimatorError
from swarm_ctl.estimation.motion import cv_transition

log = logging.getLogger(__name__)

# Merwe scaled sigma points: α = 0.5 keeps the points near the mean (13 points spread ±1.22σ),
# β = 2 is optimal for Gaussians, κ = 0.
ALPHA, BETA, KAPPA = 0.5, 2.0, 0.0


def upper_cholesky(a: np.ndarray) -> np.ndarray:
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


class VectorisedSigmaPoints(MerweScaledSigmaPoints):
    """filterpy's Merwe scaled sigma points, generated without the per-row Python loop.

    ``X_0 = x,  X_{1..n} = x + U_k,  X_{n+1..2n} = x − U_k``,  ``Uᵀ U = (n + λ) P``  (same order and
    weights as :class:`filterpy.kalman.MerweScaledSigmaPoints`).
    """

    def __init__(self, n: int, alpha: float, beta: float, kappa: float) -> None:
        super().__init__(n, alpha, beta, kappa, sqrt_method=upper_cholesky)
        self._scale = alpha**2 * (n + kappa)  # n + λ

    def sigma_points(self, x, P):
        U = upper_cholesky(self._scale * P)
        return np.concatenate([x[None, :], x + U, x - U])


class VectorisedUKF(UnscentedKalmanFilter):
    """filterpy's UKF with the process sigma points propagated in one matrix product (a linear
    kinematic model: ``transition`` = :func:`~swarm_ctl.estimation.motion.cv_transition` or
    :func:`~swarm_ctl.estimation.motion.ca_transition`)."""

    transition = staticmethod(cv_transition)  # TargetUKF sets its model's

    def compute_process_sigmas(self, dt, fx=None, **fx_args):  # filterpy signature; fx is linear
        sigmas = self.points_fn.sigma_points(self.x, self.P)
        # X_f = X Fᵀ (each row is a sigma point)
        self.sigmas_f = sigmas @ self.transition(dt).T


def fx_unused(x: np.ndarray, dt: float) -> np.ndarray:  # VectorisedUKF propagates the sigma points
    raise AssertionError("unused")


def hx_unused(x: np.ndarray) -> np.ndarray:  # the update is done in TargetUKF's update
    return x[:2]
