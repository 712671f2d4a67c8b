"""Predator–prey swarm term (formation spacing) with the *stable* sign.

For UAV ``i`` with neighbours ``j`` (``‖r_ij‖ < γ``, ``r_ij = r_i − r_j``, positions in NED m)::

    u_i = Σ_j k · ( r_ij / ‖r_ij‖²  −  r_ij / d_U² )          (m/s)

The first term repels (∝ 1/‖r_ij‖), the second attracts (∝ ‖r_ij‖): a pair is pushed apart below
``d_U``, pulled together above it and rests at ``d_U``.

.. note:: The paper (eq. ``u_s``) prints ``(r_j − r_i)`` in both terms.  With that sign the
   pair *attracts* at short range and *repels* at long range, so ``d_U`` is an unstable
   equilibrium (UAVs collide or fly apart).  We use ``r_i − r_j``, the stable form.

With ``horizontal_only`` the down components of ``r_ij`` are dropped before anything is computed
(distances and directions are horizontal).  Coincident pairs (``‖r_ij‖ < 1e-9`` m) contribute
nothing (there is no direction to push along) — never NaN.

:func:`separation_velocity` is a separate hard repulsion inside ``min_separation_m``; the
controller adds it *outside* the null-space projection (safety overrides centring).

Bearing spread (:func:`spread_velocity`, ``spread_gain`` k_φ > 0): the predator–prey term is weak on
the d_q ring (radius ρ = √(d_q² − h²) ≈ 86.6 m: k(1/r − r/d_U²) ≈ 0.075 m/s at r = 100 m with the
paper's k = 10, d_U = 200 m) and d_U cannot be reached on the ring for N ≥ 2, so it barely spreads
the UAVs in bearing.  The spread task drives the bearings seen from the target to *even slots*:
every UAV sorts the bearings it knows (its own first), fits N evenly spaced slots to them by
least squares and flies to its own slot, bounded in speed::

    φ_i = atan2(E_i − E_q, N_i − N_q),   δ_(0) = 0 < δ_(1) ≤ … ≤ δ_(N−1)   sorted (φ_j − φ_i) mod 2π
    c_i = (1/N) Σ_k (δ_(k) − 2πk/N)                                        (own slot − own bearing)
    u_spread,i = clip(ρ_i k_φ c_i, −v_spread, v_spread) · [−sin φ_i, cos φ_i, 0]

Braking shape (``spread_brake_accel_m_s2`` = a_b, optional): the tangential speed is also bounded by
``sqrt(a_b ρ_i |c_i|)`` — the speed from which a deceleration of a_b/2 stops exactly at the slot,
``ρ_i |c_i|`` metres of arc away (the depth task's shape in :mod:`swarm_ctl.control.ibvs`).  Without it
the linear law asks, 0.1 rad before the slot, for ρ k_φ · 0.1 ≈ 9 m/s and a stop within ~1/k_φ s,
more than the vehicle's acceleration limit gives: the UAVs overshoot their slots and swing back.

In one common frame (bearings unwrapped in their circular order ψ_0 < … < ψ_{N−1} < ψ_0 + 2π)
every UAV computes the same slots ``ψ*_j = m + 2πj/N``, ``m`` the mean of ``ψ_j − 2πj/N``, and
``c_i = ψ*_i − ψ_i`` (the 2π wraps of δ and of 2πk/N cancel).  Σ_i c_i = 0 keeps the mean, so
the slots stay fixed; unsaturated, ``ψ̇_i = k_φ (ψ*_i − ψ_i)``: every bearing error decays at rate
k_φ independently of N, and the circular order is kept (ψ(t) is a convex combination of two ordered
sets).  Even spacing (every gap 2π/N) is the only rest point: the largest effective view of N 80°
cameras, min(360°, 80° N).  (Weighting the fit by ρ_j², to leave the far, angularly slow UAVs in
place, measured no better: docs/FORMATION.md.)
"""

from __future__ import annotations

import math

import numpy as np

from swarm_ctl.config import SwarmConfig
from swarm_ctl.errors import GeometryError

_EPS_M = 1e-9
#: Below this horizontal distance from the target (m) a bearing is undefined: no spread term.
SPREAD_MIN_RANGE_M = 1.0


