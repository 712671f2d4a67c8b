"""Weighted pseudo-inverses and the task-priority resolution of the IBVS levels (Siciliano–Slotine).

``A⁺_W = D (A D)⁺`` with ``D`` = each actuator's limit (:func:`swarm_ctl.control.ibvs_model.actuator_scale`):
the least-norm solution in fractions of each actuator's limit, which makes m/s and rad/s commensurable.
"""

from __future__ import annotations

import math

import numpy as np

from swarm_ctl.errors import DegenerateGeometry, GeometryError

#: Relative smallest singular value of the weighted centring Jacobian below which rank is lost.
RANK_TOL = 1e-6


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


def row_pinv(A: np.ndarray, rel_tol: float, ref_sq: float | None) -> np.ndarray:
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
            Apinv = row_pinv(AN, RANK_TOL, None)
        else:
            AN = At @ N
            Apinv = row_pinv(AN, RANK_TOL, float((At * At).sum()))
        y = Apinv @ (np.asarray(b, dtype=float) - At @ y_acc)
        out.append(D * y)
        y_acc = y_acc + y
        N = N - Apinv @ AN
    return out, D[:, None] * N / D[None, :]
