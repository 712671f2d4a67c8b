"""A group's stacked camera measurement and its per-camera gate (pure numpy): which detections of a
group the filter applies, and the rows, measurement and noise it applies them with.

Sigma points ``χ_j`` of the prior are projected into every camera ``k`` of the group
(:func:`~swarm_ctl.estimation.observation.project_sigma_points`). A camera with part of the spread
behind it is dropped (``depth_uncertain``; ``behind_camera`` when the mean is). The rest are stacked
with the ground prior's row: ``Z_j = [uv_1(χ_j), …, uv_K(χ_j), d(χ_j)]``, ``z = [z_1, …, z_K,
ground_down_m]``, ``R = diag(σ_px,k² …, σ_g²)``. Each camera is gated on the 2×2 diagonal block
``S_k`` of the joint innovation covariance (which equals the single-camera innovation covariance,
since R is block diagonal)::

    d²_k = (z_k − ẑ_k)ᵀ S_k⁻¹ (z_k − ẑ_k)  >  gate_chi2   ->  rejected ("gated")

The rows of the cameras that pass, and the ground row, are what the filter applies.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from swarm_ctl.config import EstimatorConfig
from swarm_ctl.estimation.fusion import camera_mahalanobis2, innovation
from swarm_ctl.estimation.observation import CameraObservation, project_sigma_points
from swarm_ctl.estimation.results import REASON_BEHIND_CAMERA, REASON_DEPTH_UNCERTAIN, REASON_GATED, Rejection
from swarm_ctl.geometry.camera import PinholeCamera

__all__ = ["GatedGroup", "gate_group", "measurement_sigmas"]


@dataclass(slots=True, eq=False)
class GatedGroup:
    """The outcome of :func:`gate_group`. ``accepted`` / ``rejected`` / ``d2`` are keyed by the
    caller's indices. ``cams`` holds the cameras whose whole spread is in front, in row order. The
    filter applies ``rows`` (empty: nothing to apply) of the innovation ``y``, its covariance ``S``
    and the cross covariance ``Pxz``, which cover every row. ``z`` and ``r_var`` are the stacked
    measurement and the diagonal of its noise."""

    accepted: list[int]
    rejected: list[Rejection]
    d2: dict[int, float]
    cams: list[CameraObservation]
    rows: list[int]
    z: np.ndarray | None = None
    r_var: np.ndarray | None = None
    y: np.ndarray | None = None
    S: np.ndarray | None = None
    Pxz: np.ndarray | None = None


def measurement_sigmas(uv_per_camera: Sequence[np.ndarray], sigmas: np.ndarray,
                       ground_prior: bool) -> np.ndarray:
    """The stacked measurement sigma points (2n + 1, m): every camera's pixels (2n + 1, 2), then the
    ground row (the sigma points' down coordinate) with the ground prior."""
    cols = list(uv_per_camera)
    if ground_prior:
        cols.append(sigmas[:, 2:3])
    return np.concatenate(cols, axis=1)


def gate_group(sigmas: np.ndarray, x: np.ndarray, group: Sequence[CameraObservation],
               indices: Sequence[int], cfg: EstimatorConfig, camera: PinholeCamera,
               det_offset_ned: np.ndarray, wm: np.ndarray, wc: np.ndarray) -> GatedGroup:
    """Project, stack and gate ``group`` (taken at the prior's time) against the prior's sigma points
    ``sigmas`` (2n + 1, n) and mean ``x`` (module doc)."""
    n_cam = len(group)
    rejected: list[Rejection] = []
    d2: dict[int, float] = {}
    if n_cam:
        # pixels (K, 2n + 1, 2) and in-front flags (K, 2n + 1) of every camera k and sigma point j
        uv, valid = project_sigma_points(sigmas, list(group), det_offset_ned, camera)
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
    if not cams and not cfg.ground_prior:
        return GatedGroup([], rejected, d2, [], [])

    Z = measurement_sigmas([uv[k] for k in cams], sigmas, cfg.ground_prior)
    z_parts = [group[k].uv_px for k in cams]
    r_diag = [np.full(2, (group[k].sigma_px or cfg.pixel_noise_px) ** 2) for k in cams]
    if cfg.ground_prior:
        z_parts.append(np.array([cfg.ground_down_m]))
        r_diag.append(np.array([cfg.ground_sigma_m**2]))
    z, r_var = np.concatenate(z_parts), np.concatenate(r_diag)
    y, S, Pxz = innovation(sigmas, x, Z, z, r_var, wm, wc)

    rows: list[int] = []
    accepted: list[int] = []
    for slot, k in enumerate(cams):
        dk = camera_mahalanobis2(S, y, slot)  # d² = y_kᵀ S_k⁻¹ y_k
        d2[indices[k]] = dk
        if dk > cfg.gate_chi2:
            rejected.append(Rejection(indices[k], REASON_GATED, f"d2={dk:.1f} > {cfg.gate_chi2}"))
        else:
            rows += [2 * slot, 2 * slot + 1]
            accepted.append(indices[k])
    if cfg.ground_prior:
        rows.append(Z.shape[1] - 1)
    return GatedGroup(accepted, rejected, d2, [group[k] for k in cams], rows, z, r_var, y, S, Pxz)
