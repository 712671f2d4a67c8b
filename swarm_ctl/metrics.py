"""Performance metrics of the paper (Sec. V-A) plus formation metrics — pure numpy, vectorised.

Every function accepts arbitrary leading dimensions (time T, vehicles N, …) as its docstring says.
Angles are radians; the per-camera view angle defaults to 80° (the paper's "maximum view angle for
each camera", equal to the horizontal FOV of Table 1's camera).

Normalised camera-view errors (paper)::

    e_x = |u − c_u| / c_u,   e_y = |v − c_v| / c_v,   e_z = |‖p_q/c‖ − d_q| / d_q,   e_a = e_x · e_y

(the paper prints ``e_z = ‖p_q/c‖ / d_q``, which is 1, not 0, at the desired range and contradicts its
own ``e_z ∈ (0, 1)``; we use the evident intent ``|‖p_q/c‖ − d_q| / d_q``).

View angles: UAV i sees the target from the horizontal bearing ``φ_i = atan2(E_i − E_q, N_i − N_q)``
(measured at the target).  Its camera covers the sector ``[φ_i − 40°, φ_i + 40°]`` of the target's
surroundings.  *Total* view angle = Σ_i 80° = N·80°; *effective* (non-overlapping) view angle =
measure of the union of the sectors on the circle (≤ 360°).

Bad input (wrong shapes, non-finite values, non-positive distances) raises
:class:`~swarm_ctl.errors.GeometryError` (a ``ValueError``) naming the argument.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from swarm_ctl.errors import GeometryError
from swarm_ctl.geometry.camera import PinholeCamera

#: The paper's per-camera view angle (80°), radians.
CAMERA_VIEW_ANGLE_RAD = math.radians(80.0)


def _arr(name: str, value, last: int | None = None, min_ndim: int = 0) -> np.ndarray:
    a = np.asarray(value, dtype=float)
    if a.ndim < min_ndim:
        raise GeometryError(f"{name} must have at least {min_ndim} dimension(s), got shape {a.shape}")
    if last is not None and (a.ndim == 0 or a.shape[-1] != last):
        raise GeometryError(f"{name} must have shape (..., {last}), got {a.shape}")
    if not np.isfinite(a).all():
        raise GeometryError(f"{name} must be finite")
    return a


def _positive(name: str, value: float) -> float:
    v = float(value)
    if not (math.isfinite(v) and v > 0):
        raise GeometryError(f"{name} must be positive and finite, got {value!r}")
    return v


# --- normalised camera-view errors ------------------------------------------------------------------
def image_errors(uv_px, camera: PinholeCamera) -> tuple[np.ndarray, np.ndarray]:
    """``(e_x, e_y) = (|u − c_u| / c_u, |v − c_v| / c_v)`` for pixels ``uv_px`` (..., 2) -> two (...)."""
    uv = _arr("uv_px", uv_px, last=2)
    # e_x = |u − c_u| / c_u ;  e_y = |v − c_v| / c_v
    return np.abs(uv[..., 0] - camera.cu_px) / camera.cu_px, np.abs(uv[..., 1] - camera.cv_px) / camera.cv_px


def range_error(rel_pos_m, desired_distance_m: float) -> np.ndarray:
    """``e_z = |‖p_q/c‖ − d_q| / d_q`` for target-minus-camera vectors ``rel_pos_m`` (..., 3) -> (...).

    The paper prints ``‖p_q/c‖ / d_q`` (omitting "− d_q"); see the module docstring.
    """
    p = _arr("rel_pos_m", rel_pos_m, last=3)
    d_q = _positive("desired_distance_m", desired_distance_m)
    # e_z = |‖p_q/c‖ − d_q| / d_q
    return np.abs(np.linalg.norm(p, axis=-1) - d_q) / d_q


def error_area(e_x, e_y) -> np.ndarray:
    """``e_a = e_x · e_y`` (broadcast)."""
    return _arr("e_x", e_x) * _arr("e_y", e_y)


@dataclass(frozen=True, slots=True, eq=False)
class ViewErrors:
    """The paper's normalised errors, each of the same shape (...)."""

    e_x: np.ndarray
    e_y: np.ndarray
    e_z: np.ndarray
    e_a: np.ndarray


