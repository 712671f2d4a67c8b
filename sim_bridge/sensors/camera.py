"""Synthetic camera: the target box through the shared pinhole model, as CAMERA_TRACKING_IMAGE_STATUS.

Uses :class:`swarm_ctl.geometry.camera.PinholeCamera` and :mod:`swarm_ctl.geometry.frames` (the one
camera model of the project).  Vectorised over N vehicles.

Measurement model (what the agent receives; steps 1–3 are the pure projection
:func:`swarm_ctl.geometry.box.project_box`):

1. The target is a box ``length × width × height`` standing on the ground (down from 0 to
   ``−height``), centred on the target position, its length along the target heading ψ_q.
2. Its 8 corners ``P_k`` go to the camera frame ``p_C = R_NCᵀ (P_k − c_N)`` with
   ``R_NC = rot_ned_from_camera(yaw_g, pitch_g)`` (earth-frame gimbal attitude) and are projected
   ``u = c_u + f_x X/Z``, ``v = c_v + f_y Y/Z``.  The bounding rectangle of the 8 pixels is the
   detector's box: ``[u_min, v_min] – [u_max, v_max]``.
3. In view ⇔ every corner is in front (``Z ≥ MIN_DEPTH_M``) and the rectangle centre lies inside
   the image; the rectangle is then clipped to the image.
4. Noise: the whole rectangle is shifted by ``n ~ N(0, σ² I₂)`` px (σ = ``pixel_noise_px``), so its
   centre has σ per axis; a detection is dropped with ``miss_probability``; none inside an occlusion
   window.

**The agent's measurement is the (clipped) rectangle centre**, ``((u_min+u_max)/2, (v_min+v_max)/2)``,
which is *not* exactly the projection of the target position (the box centre is ``height/2`` above
the ground point, and perspective shifts the rectangle centre).  For a point-size box
(``length = width = height = 0``) it is the pinhole projection of the target position exactly.

Wire encoding (:func:`tracking_message`): CAMERA_TRACKING_IMAGE_STATUS (275), tracking_status ACTIVE,
tracking_mode RECTANGLE, target_data IN_STATUS, ``rec_top_x/y`` = top-left and ``rec_bottom_x/y`` =
bottom-right corners normalised to 0..1 with :meth:`PinholeCamera.to_unit`; ``point_x/y`` carry the
rectangle centre (a convenience; the spec defines them for POINT mode), ``radius`` NaN.
The runner sends it from component 100 (MAV_COMP_ID_CAMERA) of the vehicle's system id.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from swarm_ctl.geometry.box import project_box
from swarm_ctl.geometry.camera import PinholeCamera

__all__ = [
    "Detection", "SyntheticCamera",
    "tracking_message", "camera_information_fields", "camera_information_message",
    "MAV_COMP_ID_CAMERA",
]

MAV_COMP_ID_CAMERA = mavlink.MAV_COMP_ID_CAMERA  # 100


@dataclass(frozen=True, slots=True)
class Detection:
    """One detection with the fields of CAMERA_TRACKING_IMAGE_STATUS (normalised 0..1, NaN = unknown).

    ``centre_px`` / ``top_left_px`` / ``bottom_right_px`` are the same rectangle in pixels.
    """

    system_id: int
    time_s: float
    tracking_status: int
    tracking_mode: int
    target_data: int
    point_x: float
    point_y: float
    radius: float
    rec_top_x: float
    rec_top_y: float
    rec_bottom_x: float
    rec_bottom_y: float
    centre_px: tuple[float, float]
    top_left_px: tuple[float, float]
    bottom_right_px: tuple[float, float]


class SyntheticCamera:
    """Detections for N vehicles with pixel noise, misses and scheduled occlusions.

    ``occlusions`` are ``(start_s, end_s, system_ids)`` triples (empty ids = all vehicles) on the
    target's motion clock ``t`` (no occlusion while ``t`` is NaN, i.e. before the target started).
    The generator is injected (pass ``scenario.rng('camera')``).
    """

    def __init__(self, cam: PinholeCamera, rng: np.random.Generator, *, box_lwh_m=(4.5, 1.8, 1.5),
                 pixel_noise_px: float = 0.0, miss_probability: float = 0.0,
                 occlusions: tuple[tuple[float, float, tuple[int, ...]], ...] = ()) -> None:
        self.cam = cam
        self.rng = rng
        self.box_lwh_m = tuple(float(x) for x in box_lwh_m)
        self.pixel_noise_px = float(pixel_noise_px)
        self.miss_probability = float(miss_probability)
        self.occlusions = tuple((float(a), float(b), tuple(ids)) for a, b, ids in occlusions)

    @classmethod
    def from_config(cls, cfg, rng: np.random.Generator) -> SyntheticCamera:
        """From a scenario ``camera`` section (:class:`sim_bridge.scenario.SimCameraConfig`)."""
        box = (cfg.box.length_m, cfg.box.width_m, cfg.box.height_m)
        return cls(cfg.intrinsics.model(), rng, box_lwh_m=box,
                   pixel_noise_px=cfg.pixel_noise_px, miss_probability=cfg.miss_probability,
                   occlusions=tuple((o.start_s, o.end_s, tuple(o.system_ids)) for o in cfg.occlusions))

    def occluded(self, system_ids, t_motion_s: float) -> np.ndarray:
        """(N,) True where an occlusion window covers vehicle ``system_ids[i]`` at motion time t."""
        ids = np.asarray(system_ids, int)
        out = np.zeros(ids.shape, bool)
        if not math.isfinite(t_motion_s):
            return out
        for a, b, who in self.occlusions:
            if a <= t_motion_s < b:
                out |= True if not who else np.isin(ids, who)
        return out

    def observe(self, time_s: float, system_ids, cam_pos_ned_m, gimbal_yaw_rad, gimbal_pitch_rad,
                target_pos_ned_m, target_heading_rad: float = 0.0,
                t_motion_s: float = math.nan) -> list[Detection | None]:
        """Per-vehicle detections (None = nothing sent this frame: out of view, behind, missed, occluded)."""
        ids = np.atleast_1d(np.asarray(system_ids, int))
        if ids.size == 0:
            return []
        proj = project_box(self.cam, cam_pos_ned_m, gimbal_yaw_rad, gimbal_pitch_rad, target_pos_ned_m,
                           target_heading_rad, self.box_lwh_m)
        n = ids.shape[0]
        # draw the random numbers for every vehicle every frame: the stream does not depend on visibility
        noise = self.rng.standard_normal((n, 2)) * self.pixel_noise_px
        miss = self.rng.random(n) < self.miss_probability
        keep = proj.valid & ~miss & ~self.occluded(ids, t_motion_s)
        size = np.array([self.cam.width_px, self.cam.height_px], float)
        out: list[Detection | None] = []
        for i in range(n):
            if not keep[i]:
                out.append(None)
                continue
            lo = np.clip(proj.top_left_px[i] + noise[i], 0.0, size)
            hi = np.clip(proj.bottom_right_px[i] + noise[i], 0.0, size)
            out.append(make_detection(self.cam, int(ids[i]), time_s, lo, hi))
        return out


def make_detection(cam: PinholeCamera, system_id: int, time_s: float, top_left_px,
                   bottom_right_px) -> Detection:
    """A RECTANGLE-mode detection from pixel corners (normalised with ``cam.to_unit``)."""
    lo = np.asarray(top_left_px, float)
    hi = np.asarray(bottom_right_px, float)
    ctr = cam.box_centre(lo, hi)
    lo_u, hi_u, c_u = cam.to_unit(lo), cam.to_unit(hi), cam.to_unit(ctr)
    return Detection(
        system_id=system_id, time_s=float(time_s),
        tracking_status=mavlink.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE,
        tracking_mode=mavlink.CAMERA_TRACKING_MODE_RECTANGLE,
        target_data=mavlink.CAMERA_TRACKING_TARGET_DATA_IN_STATUS,
        point_x=float(c_u[0]), point_y=float(c_u[1]), radius=math.nan,
        rec_top_x=float(lo_u[0]), rec_top_y=float(lo_u[1]),
        rec_bottom_x=float(hi_u[0]), rec_bottom_y=float(hi_u[1]),
        centre_px=(float(ctr[0]), float(ctr[1])), top_left_px=(float(lo[0]), float(lo[1])),
        bottom_right_px=(float(hi[0]), float(hi[1])),
    )


def tracking_message(det: Detection) -> mavlink.MAVLink_camera_tracking_image_status_message:
    """CAMERA_TRACKING_IMAGE_STATUS (275) for one detection; pack it with a MAVLink whose
    ``srcSystem`` is the vehicle's system id and ``srcComponent`` = 100 (MAV_COMP_ID_CAMERA)."""
    return mavlink.MAVLink_camera_tracking_image_status_message(
        det.tracking_status, det.tracking_mode, det.target_data, det.point_x, det.point_y, det.radius,
        det.rec_top_x, det.rec_top_y, det.rec_bottom_x, det.rec_bottom_y, 0)


