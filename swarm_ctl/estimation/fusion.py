"""Fusing information into the estimate: the stacked cross-camera measurement update with its
per-camera gate, and the neighbours' shared estimates (covariance intersection).


Several cameras in one update are stacked: ``z = [z_1, …, z_K, (d_ground)]``, ``R = blkdiag(R_k, σ_g²)``.
The optional ground prior is the pseudo-measurement ``d = ground_down_m`` with ``σ_g = ground_sigma_m``
(the target is on the ground plane); it gives a single camera its range.

Per-camera Mahalanobis gating uses the 2×2 diagonal block ``S_k`` of the joint innovation
covariance (which equals the single-camera innovation covariance because R is block diagonal)::


The update, with ``Z_j`` the stacked measurement sigma points and ``W_m``, ``W_c`` the sigma-point weights::

    ẑ = Σ W_m Z_j,   S = Σ W_c (Z_j − ẑ)(Z_j − ẑ)ᵀ + R,   P_xz = Σ W_c (X_j − x)(Z_j − ẑ)ᵀ
    K = P_xz S⁻¹,    x⁺ = x + K (z − ẑ),   P⁺ = P − K S Kᵀ

Decentralised fusion of neighbours' estimates: :func:`covariance_intersection` (and
:func:`partial_covariance_intersection` for a [p, v] share into a [p, v, a] filter).
"""

from __future__ import annotations

import numpy as np
from filterpy.kalman import unscented_transform
from scipy.linalg import eigh
from scipy.linalg.lapack import dposv
from scipy.optimize import minimize_scalar

from swarm_ctl.errors import EstimatorError
from swarm_ctl.estimation.checks import check_cov, check_vec


# --- the stacked cross-camera update -----------------------------------------------------------------
def innovation(sigmas: np.ndarray, x: np.ndarray, Z: np.ndarray, z: np.ndarray, r_var: np.ndarray,
               wm: np.ndarray, wc: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Innovation ``y = z − ẑ`` (m,), its covariance ``S`` (m, m) and the cross covariance ``P_xz`` (n, m)
    of the state sigma points ``sigmas`` (2n + 1, n) and their measurements ``Z`` (2n + 1, m), with
    ``R = diag(r_var)``::

        ẑ = Σ W_m Z_j,   S = Σ W_c (Z_j − ẑ)(Z_j − ẑ)ᵀ + R,   P_xz = Σ W_c (X_j − x)(Z_j − ẑ)ᵀ
    """
    # ẑ = Σ W_m Z_j,  S = Σ W_c (Z_j − ẑ)(Z_j − ẑ)ᵀ + R,  R = diag(σ²)   (filterpy's unscented_transform)
    zp, S = unscented_transform(Z, wm, wc)
    m = S.shape[0]
    S.flat[:: m + 1] += r_var
    # P_xz = Σ W_c (X_j − x)(Z_j − ẑ)ᵀ
    Pxz = ((sigmas - x).T * wc) @ (Z - zp)
    return z - zp, S, Pxz


def camera_mahalanobis2(S: np.ndarray, y: np.ndarray, slot: int) -> float:
    """Gate statistic of camera ``slot`` (rows ``2 slot``, ``2 slot + 1``): ``d² = y_kᵀ S_k⁻¹ y_k`` for the
    2×2 diagonal block ``S_k``, in closed form."""
    rows = slice(2 * slot, 2 * slot + 2)
    (a, b), (c, d) = S[rows, rows].tolist()
    y0, y1 = y[rows].tolist()
    # d² = yᵀ S_k⁻¹ y for the 2×2 block, in closed form
    return (d * y0 * y0 - (b + c) * y0 * y1 + a * y1 * y1) / (a * d - b * c)


def kalman_update(x: np.ndarray, P: np.ndarray, y: np.ndarray, S: np.ndarray,
                  Pxz: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """``(x⁺, P⁺)``: ``K = P_xz S⁻¹`` (``S Kᵀ = P_xzᵀ`` solved by Cholesky, LAPACK ``dposv``),
    ``x⁺ = x + K y``, ``P⁺ = P − K S Kᵀ`` (symmetrised); None when S is not positive definite."""
    # K = P_xz S⁻¹ (S Kᵀ = P_xzᵀ solved by Cholesky, LAPACK dposv);  x⁺ = x + K y;  P⁺ = P − K S Kᵀ
    _, Kt, info = dposv(S, Pxz.T)
    if info != 0:  # S not positive definite (cannot happen with R > 0 unless round-off)
        return None
    K = Kt.T
    x_new = x + K @ y
    P_new = P - K @ S @ K.T
    return x_new, 0.5 * (P_new + P_new.T)


# --- neighbours' estimates -----------------------------------------------------------------------------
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
    xa = check_vec("mean_a", xa, n)
    xb = check_vec("mean_b", mean_b, n)
    Pa = check_cov("cov_a", cov_a, n)
    Pb = check_cov("cov_b", cov_b, n)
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
    xa = check_vec("mean_a", xa, n)
    Pa = check_cov("cov_a", cov_a, n)
    x1, P11, w = covariance_intersection(xa[:m], Pa[:m, :m], xb, cov_b)
    G = np.linalg.solve(Pa[:m, :m], Pa[:m, m:]).T
    x = np.concatenate([x1, xa[m:] + G @ (x1 - xa[:m])])
    P = np.empty((n, n))
    P[:m, :m] = P11
    P[m:, :m] = G @ P11
    P[:m, m:] = P[m:, :m].T
    P[m:, m:] = Pa[m:, m:] - G @ Pa[:m, m:] + G @ P11 @ G.T
    return x, 0.5 * (P + P.T), w