def view_errors(uv_px, rel_pos_m, camera: PinholeCamera, desired_distance_m: float) -> ViewErrors:
    """All four normalised errors from pixels (..., 2) and target-minus-camera vectors (..., 3)."""
    e_x, e_y = image_errors(uv_px, camera)
    e_z = range_error(rel_pos_m, desired_distance_m)
    return ViewErrors(e_x, e_y, e_z, e_x * e_y)


def converged_iteration(e_a_series, threshold: float = 1e-3) -> int | None:
    """First iteration ``t*`` such that ``max_i e_a[t, i] < threshold`` for every ``t ≥ t*``.

    ``e_a_series`` is (T, N) (or (T,) for one vehicle); a non-finite entry (e.g. NaN where a camera
    does not see the target) counts as not converged. Returns None if the last iteration is not
    below the threshold (never converged), 0 if it always was.
    """
    e = np.asarray(e_a_series, dtype=float)
    if e.ndim < 1:
        raise GeometryError(f"e_a_series must be (T,) or (T, N), got shape {e.shape}")
    if e.shape[0] == 0:
        return None
    worst = e.reshape(e.shape[0], -1).max(axis=1) if e.ndim > 1 else e  # NaN propagates: not converged
    with np.errstate(invalid="ignore"):
        bad = np.flatnonzero(~(worst < threshold))
    if bad.size == 0:
        return 0
    last_bad = int(bad[-1])
    return None if last_bad == e.shape[0] - 1 else last_bad + 1


# --- view angles ----------------------------------------------------------------------------------
def bearings_from_target(uav_pos_ned_m, target_pos_ned_m) -> np.ndarray:
    """``φ_i = atan2(E_i − E_q, N_i − N_q)`` (rad, in (−π, π]) of each UAV seen from the target.

    ``uav_pos_ned_m`` (..., N, 3), ``target_pos_ned_m`` (..., 3) -> (..., N).
    """
    p = _arr("uav_pos_ned_m", uav_pos_ned_m, last=3, min_ndim=2)
    q = _arr("target_pos_ned_m", target_pos_ned_m, last=3)
    d = p - q[..., None, :]
    return np.arctan2(d[..., 1], d[..., 0])


def total_view_angle_rad(n_cameras, view_angle_rad: float = CAMERA_VIEW_ANGLE_RAD) -> np.ndarray:
    """Total view angle ``N · 80°`` (rad). ``n_cameras``: an int array (...) of counts, or a boolean
    mask (..., N) of the cameras that see the target (counted along the last axis)."""
    n = np.asarray(n_cameras)
    count = n.sum(axis=-1) if n.dtype == bool else n.astype(float)
    if np.any(count < 0):
        raise GeometryError("n_cameras must be >= 0")
    return count * _positive("view_angle_rad", view_angle_rad)


def effective_view_angle_rad(bearings_rad, view_angle_rad: float = CAMERA_VIEW_ANGLE_RAD,
                             valid=None) -> np.ndarray:
    """Measure of ``⋃_i [φ_i − w/2, φ_i + w/2]`` on the circle (rad, ≤ 2π), ``w = view_angle_rad``.

    With the bearings sorted around the circle and ``g_i`` the N circular gaps between neighbours
    (Σ g_i = 2π), each gap leaves ``max(0, g_i − w)`` uncovered::

        A = 2π − Σ_i max(0, g_i − w)        (N ≥ 1;  A = 0 for N = 0)

    ``bearings_rad`` (..., N); ``valid`` (..., N) optional mask of the cameras that count (e.g. those
    that see the target). Returns (...).
    """
    phi = _arr("bearings_rad", bearings_rad, min_ndim=1)
    w = _positive("view_angle_rad", view_angle_rad)
    if phi.shape[-1] == 0:
        return np.zeros(phi.shape[:-1])
    any_valid = np.ones(phi.shape[:-1], dtype=bool)
    if valid is not None:
        m = np.broadcast_to(np.asarray(valid, dtype=bool), phi.shape)
        any_valid = m.any(axis=-1)
        # an excluded camera is replaced by a copy of a counted one: duplicates add nothing to a union
        first = np.take_along_axis(phi, np.argmax(m, axis=-1)[..., None], axis=-1)
        phi = np.where(m, phi, first)
    s = np.sort(np.mod(phi, 2.0 * np.pi), axis=-1)
    # g_i = φ_(i+1) − φ_(i), and the wrap-around gap 2π − φ_(N) + φ_(1)
    gaps = np.concatenate([np.diff(s, axis=-1), (2.0 * np.pi - s[..., -1] + s[..., 0])[..., None]], axis=-1)
    area = 2.0 * np.pi - np.maximum(gaps - w, 0.0).sum(axis=-1)
    area = np.clip(area, 0.0, 2.0 * np.pi)
    return np.where(any_valid, area, 0.0)


