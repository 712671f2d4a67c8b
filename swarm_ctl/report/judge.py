"""Judge: the Follow-Me comparison (issue 10) recomputed from ground truth on the GCS link.

What it measures, the way the issue's table was measured — over one lap, pooled over the vehicles:

* **centring** ``c = max(e_x, e_y)`` with ``(e_x, e_y)`` from :func:`swarm_ctl.metrics.image_errors`
  of the target's *true* position projected into each camera (median / p95 pooled; p95 of the worst
  vehicle per instant, ``max_i c_i(t)``). A target behind a camera counts as ``c = BEHIND``;
* **slant-range error** ``|‖p_q − p_i‖ − d_q|`` (m), median / p95 pooled;
* **form-up time**: from mission start to the first instant from which, for ``hold_s``, every
  vehicle has ``c < 0.05`` and ``|‖p_q − p_i‖ − d_q| ≤ 10 m`` and the effective view angle
  (:func:`swarm_ctl.metrics.effective_view_angle_rad` over the cameras that see the target) is
  ≥ 99 % of ``min(360°, N·80°)``;
* **coverage over the lap**: the fraction of the lap with that coverage, and its minimum;
* **time in formation**: the fraction of the lap meeting all three form-up criteria at once;
* **minimum separation**: the closest any two vehicles came during the lap (m).

The *lap* is ``lap_s`` (60 s) from the form-up instant (from ``window_start_s`` after mission start
if given, or when the swarm never formed up).

Inputs are a :class:`Track` (uniform time grid, NED about one origin) built from a *recording*
(:mod:`swarm_ctl.report.recorder`) of each vehicle's GLOBAL_POSITION_INT / ATTITUDE /
GIMBAL_DEVICE_ATTITUDE_STATUS and the target system's GLOBAL_POSITION_INT, all converted through
geodetic coordinates (vehicles may have different local origins, as on real PX4).

Camera models (:class:`CameraMount`): ``fixed`` — levelled camera at ``pitch_deg`` (−30°: 30°
depression), yaw = the vehicle's heading; ``body`` — rigidly mounted at ``pitch_deg`` in the body
frame (the vehicle's roll and pitch tilt it); ``gimbal`` — the attitude the gimbal reports
(GIMBAL_DEVICE_ATTITUDE_STATUS; its yaw is body-relative unless the earth-frame flag is set).

Pure numpy, no I/O: the recording is read into a :class:`Track` by
:mod:`swarm_ctl.report.judge_recording`; the result's table is :mod:`swarm_ctl.report.judge_table`.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from swarm_ctl.errors import GeometryError
from swarm_ctl.geometry.camera import PinholeCamera
from swarm_ctl.geometry.frames import (
    R_GC,
    ned_to_camera,
    rot_from_quat_wxyz,
    rot_ned_from_body,
    rot_ned_from_camera,
)
from swarm_ctl.metrics import (
    CAMERA_VIEW_ANGLE_RAD,
    bearings_from_target,
    effective_view_angle_rad,
    image_errors,
    spacing,
)

#: centring value of a target behind the camera (larger than any in-image error, finite for percentiles)
BEHIND = 10.0

#: PX4 Follow-Me on real PX4 SITL, the issue's reference column (GPS truth), and the goal column.
FOLLOW_ME = {
    "centring_median": 0.019,
    "centring_p95": 0.049,
    "centring_worst_p95": None,
    "range_err_median_m": 1.9,
    "range_err_p95_m": 4.5,
    "formup_s": 37.0,
    "coverage_deg": 240.0,
}
GOAL = {
    "centring_median": 0.010,
    "centring_p95": 0.025,
    "centring_worst_p95": 0.035,
    "range_err_median_m": 0.5,
    "range_err_p95_m": 2.0,
    "formup_s": 25.0,
    "coverage_deg": 240.0,
}


class JudgeError(ValueError):
    """A recording or track the judge cannot score (names what is missing)."""


@dataclass(frozen=True)
class CameraMount:
    """How the camera sits: ``kind`` ∈ {fixed, body, gimbal}; ``pitch_deg`` for fixed/body (< 0 down)."""

    kind: str = "fixed"
    pitch_deg: float = -30.0

    def __post_init__(self) -> None:
        if self.kind not in ("fixed", "body", "gimbal"):
            raise JudgeError(f"camera mount must be fixed, body or gimbal, got {self.kind!r}")
        if not math.isfinite(self.pitch_deg):
            raise JudgeError("camera pitch_deg must be finite")


@dataclass(frozen=True, eq=False)
class Track:
    """Ground truth on a uniform grid: ``t_s`` (T,) seconds since mission start, vehicles (T, N, …),
    target (T, 3). ``gimbal_q_wxyz`` (T, N, 4) NaN where no gimbal report; ``gimbal_earth_yaw`` (N,)."""

    t_s: np.ndarray
    pos_ned_m: np.ndarray
    yaw_rad: np.ndarray
    pitch_rad: np.ndarray
    roll_rad: np.ndarray
    target_pos_ned_m: np.ndarray
    gimbal_q_wxyz: np.ndarray | None = None
    gimbal_earth_yaw: np.ndarray | None = None
    system_ids: tuple[int, ...] = ()

    @property
    def n_vehicles(self) -> int:
        return int(self.pos_ned_m.shape[1])


@dataclass(frozen=True)
class JudgeResult:
    """The issue's four rows (plus context). Times in s since mission start; None = never / no data."""

    n_vehicles: int
    mount: str
    centring_median: float
    centring_p95: float
    centring_worst_p95: float
    range_err_median_m: float
    range_err_p95_m: float
    formup_s: float | None
    coverage_fraction: float
    coverage_min_deg: float
    coverage_ideal_deg: float
    lap_start_s: float
    lap_end_s: float
    in_view_fraction: float
    formed_fraction: float = math.nan
    min_separation_m: float = math.nan
    info: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


