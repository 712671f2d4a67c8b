"""Pinhole camera model shared by the controller, the estimator and the emulator's synthetic camera.

Camera frame C: x right, y down, z along the optical axis (see :mod:`swarm_ctl.geometry.frames`).
Pixels: u to the right, v down, origin at the top-left corner of the image.

Projection of a point ``p_C = [X, Y, Z]`` (m), ``Z > 0``::

    x1 = X / Z,  x2 = Y / Z                 (normalised image coordinates, the paper's x1, x2)
    u  = c_u + f_x · x1,  v = c_v + f_y · x2 (pixels)

Defaults are the paper's Table 1: 640×480 px, c = (320.5, 240.5) px, f = 381.36 px, which gives an
80.0° horizontal field of view (``2·atan(320 / 381.36)``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from swarm_ctl.errors import DegenerateGeometry, GeometryError

#: Points closer than this along the optical axis are treated as degenerate (Z -> 0).
MIN_DEPTH_M = 1e-3


@dataclass(frozen=True, slots=True)
class PinholeCamera:
    """Intrinsics of an ideal pinhole camera (no distortion). All lengths in pixels."""

    width_px: int = 640
    height_px: int = 480
    cu_px: float = 320.5
    cv_px: float = 240.5
    fx_px: float = 381.36
    fy_px: float = 381.36

    def __post_init__(self) -> None:
        for name in ("width_px", "height_px", "fx_px", "fy_px"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise GeometryError(f"{name} must be a positive finite number, got {value!r}")
        for name in ("cu_px", "cv_px"):
            if not math.isfinite(getattr(self, name)):
                raise GeometryError(f"{name} must be finite, got {getattr(self, name)!r}")

    @property
    def hfov_rad(self) -> float:
        """Horizontal field of view ``2·atan(W / (2 f_x))``."""
        return 2.0 * math.atan(self.width_px / (2.0 * self.fx_px))

    @property
    def vfov_rad(self) -> float:
        """Vertical field of view ``2·atan(H / (2 f_y))``."""
        return 2.0 * math.atan(self.height_px / (2.0 * self.fy_px))

    # --- projection -------------------------------------------------------------------------
    def project(self, p_cam_m) -> np.ndarray:
        """``[u, v] = [c_u + f_x X/Z, c_v + f_y Y/Z]`` for ``p_cam_m`` of shape (..., 3).

        Raises :class:`DegenerateGeometry` (``reason='behind_camera'``) if any ``Z < MIN_DEPTH_M``.
        """
        uv, valid = self.project_many(p_cam_m)
        if not np.all(valid):
            raise DegenerateGeometry("behind_camera", f"point depth Z must be >= {MIN_DEPTH_M} m")
        return uv

    def project_many(self, p_cam_m) -> tuple[np.ndarray, np.ndarray]:
        """Vectorised, non-raising projection: returns ``(uv_px (..., 2), valid (...))``.

        ``valid`` is False where ``Z < MIN_DEPTH_M`` or the point is not finite; there ``uv`` is NaN.
        """
        p = np.asarray(p_cam_m, dtype=float)
        if p.shape[-1] != 3:
            raise GeometryError(f"p_cam_m must have shape (..., 3), got {p.shape}")
        z = p[..., 2]
        valid = np.isfinite(p).all(axis=-1) & (z >= MIN_DEPTH_M)
        safe_z = np.where(valid, z, 1.0)
        u = np.where(valid, self.cu_px + self.fx_px * p[..., 0] / safe_z, np.nan)
        v = np.where(valid, self.cv_px + self.fy_px * p[..., 1] / safe_z, np.nan)
        return np.stack([u, v], axis=-1), valid

    def unproject(self, uv_px, depth_m) -> np.ndarray:
        """``p_C = Z · [(u − c_u)/f_x, (v − c_v)/f_y, 1]`` for pixels (..., 2) and depth Z (...) > 0."""
        uv = np.asarray(uv_px, dtype=float)
        z = np.asarray(depth_m, dtype=float)
        if uv.shape[-1] != 2:
            raise GeometryError(f"uv_px must have shape (..., 2), got {uv.shape}")
        if np.any(~np.isfinite(z)) or np.any(z <= 0):
            raise GeometryError(f"depth_m must be positive and finite, got {depth_m!r}")
        x12 = self.normalized(uv)
        return np.concatenate(
            [x12 * z[..., None], np.broadcast_to(z[..., None], x12.shape[:-1] + (1,))], axis=-1
        )

    def normalized(self, uv_px) -> np.ndarray:
        """Pixels -> the paper's ``(x1, x2) = ((u − c_u)/f_x, (v − c_v)/f_y)``, shape (..., 2)."""
        uv = np.asarray(uv_px, dtype=float)
        if uv.shape[-1] != 2:
            raise GeometryError(f"uv_px must have shape (..., 2), got {uv.shape}")
        return np.stack(
            [(uv[..., 0] - self.cu_px) / self.fx_px, (uv[..., 1] - self.cv_px) / self.fy_px], axis=-1
        )

    def pixels(self, x12) -> np.ndarray:
        """Normalised ``(x1, x2)`` (..., 2) -> pixels ``(u, v)``."""
        x = np.asarray(x12, dtype=float)
        return np.stack([self.cu_px + self.fx_px * x[..., 0], self.cv_px + self.fy_px * x[..., 1]], axis=-1)

    def in_fov(self, uv_px) -> np.ndarray:
        """True where ``0 <= u <= W`` and ``0 <= v <= H`` (NaN -> False). Shape (...,)."""
        uv = np.asarray(uv_px, dtype=float)
        with np.errstate(invalid="ignore"):
            return (
                (uv[..., 0] >= 0)
                & (uv[..., 0] <= self.width_px)
                & (uv[..., 1] >= 0)
                & (uv[..., 1] <= self.height_px)
            )

    def sees(self, p_cam_m) -> np.ndarray:
        """True where the camera-frame point is in front of the camera and projects inside the image."""
        uv, valid = self.project_many(p_cam_m)
        return valid & self.in_fov(uv)

    # --- bounding boxes and MAVLink's normalised image coordinates -----------------------------
    @staticmethod
    def box_centre(top_left_px, bottom_right_px) -> np.ndarray:
        """Centre ``((u0 + u1)/2, (v0 + v1)/2)`` of a bounding box given by two corners (..., 2)."""
        a = np.asarray(top_left_px, dtype=float)
        b = np.asarray(bottom_right_px, dtype=float)
        return 0.5 * (a + b)

    def to_unit(self, uv_px) -> np.ndarray:
        """Pixels -> MAVLink's normalised image coordinates ``(u/W, v/H)`` in [0, 1] (CAMERA_TRACKING_*)."""
        uv = np.asarray(uv_px, dtype=float)
        return np.stack([uv[..., 0] / self.width_px, uv[..., 1] / self.height_px], axis=-1)

    def from_unit(self, uv_unit) -> np.ndarray:
        """MAVLink's normalised image coordinates ``(x, y)`` in [0, 1] -> pixels ``(x·W, y·H)``."""
        uv = np.asarray(uv_unit, dtype=float)
        return np.stack([uv[..., 0] * self.width_px, uv[..., 1] * self.height_px], axis=-1)
