"""The estimator's observation models: a detection (:class:`CameraObservation`), the camera
measurement function on sigma points, detection rays (own and neighbours'), and the position
a set of detections gives on its own (the filter's initialisation).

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

A neighbour's detection ray, shared over the bus, is an observation of a virtual camera on that ray
(:func:`ray_observation`); the box centre is moved to the ground point with :func:`ground_point_pixel`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from swarm_ctl.errors import DegenerateGeometry, EstimatorError
from swarm_ctl.estimation.results import (
    REASON_FUTURE,
    REASON_NONFINITE,
    REASON_OUTSIDE_IMAGE,
    REASON_STALE,
    Rejection,
)
from swarm_ctl.geometry.camera import MIN_DEPTH_M, PinholeCamera
from swarm_ctl.geometry.frames import ned_to_camera

#: Initial horizontal position sigma at most this fraction of the distance to the nearest camera.
INIT_SIGMA_RANGE_FRACTION = 0.25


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



def project_sigma_points(sigmas: np.ndarray, group: Sequence[CameraObservation], det_offset_ned_m: np.ndarray,
                         camera: PinholeCamera) -> tuple[np.ndarray, np.ndarray]:
    """The measurement function on the sigma points ``X_j`` (2n + 1, n) for each camera ``k`` of ``group``::

        p_C = R_NC,kᵀ (X_j[:3] + δ − c_k),   z_kj = π(p_C)

    ``δ = det_offset_ned_m`` = detected − ground point (``[0, 0, −h]``).  Returns the pixels (K, 2n + 1, 2)
    and which of them are in front of the camera (K, 2n + 1).
    """
    if len(group) == 1:
        cam_pos, R_NC = group[0].cam_pos_ned_m[None], group[0].R_NC[None]
    else:
        cam_pos = np.stack([o.cam_pos_ned_m for o in group])  # (K, 3)
        R_NC = np.stack([o.R_NC for o in group])  # (K, 3, 3)
    # p_C = R_NCᵀ (p − c) for every camera k and sigma point j: (K, 13, 3)
    # the camera detects the point detection_height_m above the target's (ground) position
    p_det = sigmas[None, :, :3] + det_offset_ned_m
    p_cam = ned_to_camera(p_det, cam_pos[:, None, :], R_NC[:, None, :, :])
    return camera.project_many(p_cam)  # (K, 13, 2), (K, 13)


def position_from_observations(seq: Sequence[CameraObservation], camera: PinholeCamera,
                               det_offset_ned_m: np.ndarray, ground_down_m: float, ground_sigma_m: float,
                               init_pos_sigma_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The target's ground point ``p`` (3,) and its 1-σ (3,) from finite detections alone: one ->
    intersection of its ray with the plane of the detected point ``d = ground_down_m − h``; several ->
    least-squares intersection of their rays (``p = (Σ A_k)⁻¹ Σ A_k c_k``, ``A_k = I − r_k r_kᵀ``),
    falling back to the ground plane when the rays are nearly parallel.  The horizontal σ is at most
    :data:`INIT_SIGMA_RANGE_FRACTION` of the nearest camera's distance (≥ 0.5 m).

    Raises :class:`DegenerateGeometry` (``ray_misses_ground``) when no position can be formed.
    """
    rays = [observation_ray_ned(o, camera) for o in seq]
    sig_p = init_pos_sigma_m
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
            p = np.linalg.solve(A, b) - det_offset_ned_m
            depths = [float((p + det_offset_ned_m - o.cam_pos_ned_m) @ r)
                      for o, r in zip(seq, rays, strict=True)]
            if min(depths) < MIN_DEPTH_M:
                p = None
    if p is None:
        o, r = seq[0], rays[0]
        # c + s r with c_d + s r_d = ground_down_m
        if abs(r[2]) < 1e-9:
            raise DegenerateGeometry("ray_misses_ground", "detection ray is horizontal")
        s = (ground_down_m + det_offset_ned_m[2] - o.cam_pos_ned_m[2]) / r[2]
        if s < MIN_DEPTH_M:
            raise DegenerateGeometry("ray_misses_ground", "detection ray points away from the ground")
        p = o.cam_pos_ned_m + s * r - det_offset_ned_m
        sigmas[2] = ground_sigma_m
    # a close target: an init spread of init_pos_sigma_m would put sigma points behind the camera
    # (every later detection then 'depth_uncertain' and the filter never updates): cap the
    # horizontal sigma at INIT_SIGMA_RANGE_FRACTION of the nearest camera's distance
    dist = min(float(np.linalg.norm(p + det_offset_ned_m - o.cam_pos_ned_m)) for o in seq)
    sigmas[:2] = np.minimum(sigmas[:2], max(INIT_SIGMA_RANGE_FRACTION * dist, 0.5))
    return p, sigmas


def screen_observations(obs: Sequence[CameraObservation], t_s: float, stale_after_s: float,
                        camera: PinholeCamera, same_time_s: float) -> tuple[list[int], list[Rejection]]:
    """The indices of the usable detections (in their order) and a :class:`Rejection` for each other one:
    non-finite -> ``nonfinite``; ``t_s − obs.t_s > stale_after_s`` -> ``stale``; ``obs.t_s > t_s``
    (by more than ``same_time_s``) -> ``future``; pixel outside the image -> ``outside_image``."""
    good: list[int] = []
    rejected: list[Rejection] = []
    for i, o in enumerate(obs):
        if not o.finite():
            rejected.append(Rejection(i, REASON_NONFINITE))
        elif t_s - o.t_s > stale_after_s:
            rejected.append(Rejection(i, REASON_STALE, f"{t_s - o.t_s:.3f} s old"))
        elif o.t_s > t_s + same_time_s:
            rejected.append(Rejection(i, REASON_FUTURE, f"{o.t_s - t_s:.3f} s ahead"))
        elif not (0.0 <= o.uv_px[0] <= camera.width_px and 0.0 <= o.uv_px[1] <= camera.height_px):
            rejected.append(Rejection(i, REASON_OUTSIDE_IMAGE))
        else:
            good.append(i)
    return good, rejected


def time_groups(times_s: Sequence[float], indices: Sequence[int],
                same_time_s: float) -> list[tuple[float, list[int]]]:
    """``indices`` split into runs taken together (within ``same_time_s`` of the run's first) by
    their ``times_s[i]``: ``[(t_s, [i, …]), …]``, oldest first."""
    groups: list[tuple[float, list[int]]] = []
    for i in sorted(indices, key=lambda i: times_s[i]):
        if groups and times_s[i] - groups[-1][0] < same_time_s:
            groups[-1][1].append(i)
        else:
            groups.append((times_s[i], [i]))
    return groups