def angular_spacing_evenness(bearings_rad) -> np.ndarray:
    """Evenness of the UAVs around the target, 1 = evenly spaced, 0 = all on one bearing::

        E = 1 − Σ_i |g_i − 2π/N| / (4π (N − 1)/N)

    ``g_i`` are the circular gaps between sorted bearings (the denominator is the value of the sum
    when all bearings coincide). ``bearings_rad`` (..., N) -> (...); N = 1 gives 1.
    """
    phi = _arr("bearings_rad", bearings_rad, min_ndim=1)
    n = phi.shape[-1]
    if n <= 1:
        return np.ones(phi.shape[:-1])
    s = np.sort(np.mod(phi, 2.0 * np.pi), axis=-1)
    gaps = np.concatenate([np.diff(s, axis=-1), (2.0 * np.pi - s[..., -1] + s[..., 0])[..., None]], axis=-1)
    even = 2.0 * np.pi / n
    return 1.0 - np.abs(gaps - even).sum(axis=-1) / (4.0 * np.pi * (n - 1) / n)


# --- formation --------------------------------------------------------------------------------------
def pairwise_distances(pos_m) -> np.ndarray:
    """``D_ij = ‖r_i − r_j‖`` for positions (..., N, 3) -> (..., N, N)."""
    p = _arr("pos_m", pos_m, last=3, min_ndim=2)
    return np.linalg.norm(p[..., :, None, :] - p[..., None, :, :], axis=-1)


@dataclass(frozen=True, slots=True, eq=False)
class Spacing:
    """Inter-UAV spacing: ``min_m``, ``mean_m`` over pairs i < j (...), ``nearest_m`` per UAV (..., N).

    With fewer than two UAVs the values are +inf (no pair exists).
    """

    min_m: np.ndarray
    mean_m: np.ndarray
    nearest_m: np.ndarray


def spacing(pos_m, horizontal: bool = False) -> Spacing:
    """Min / mean pairwise distance and each UAV's nearest-neighbour distance (positions (..., N, 3));
    ``horizontal`` ignores the down component."""
    p = _arr("pos_m", pos_m, last=3, min_ndim=2)
    if horizontal:
        p = p * np.array([1.0, 1.0, 0.0])
    n = p.shape[-2]
    D = pairwise_distances(p)
    if n < 2:
        inf = np.full(p.shape[:-2], np.inf)
        return Spacing(inf, inf.copy(), np.full(p.shape[:-1], np.inf))
    iu = np.triu_indices(n, k=1)
    pairs = D[..., iu[0], iu[1]]
    nearest = np.where(np.eye(n, dtype=bool), np.inf, D).min(axis=-1)
    return Spacing(pairs.min(axis=-1), pairs.mean(axis=-1), nearest)


def speed_matching_error(uav_vel_m_s, target_vel_m_s, min_target_speed_m_s: float = 0.1) -> np.ndarray:
    """``|‖v_i‖ − ‖v_q‖| / max(‖v_q‖, v_min)`` per UAV.

    ``uav_vel_m_s`` (..., N, 3), ``target_vel_m_s`` (..., 3) -> (..., N).  The floor ``v_min``
    (``min_target_speed_m_s``) guards the ratio when the target stands still (it is then the UAV's
    speed in units of v_min).
    """
    v = _arr("uav_vel_m_s", uav_vel_m_s, last=3, min_ndim=2)
    vq = _arr("target_vel_m_s", target_vel_m_s, last=3)
    floor = _positive("min_target_speed_m_s", min_target_speed_m_s)
    sq = np.linalg.norm(vq, axis=-1)[..., None]
    return np.abs(np.linalg.norm(v, axis=-1) - sq) / np.maximum(sq, floor)
