"""One run's record: :class:`RunRecord`, the common per-step record of a closed-loop run.

Both the pure closed-loop simulation and the emulated demo are converted into it
(:mod:`swarm_ctl.report.converters`). Shapes (T steps, N vehicles)::

    t_s               (T,)        time since start (s)
    uav_pos_ned_m     (T, N, 3)   UAV (camera) positions, world NED (m)
    uav_vel_ned_m_s   (T, N, 3)   UAV velocities, NED (m/s)
    uav_yaw_rad       (T, N)      headings ψ (NED yaw, from north towards east = paper θz)
    target_pos_ned_m  (T, 3)      target position, NED (m): the truth (``info["target"] == "truth"``)
    target_vel_ned_m_s(T, 3)      target velocity, NED (m/s)    or an agent's estimate ("estimate")
    uv_px             (T, N, 2)   target pixel centre in each camera; NaN where unseen

Its metrics are in :mod:`swarm_ctl.report.summary`, its results directory in
:mod:`swarm_ctl.report.results_dir`, its figures in :mod:`swarm_ctl.report.plots`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from swarm_ctl.geometry.camera import PinholeCamera


class RunRecordError(ValueError):
    """A run record (or the data it is built from) is malformed; the message names the field."""


def _arr(name: str, value: Any, shape: tuple[int | None, ...], allow_nan: bool = False) -> np.ndarray:
    a = np.array(value, dtype=float)  # copy: the record owns its arrays
    if a.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, a.shape, strict=True)):
        want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
        raise RunRecordError(f"{name} must have shape {want}, got {a.shape}")
    bad = np.isinf(a) if allow_nan else ~np.isfinite(a)
    if np.any(bad):
        raise RunRecordError(f"{name} must be finite{' (NaN allowed)' if allow_nan else ''}")
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class RunRecord:
    """Per-step arrays of one closed-loop run (T steps, N vehicles); see the module docstring.

    ``camera`` and ``desired_distance_m`` (d_q) are what the metrics need; ``fov_deg`` is the view
    angle credited to each camera (the paper's 80°, :data:`swarm_ctl.metrics.CAMERA_VIEW_ANGLE_RAD`;
    ``None`` = the camera's horizontal FOV, 80.0002° for Table 1's intrinsics); ``info`` holds
    JSON-serialisable provenance (source, scenario, seed, mode, ...). Optional arrays: commanded
    velocity ``cmd_vel_ned_m_s`` (T, N, 3) and each vehicle's target estimate
    ``target_est_pos_ned_m`` (T, N, 3) (NaN allowed in both).
    """

    t_s: np.ndarray
    uav_pos_ned_m: np.ndarray
    uav_vel_ned_m_s: np.ndarray
    uav_yaw_rad: np.ndarray
    target_pos_ned_m: np.ndarray
    target_vel_ned_m_s: np.ndarray
    uv_px: np.ndarray
    dt_s: float
    camera: PinholeCamera = field(default_factory=PinholeCamera)
    desired_distance_m: float = 100.0
    fov_deg: float | None = 80.0
    info: Mapping[str, Any] = field(default_factory=dict)
    cmd_vel_ned_m_s: np.ndarray | None = None
    target_est_pos_ned_m: np.ndarray | None = None

    def __post_init__(self) -> None:
        t = _arr("t_s", self.t_s, (None,))
        if t.size == 0:
            raise RunRecordError("t_s must hold at least one step")
        if t.size > 1 and np.any(np.diff(t) <= 0):
            raise RunRecordError("t_s must be strictly increasing")
        T = t.size
        pos = _arr("uav_pos_ned_m", self.uav_pos_ned_m, (T, None, 3))
        N = pos.shape[1]
        if N == 0:
            raise RunRecordError("uav_pos_ned_m must hold at least one vehicle")
        sets = {
            "t_s": t,
            "uav_pos_ned_m": pos,
            "uav_vel_ned_m_s": _arr("uav_vel_ned_m_s", self.uav_vel_ned_m_s, (T, N, 3)),
            "uav_yaw_rad": _arr("uav_yaw_rad", self.uav_yaw_rad, (T, N)),
            "target_pos_ned_m": _arr("target_pos_ned_m", self.target_pos_ned_m, (T, 3)),
            "target_vel_ned_m_s": _arr("target_vel_ned_m_s", self.target_vel_ned_m_s, (T, 3)),
            "uv_px": _arr("uv_px", self.uv_px, (T, N, 2), allow_nan=True),
        }
        for name in ("cmd_vel_ned_m_s", "target_est_pos_ned_m"):
            if getattr(self, name) is not None:
                sets[name] = _arr(name, getattr(self, name), (T, N, 3), allow_nan=True)
        if not (math.isfinite(self.dt_s) and self.dt_s > 0):
            raise RunRecordError(f"dt_s must be positive and finite, got {self.dt_s!r}")
        if not (math.isfinite(self.desired_distance_m) and self.desired_distance_m > 0):
            raise RunRecordError(f"desired_distance_m must be positive, got {self.desired_distance_m!r}")
        fov = math.degrees(self.camera.hfov_rad) if self.fov_deg is None else float(self.fov_deg)
        if not (0 < fov <= 360):
            raise RunRecordError(f"fov_deg must be in (0, 360], got {fov!r}")
        sets["fov_deg"] = fov
        sets["dt_s"] = float(self.dt_s)
        sets["info"] = dict(self.info)
        for k, v in sets.items():
            object.__setattr__(self, k, v)

    @property
    def steps(self) -> int:
        return int(self.t_s.shape[0])

    @property
    def n_vehicles(self) -> int:
        return int(self.uav_pos_ned_m.shape[1])