def _positions(name: str, value, ndim: int) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim != ndim or arr.shape[-1] != 3:
        want = "(3,)" if ndim == 1 else "(k, 3)"
        raise GeometryError(f"{name} must have shape {want}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise GeometryError(f"{name} must be finite")
    return arr


def _pair_terms(d: np.ndarray, cfg: SwarmConfig) -> np.ndarray:
    """``k (d/‖d‖² − d/d_U²)`` for difference vectors ``d`` (..., 3), masked to ``‖d‖ < γ``."""
    if cfg.horizontal_only:
        d = d.copy()
        d[..., 2] = 0.0
    n2 = np.einsum("...i,...i->...", d, d)
    use = (n2 > _EPS_M**2) & (n2 < cfg.range_m**2)
    inv = np.where(use, 1.0 / np.where(use, n2, 1.0), 0.0)
    # u = k (r_ij/|r_ij|^2 − r_ij/d_U^2)
    coeff = cfg.k_gain * (inv - np.where(use, 1.0 / cfg.spacing_m**2, 0.0))
    return d * coeff[..., None]


def swarm_velocity(pos_ned_m, neighbours_ned_m, cfg: SwarmConfig) -> np.ndarray:
    """Swarm term ``u_i`` (3,) in m/s for one UAV at ``pos_ned_m`` (3,) against ``neighbours_ned_m`` (k, 3).

    ``k = 0`` neighbours gives zeros.
    """
    p = _positions("pos_ned_m", pos_ned_m, 1)
    nb = np.asarray(neighbours_ned_m, dtype=float)
    if nb.size == 0:
        return np.zeros(3)
    nb = _positions("neighbours_ned_m", nb, 2)
    return _pair_terms(p[None, :] - nb, cfg).sum(axis=0)


def swarm_velocities(pos_ned_m, cfg: SwarmConfig) -> np.ndarray:
    """Swarm term for all N UAVs at once: positions (N, 3) -> velocities (N, 3) in m/s (self excluded)."""
    p = _positions("pos_ned_m", pos_ned_m, 2)
    d = p[:, None, :] - p[None, :, :]  # d[i, j] = r_i − r_j ; the diagonal is zero and contributes 0
    return _pair_terms(d, cfg).sum(axis=1)


def separation_velocity(pos_ned_m, neighbours_ned_m, cfg: SwarmConfig, speed_m_s: float) -> np.ndarray:
    """Hard repulsion (3,): ``Σ_j speed · (1 − ‖r_ij‖/d_min) · r_ij/‖r_ij‖`` over ``‖r_ij‖ < d_min``.

    Uses full 3-D distances (a safety bubble, independent of ``horizontal_only``).
    """
    p = _positions("pos_ned_m", pos_ned_m, 1)
    nb = np.asarray(neighbours_ned_m, dtype=float)
    if nb.size == 0 or cfg.min_separation_m <= 0:
        return np.zeros(3)
    nb = _positions("neighbours_ned_m", nb, 2)
    d = p[None, :] - nb
    n = np.linalg.norm(d, axis=1)
    use = (n > _EPS_M) & (n < cfg.min_separation_m)
    if not np.any(use):
        return np.zeros(3)
    w = speed_m_s * (1.0 - n[use] / cfg.min_separation_m) / n[use]
    return (d[use] * w[:, None]).sum(axis=0)


def swarm_and_separation(pos_ned_m: np.ndarray, neighbours_ned_m: np.ndarray, cfg: SwarmConfig,
                         speed_m_s: float) -> tuple[np.ndarray, np.ndarray]:
    """``(swarm_velocity, separation_velocity)`` in one pass, without input checks (the controller's
    hot path: ``pos_ned_m`` (3,) and ``neighbours_ned_m`` (k, 3) finite)."""
    if neighbours_ned_m.shape[0] == 0:
        return np.zeros(3), np.zeros(3)
    d = pos_ned_m[None, :] - neighbours_ned_m
    n3 = np.sqrt((d * d).sum(axis=1))
    if cfg.horizontal_only:
        dh = d.copy()
        dh[:, 2] = 0.0
    else:
        dh = d
    n2 = (dh * dh).sum(axis=1)
    use = (n2 > _EPS_M**2) & (n2 < cfg.range_m**2)
    # u = Σ k (r_ij/|r_ij|^2 − r_ij/d_U^2)
    coeff = np.where(use, cfg.k_gain * (1.0 / np.where(use, n2, 1.0) - 1.0 / cfg.spacing_m**2), 0.0)
    u = coeff @ dh
    close = (n3 > _EPS_M) & (n3 < cfg.min_separation_m)
    if not close.any():
        return u, np.zeros(3)
    w = np.where(close, speed_m_s * (1.0 - n3 / cfg.min_separation_m) / np.where(close, n3, 1.0), 0.0)
    return u, w @ d


def remove_approach(vel_rel_m_s, pos_ned_m, neighbours_ned_m, radius_m: float, *,
                    horizontal: bool = False) -> np.ndarray:
    """Remove the components of a (swarm-relative) velocity that close on neighbours within ``radius_m``.

    For each neighbour j with ``‖r_ij‖ < radius`` (nearest first), ``n = r_ij/‖r_ij‖``::

        v ← v − min(0, v·n) n

    so the UAV never flies *towards* a close neighbour (it may still slide past or move away).
    ``vel_rel_m_s`` is the velocity relative to the swarm's common motion (the target feed-forward).
    ``horizontal`` (the swarm's ``horizontal_only``): ``r_ij``, ``n`` and the change are horizontal,
    the vertical is left alone — the neighbours are taken as still in the swarm's frame, which they
    are not while they climb too: a climb "towards" a neighbour above, 30 m off, would be turned
    into a descent (3-D closing is the safety layer's, with measured velocities). No input checks
    (the controller's hot path); neighbours (k, 3) finite.
    """
    v = np.array(vel_rel_m_s, dtype=float)
    if neighbours_ned_m.shape[0] == 0 or radius_m <= 0:
        return v
    d = pos_ned_m[None, :] - neighbours_ned_m
    if horizontal:
        d[:, 2] = 0.0
    n = np.sqrt((d * d).sum(axis=1))
    if n.min() >= radius_m:
        return v
    for j in np.argsort(n):
        if n[j] >= radius_m:
            break
        if n[j] <= _EPS_M:
            continue
        u = d[j] / n[j]
        c = float(v @ u)
        if c < 0.0:
            v -= c * u
    return v


def spread_velocity(pos_ned_m, target_ned_m, neighbours_ned_m, cfg: SwarmConfig) -> np.ndarray:
    """Bearing-spread velocity (3,) in m/s, horizontal, tangential about the target (module doc)::

        u = clip(ρ k_φ c, ±v_spread) [−sin φ, cos φ, 0],   c = (1/N) Σ_k (δ_(k) − 2πk/N)

    (with ``spread_brake_accel_m_s2`` = a_b also ``|u| ≤ sqrt(a_b ρ |c|)``).

    ``pos_ned_m`` (3,) own position, ``target_ned_m`` (3,) the target (estimate), ``neighbours_ned_m``
    (k, 3).  Zeros without neighbours, with ``spread_gain = 0``, or closer than
    :data:`SPREAD_MIN_RANGE_M` horizontally to the target (no bearing); neighbours that close to the
    target are ignored.
    """
    p = _positions("pos_ned_m", pos_ned_m, 1)
    q = _positions("target_ned_m", target_ned_m, 1)
    nb = np.asarray(neighbours_ned_m, dtype=float)
    if nb.size == 0:
        return np.zeros(3)
    nb = _positions("neighbours_ned_m", nb, 2)
    return spread_unchecked(p, q, nb, cfg)


def spread_unchecked(p: np.ndarray, q: np.ndarray, nb: np.ndarray, cfg: SwarmConfig) -> np.ndarray:
    """:func:`spread_velocity` without input checks (the controller's hot path)."""
    return spread_and_error(p, q, nb, cfg)[0]


def spread_and_error(p: np.ndarray, q: np.ndarray, nb: np.ndarray,
                     cfg: SwarmConfig) -> tuple[np.ndarray, float]:
    """:func:`spread_unchecked` and the bearing error ``c`` it flies (rad, own slot − own bearing; 0
    where there is no spread term)."""
    k = cfg.spread_gain
    if k <= 0.0 or nb.shape[0] == 0:
        return np.zeros(3), 0.0
    dn, de = float(p[0] - q[0]), float(p[1] - q[1])
    rho = math.hypot(dn, de)
    if rho < SPREAD_MIN_RANGE_M:
        return np.zeros(3), 0.0
    jn, je = nb[:, 0] - q[0], nb[:, 1] - q[1]
    ok = jn * jn + je * je >= SPREAD_MIN_RANGE_M**2
    if not ok.any():
        return np.zeros(3), 0.0
    phi = math.atan2(de, dn)
    # δ_(k) sorted (φ_j − φ_i) mod 2π, self first at δ_(0) = 0
    delta = np.sort(np.mod(np.arctan2(je[ok], jn[ok]) - phi, 2.0 * math.pi))
    n = delta.size + 1
    # c = (1/N) Σ_k (δ_(k) − 2πk/N): own slot minus own bearing (the k = 0 term is 0)
    c = float((delta - 2.0 * math.pi * np.arange(1, n) / n).sum()) / n
    # v_t = clip(ρ k_φ c, ±v_spread) along t̂ = [−sin φ, cos φ, 0], braking shape sqrt(a_b ρ |c|)
    vmax = cfg.spread_max_speed_m_s
    if cfg.spread_brake_accel_m_s2 is not None:
        vmax = min(vmax, math.sqrt(cfg.spread_brake_accel_m_s2 * rho * abs(c)))
    v_t = min(max(rho * k * c, -vmax), vmax)
    return np.array([-v_t * de / rho, v_t * dn / rho, 0.0]), c