def _name(text: str) -> list[int]:
    b = text.encode()[:32]
    return list(b) + [0] * (32 - len(b))


def camera_information_fields(cam: PinholeCamera, sensor_width_mm: float = 6.4,
                              time_boot_ms: int = 0, has_video: bool = False) -> dict[str, Any]:
    """CAMERA_INFORMATION (259) fields for the pinhole intrinsics.

    Square pixels of pitch ``w_mm / W``: ``focal_length = f_x · w_mm / W`` (mm),
    ``sensor_size_h = w_mm``, ``sensor_size_v = H · w_mm / W``; resolution W × H.
    A receiver recovers ``f_x = focal_length · resolution_h / sensor_size_h``.
    ``flags`` = CAMERA_CAP_FLAGS_HAS_TRACKING_RECTANGLE (| HAS_VIDEO_STREAM with a video stream).
    """
    flags = mavlink.CAMERA_CAP_FLAGS_HAS_TRACKING_RECTANGLE
    if has_video:
        flags |= mavlink.CAMERA_CAP_FLAGS_HAS_VIDEO_STREAM
    pitch_mm = sensor_width_mm / cam.width_px
    return dict(
        time_boot_ms=int(time_boot_ms), vendor_name=_name("swarm-ctl"),
        model_name=_name("sim_bridge pinhole"),
        firmware_version=0, focal_length=float(cam.fx_px * pitch_mm), sensor_size_h=float(sensor_width_mm),
        sensor_size_v=float(cam.height_px * pitch_mm), resolution_h=int(cam.width_px),
        resolution_v=int(cam.height_px), lens_id=0,
        flags=int(flags), cam_definition_version=0,
        cam_definition_uri=b"", gimbal_device_id=0, camera_device_id=0,
    )