# --- pure metric functions --------------------------------------------------------------------------
def camera_rotations(track: Track, mount: CameraMount) -> np.ndarray:
    """``R_NC`` (T, N, 3, 3) for each vehicle and instant.

    fixed: ``R_NC = rot_ned_from_camera(ψ, θ_c)``; body: ``R_NC = R_NB(ψ, θ, φ) · Ry(θ_c) · R_GC``;
    gimbal: ``R_NC = R_NG(q) · R_GC`` with the reported quaternion, its yaw made earth-frame by adding
    ψ unless the device reports yaw in the earth frame.
    """
    yaw = track.yaw_rad
    pitch_c = math.radians(mount.pitch_deg)
    if mount.kind == "fixed":
        return rot_ned_from_camera(yaw, np.full_like(yaw, pitch_c))
    if mount.kind == "body":
        R_BC = rot_ned_from_body(0.0, pitch_c) @ R_GC
        return rot_ned_from_body(yaw, track.pitch_rad, track.roll_rad) @ R_BC
    q = track.gimbal_q_wxyz
    if q is None or not np.isfinite(q).any():
        raise JudgeError(
            "camera mount 'gimbal' needs GIMBAL_DEVICE_ATTITUDE_STATUS in the recording; none found"
        )
    ok = np.isfinite(q).all(axis=-1)
    q_safe = np.where(ok[..., None], q, np.array([1.0, 0.0, 0.0, 0.0]))
    R_G = rot_from_quat_wxyz(q_safe)
    earth = np.zeros(track.n_vehicles, bool) if track.gimbal_earth_yaw is None else track.gimbal_earth_yaw
    R_yaw = rot_ned_from_body(np.where(earth[None, :], 0.0, yaw))  # body-relative yaw → earth frame
    R = R_yaw @ R_G @ R_GC
    return np.where(ok[..., None, None], R, np.nan)


def centring_error(uv_px, in_front, camera: PinholeCamera) -> np.ndarray:
    """``c = max(e_x, e_y)`` (…) of pixels (…, 2); ``BEHIND`` where ``in_front`` is False or uv is NaN."""
    uv = np.asarray(uv_px, float)
    ok = np.asarray(in_front, bool) & np.isfinite(uv).all(axis=-1)
    e_x, e_y = image_errors(np.where(ok[..., None], uv, [camera.cu_px, camera.cv_px]), camera)
    return np.where(ok, np.maximum(e_x, e_y), BEHIND)


