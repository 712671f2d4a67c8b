"""Optional synthetic frames (640×480 by default) and their local transport to an image detector.

Rendering (:func:`render_frame`, pure numpy + OpenCV, through the shared pinhole model):

* every pixel ``(u, v)`` (pixel centres at integer coordinates, the convention of OpenCV's drawing
  functions) is a ray ``d_C = [(u − c_u)/f_x, (v − c_v)/f_y, 1]``, ``d_N = R_NC d_C``; rays with
  ``d_N,down > 0`` hit the ground plane ``down = 0`` at ``p = c + s d_N``, ``s = −c_down / d_N,down``;
* the ground texture is fixed in the world: a 10 m grey/green checkerboard, darker lines every 50 m
  and a per-cell brightness jitter (hash of the cell index), so camera motion is visible; rays that
  miss the ground are sky (light blue);
* the target box (same 8 corners as :mod:`sim_bridge.sensors.camera`) is drawn as the filled convex hull of
  its projected corners in pure red (BGR ``(0, 0, 255)``) — the texture contains no saturated red,
  so a colour threshold finds it.  Its bounding rectangle is the synthetic camera's rectangle.

Transport: rendered frames go to the agent's image-detector path over the UDP frame transport of
:mod:`swarm_ctl.wire.frames` (its wire format is documented there; ``render_port`` 5600 by
default — the port PX4 SITL uses for video). :func:`detect_red_target` is the reference
detector-side function (HSV threshold + contours).
"""

from __future__ import annotations

import logging

import cv2
import numpy as np

from swarm_ctl.geometry.box import box_corners_ned
from swarm_ctl.geometry.camera import MIN_DEPTH_M, PinholeCamera
from swarm_ctl.geometry.frames import ned_to_camera, rot_ned_from_camera

__all__ = ["render_frame", "detect_red_target", "TARGET_BGR"]

log = logging.getLogger(__name__)

TARGET_BGR = (0, 0, 255)
_SKY_BGR = np.array([235, 206, 170], np.uint8)
_CELL_M = 10.0
_LINE_M = 50.0


_RAY_CACHE: dict[PinholeCamera, np.ndarray] = {}


def _rays(cam: PinholeCamera) -> np.ndarray:
    """Camera-frame ray directions (H·W, 3) for pixel centres at integer (u, v); cached per camera."""
    rays = _RAY_CACHE.get(cam)
    if rays is None:
        u, v = np.meshgrid(np.arange(cam.width_px, dtype=float), np.arange(cam.height_px, dtype=float))
        x12 = cam.normalized(np.stack([u.ravel(), v.ravel()], axis=1))
        rays = np.concatenate([x12, np.ones((x12.shape[0], 1))], axis=1).astype(np.float32)
        if len(_RAY_CACHE) > 8:
            _RAY_CACHE.clear()
        _RAY_CACHE[cam] = rays
    return rays


def _palette() -> np.ndarray:
    """Palette (83, 3) BGR: 2 checker tones × 41 jitter levels, then the line colour. No saturated red."""
    base_g = 120.0 + 40.0 * np.repeat([0.0, 1.0], 41) + np.tile(np.arange(41) - 20.0, 2)
    checker = np.repeat([0.0, 1.0], 41)
    cells = np.stack([0.75 * base_g, base_g, 0.70 * base_g + 10.0 * checker], axis=1)
    return np.clip(np.vstack([cells, [[50.0, 60.0, 50.0]]]), 0, 255).astype(np.uint8)


_PALETTE = _palette()


def ground_texture_bgr(north_m: np.ndarray, east_m: np.ndarray) -> np.ndarray:
    """World-fixed ground colour (…, 3) uint8: 10 m checkerboard with a per-cell brightness jitter
    (hash of the cell index) and dark lines every 50 m; no saturated red anywhere."""
    n = np.asarray(north_m, np.float32)
    e = np.asarray(east_m, np.float32)
    i = np.floor(n * np.float32(1.0 / _CELL_M)).astype(np.int32)
    j = np.floor(e * np.float32(1.0 / _CELL_M)).astype(np.int32)
    idx = ((i + j) & 1) * 41 + (((i * 7919) ^ (j * 104729)) & 0x7FFFFFFF) % 41
    fn = np.mod(n, np.float32(_LINE_M))
    fe = np.mod(e, np.float32(_LINE_M))
    half = np.float32(0.6)
    top = np.float32(_LINE_M) - half
    line = (fn < half) | (fn > top) | (fe < half) | (fe > top)
    idx[line] = 82
    return _PALETTE[idx]


def render_frame(cam: PinholeCamera, cam_pos_ned_m, gimbal_yaw_rad: float, gimbal_pitch_rad: float,
                 target_pos_ned_m, target_heading_rad: float = 0.0, box_lwh_m=(4.5, 1.8, 1.5)) -> np.ndarray:
    """Render one BGR frame (H, W, 3) uint8 of the textured ground and the red target box."""
    c = np.asarray(cam_pos_ned_m, float).reshape(3)
    R_NC = rot_ned_from_camera(float(gimbal_yaw_rad), float(gimbal_pitch_rad))
    d = _rays(cam) @ R_NC.T.astype(np.float32)               # d_N = R_NC d_C  (H·W, 3)
    down = d[:, 2]
    hit = down > np.float32(1e-6)
    s = np.float32(-c[2]) / np.where(hit, down, np.float32(1.0))  # s = −c_down / d_down
    hit &= s > 0
    n = np.float32(c[0]) + s * d[:, 0]
    e = np.float32(c[1]) + s * d[:, 1]
    img = np.where(hit[:, None], ground_texture_bgr(np.where(hit, n, 0), np.where(hit, e, 0)), _SKY_BGR)
    img = np.ascontiguousarray(img.reshape(cam.height_px, cam.width_px, 3), dtype=np.uint8)
    corners = box_corners_ned(target_pos_ned_m, target_heading_rad, *box_lwh_m)
    p_cam = ned_to_camera(corners, c, R_NC)
    if np.all(p_cam[:, 2] >= MIN_DEPTH_M):
        uv = cam.project(p_cam)
        if np.all(np.abs(uv) < 1e5):
            shift = 4  # sub-pixel vertices: 4 fractional bits
            hull = cv2.convexHull(np.round(uv * (1 << shift)).astype(np.int32))
            cv2.fillConvexPoly(img, hull, TARGET_BGR, lineType=cv2.LINE_8, shift=shift)
    return img


def detect_red_target(image_bgr: np.ndarray, min_area_px: int = 4) -> tuple[np.ndarray, np.ndarray] | None:
    """Reference detector: the largest saturated-red blob's bounding box, or None.

    HSV threshold (hue ≤ 10 or ≥ 170, S ≥ 120, V ≥ 100) -> external contours -> ``cv2.boundingRect``
    ``(x, y, w, h)`` -> continuous pinhole coordinates ``top_left = (x − ½, y − ½)``,
    ``bottom_right = (x + w − ½, y + h − ½)`` (pixel centres at integers).
    """
    hsv = cv2.cvtColor(image_bgr, cv2.COLOR_BGR2HSV)
    mask = cv2.inRange(hsv, (0, 120, 100), (10, 255, 255))
    mask |= cv2.inRange(hsv, (170, 120, 100), (180, 255, 255))
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    if not contours:
        return None
    best = max(contours, key=cv2.contourArea)
    x, y, w, h = cv2.boundingRect(best)
    if w * h < min_area_px:
        return None
    return np.array([x - 0.5, y - 0.5]), np.array([x + w - 0.5, y + h - 0.5])
