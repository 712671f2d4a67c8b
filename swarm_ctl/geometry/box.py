"""The target box through the pinhole camera: its corners and its bounding rectangle in N cameras.

1. The target is a box ``length × width × height`` standing on the ground (down from 0 to
   ``−height``), centred on the target position, its length along the target heading ψ_q.
2. Its 8 corners ``P_k`` go to the camera frame ``p_C = R_NCᵀ (P_k − c_N)`` with
   ``R_NC = rot_ned_from_camera(yaw_g, pitch_g)`` (earth-frame gimbal attitude) and are projected
   ``u = c_u + f_x X/Z``, ``v = c_v + f_y Y/Z``.  The bounding rectangle of the 8 pixels is the
   detector's box: ``[u_min, v_min] – [u_max, v_max]``.
3. In view ⇔ every corner is in front (``Z ≥ MIN_DEPTH_M``) and the rectangle centre lies inside
   the image; the rectangle is then clipped to the image.

Pure geometry (numpy): the emulator's synthetic camera (:mod:`sim_bridge.sensors.camera`, which adds
noise, misses and the wire encoding) and the report's measurement replay both use it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from swarm_ctl.geometry.camera import PinholeCamera
from swarm_ctl.geometry.frames import ned_to_camera, rot_ned_from_camera


def box_corners_ned(target_pos_ned_m, heading_rad: float, length_m: float, width_m: float,
                    height_m: float) -> np.ndarray:
    """The 8 corners (8, 3) of a box standing on the ground point ``target_pos_ned_m``.

    ``P = p_q + R_z(ψ) [±L/2, ±W/2, 0] + [0, 0, −{0, H}]`` (down is positive, so the top is at −H).
    """
    p = np.asarray(target_pos_ned_m, dtype=float).reshape(3)
    c, s = math.cos(heading_rad), math.sin(heading_rad)
    sx = np.array([1, 1, -1, -1, 1, 1, -1, -1], float) * 0.5 * length_m
    sy = np.array([1, -1, 1, -1, 1, -1, 1, -1], float) * 0.5 * width_m
    dz = np.array([0, 0, 0, 0, 1, 1, 1, 1], float) * -height_m
    return p + np.stack([c * sx - s * sy, s * sx + c * sy, dz], axis=1)


@dataclass(frozen=True)
class BoxProjection:
    """Noise-free projections for N cameras: ``valid`` (N,), ``top_left_px``/``bottom_right_px``
    (N, 2) of the clipped rectangle, ``centre_px`` (N, 2) its centre, ``depth_m`` (N,) range along the
    optical axis to the target position.  Rows with ``valid`` False are NaN."""

    valid: np.ndarray
    top_left_px: np.ndarray
    bottom_right_px: np.ndarray
    centre_px: np.ndarray
    depth_m: np.ndarray


def project_box(cam: PinholeCamera, cam_pos_ned_m, gimbal_yaw_rad, gimbal_pitch_rad, target_pos_ned_m,
                target_heading_rad: float = 0.0, box_lwh_m=(4.5, 1.8, 1.5)) -> BoxProjection:
    """Project the target box into N cameras (see the module docstring for the model).

    Shapes: ``cam_pos_ned_m`` (N, 3), ``gimbal_yaw_rad`` / ``gimbal_pitch_rad`` (N,) earth frame.
    """
    c = np.atleast_2d(np.asarray(cam_pos_ned_m, dtype=float))
    n = c.shape[0]
    yaw = np.broadcast_to(np.asarray(gimbal_yaw_rad, float), (n,))
    pitch = np.broadcast_to(np.asarray(gimbal_pitch_rad, float), (n,))
    R_NC = rot_ned_from_camera(yaw, pitch)                                   # (N, 3, 3)
    corners = box_corners_ned(target_pos_ned_m, target_heading_rad, *box_lwh_m)  # (8, 3)
    # p_C = R_NCᵀ (P − c)  for every (vehicle, corner)
    p_cam = ned_to_camera(corners[None, :, :], c[:, None, :], R_NC[:, None, :, :])  # (N, 8, 3)
    uv, ok = cam.project_many(p_cam)                                          # (N, 8, 2), (N, 8)
    all_front = ok.all(axis=1)
    uv_safe = np.where(all_front[:, None, None], uv, 0.0)
    lo = np.where(all_front[:, None], uv_safe.min(axis=1), np.nan)
    hi = np.where(all_front[:, None], uv_safe.max(axis=1), np.nan)
    centre = 0.5 * (lo + hi)
    valid = all_front & cam.in_fov(centre)
    size = np.array([cam.width_px, cam.height_px], float)
    lo_c = np.where(valid[:, None], np.clip(lo, 0.0, size), np.nan)
    hi_c = np.where(valid[:, None], np.clip(hi, 0.0, size), np.nan)
    depth = ned_to_camera(np.asarray(target_pos_ned_m, float).reshape(1, 3), c, R_NC)[:, 2]
    return BoxProjection(valid, lo_c, hi_c, cam.box_centre(lo_c, hi_c), np.where(valid, depth, np.nan))