def project_truth(
    track: Track, R_NC: np.ndarray, camera: PinholeCamera
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``uv = π(R_NCᵀ (p_q − p_i))`` (T, N, 2), in-front mask (T, N), in-image mask (T, N)."""
    finite = np.isfinite(R_NC).all(axis=(-1, -2))
    R = np.where(finite[..., None, None], R_NC, np.eye(3))
    p_c = ned_to_camera(track.target_pos_ned_m[:, None, :], track.pos_ned_m, R)
    uv, valid = camera.project_many(p_c)
    valid = valid & finite
    return uv, valid, valid & camera.in_fov(uv)


def slant_range_error_m(pos_ned_m, target_pos_ned_m, desired_distance_m: float) -> np.ndarray:
    """``|‖p_q − p_i‖ − d_q|`` (m): vehicles (T, N, 3), target (T, 3) -> (T, N)."""
    d = np.asarray(target_pos_ned_m, float)[:, None, :] - np.asarray(pos_ned_m, float)
    return np.abs(np.linalg.norm(d, axis=-1) - float(desired_distance_m))


def coverage_deg(
    pos_ned_m, target_pos_ned_m, in_view, view_angle_rad: float = CAMERA_VIEW_ANGLE_RAD
) -> np.ndarray:
    """Effective view angle (T,) in degrees over the cameras that see the target (``in_view`` (T, N))."""
    phi = bearings_from_target(pos_ned_m, target_pos_ned_m)
    return np.degrees(effective_view_angle_rad(phi, view_angle_rad, valid=in_view))


def first_time_holding(t_s: np.ndarray, ok: np.ndarray, hold_s: float) -> float | None:
    """First ``t_k`` with ``ok`` true on every sample of ``[t_k, t_k + hold_s]`` (window must be recorded).

    ``e_k`` = first sample at or after ``t_k + hold_s``; ``f_k`` = first false sample at or after k;
    the answer is the first k with ``e_k < T`` and ``f_k > e_k``.
    """
    t = np.asarray(t_s, float)
    ok = np.asarray(ok, bool)
    n = t.size
    if n == 0:
        return None
    e = np.searchsorted(t, t + hold_s - 1e-9, side="left")
    f = np.where(ok, n, np.arange(n))
    f = np.minimum.accumulate(f[::-1])[::-1]
    idx = np.flatnonzero((e < n) & (f > e))
    return None if idx.size == 0 else float(t[idx[0]])


def judge_track(
    track: Track,
    camera: PinholeCamera,
    mount: CameraMount = CameraMount(),
    desired_distance_m: float = 100.0,
    lap_s: float = 60.0,
    hold_s: float = 2.0,
    centred_max: float = 0.05,
    range_tol_m: float = 10.0,
    coverage_ratio: float = 0.99,
    window_start_s: float | None = None,
    view_angle_rad: float = CAMERA_VIEW_ANGLE_RAD,
) -> JudgeResult:
    """Score a :class:`Track` (see the module docstring). Time 0 is mission start."""
    if track.t_s.size < 2:
        raise JudgeError("the track has fewer than two samples")
    R_NC = camera_rotations(track, mount)
    uv, in_front, in_view = project_truth(track, R_NC, camera)
    c = centring_error(uv, in_front, camera)
    r_err = slant_range_error_m(track.pos_ned_m, track.target_pos_ned_m, desired_distance_m)
    cov = coverage_deg(track.pos_ned_m, track.target_pos_ned_m, in_view, view_angle_rad)
    n = track.n_vehicles
    ideal = min(360.0, n * math.degrees(view_angle_rad))
    cov_ok = cov >= coverage_ratio * ideal
    formed = (c < centred_max).all(axis=1) & (r_err <= range_tol_m).all(axis=1) & cov_ok & (track.t_s >= 0)
    t_form = first_time_holding(track.t_s, formed, hold_s)
    start = window_start_s if window_start_s is not None else t_form
    if start is None:
        start = max(0.0, float(track.t_s[-1]) - lap_s)
    lap = (track.t_s >= start) & (track.t_s <= start + lap_s)
    if lap.sum() < 2:
        raise JudgeError(f"no samples in the lap window [{start:.1f}, {start + lap_s:.1f}] s")
    cl, rl = c[lap], r_err[lap]
    return JudgeResult(
        n_vehicles=n,
        mount=mount.kind,
        centring_median=float(np.median(cl)),
        centring_p95=float(np.percentile(cl, 95)),
        centring_worst_p95=float(np.percentile(cl.max(axis=1), 95)),
        range_err_median_m=float(np.median(rl)),
        range_err_p95_m=float(np.percentile(rl, 95)),
        formup_s=t_form,
        coverage_fraction=float(cov_ok[lap].mean()),
        coverage_min_deg=float(cov[lap].min()),
        coverage_ideal_deg=ideal,
        lap_start_s=float(start),
        lap_end_s=float(min(start + lap_s, track.t_s[lap][-1])),
        in_view_fraction=float(in_view[lap].mean()),
        formed_fraction=float(formed[lap].mean()),
        min_separation_m=float(spacing(track.pos_ned_m[lap]).min_m.min(initial=math.inf)),
        info={
            "hold_s": hold_s,
            "centred_max": centred_max,
            "range_tol_m": range_tol_m,
            "desired_distance_m": desired_distance_m,
            "lap_s": lap_s,
            "pitch_deg": mount.pitch_deg,
            "lap_complete": bool(track.t_s[-1] >= start + lap_s - 0.5),
        },
    )


__all__ = [
    "BEHIND",
    "FOLLOW_ME",
    "GOAL",
    "CameraMount",
    "GeometryError",
    "JudgeError",
    "JudgeResult",
    "Track",
    "camera_rotations",
    "centring_error",
    "coverage_deg",
    "first_time_holding",
    "judge_track",
    "project_truth",
    "slant_range_error_m",
]
