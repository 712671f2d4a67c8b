"""Input checks shared by the estimator's pure functions (motion models, fusion, the filter)."""

from __future__ import annotations

import numpy as np
from scipy.linalg.lapack import dpotrf

from swarm_ctl.errors import EstimatorError


def check_vec(name: str, value, n: int) -> np.ndarray:
    """``value`` as a finite float vector of shape (n,); raises :class:`EstimatorError`."""
    arr = np.asarray(value, dtype=float)
    if arr.shape != (n,):
        raise EstimatorError(f"{name} must have shape ({n},), got {arr.shape}")
    if not np.isfinite(arr).all():
        raise EstimatorError(f"{name} must be finite, got {arr!r}")
    return arr


def check_cov(name: str, value, n: int) -> np.ndarray:
    """``value`` as a finite, symmetric, positive definite (n, n) matrix; raises :class:`EstimatorError`."""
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