def camera_information_message(cam: PinholeCamera, sensor_width_mm: float = 6.4,
                               time_boot_ms: int = 0,
                               has_video: bool = False) -> mavlink.MAVLink_camera_information_message:
    """The CAMERA_INFORMATION message object (answer to MAV_CMD_REQUEST_MESSAGE param1 = 259)."""
    fields = camera_information_fields(cam, sensor_width_mm, time_boot_ms, has_video)
    return mavlink.MAVLink_camera_information_message(**fields)


def video_stream_information_message(
    cam: PinholeCamera, uri: str, rate_hz: float, bitrate_bps: int = 2_000_000, h264: bool = True
) -> mavlink.MAVLink_video_stream_information_message:
    """VIDEO_STREAM_INFORMATION (269) of the camera's one stream, as camera managers announce it:
    MPEG-TS over UDP, running, at the camera's resolution, rate and horizontal field of view; encoding
    H.264, or UNKNOWN for the MPEG-4 Part 2 fallback (MAVLink has no value for it)."""
    hfov_deg = math.degrees(2.0 * math.atan(cam.width_px / (2.0 * cam.fx_px)))
    return mavlink.MAVLink_video_stream_information_message(
        stream_id=1, count=1, type=mavlink.VIDEO_STREAM_TYPE_MPEG_TS,
        flags=mavlink.VIDEO_STREAM_STATUS_FLAGS_RUNNING, framerate=float(rate_hz),
        resolution_h=int(cam.width_px), resolution_v=int(cam.height_px), bitrate=int(bitrate_bps),
        rotation=0, hfov=int(round(hfov_deg)), name=b"sim_bridge camera",
        uri=uri.encode()[:160],
        encoding=mavlink.VIDEO_STREAM_ENCODING_H264 if h264 else mavlink.VIDEO_STREAM_ENCODING_UNKNOWN)
