"""Per-step log: one JSON object per control tick per vehicle (``<log_dir>/<vehicle>.jsonl``).

Keys (units in the names): ``t_s`` (vehicle time), ``mode``, ``e_x``, ``e_y``, ``e_z``, ``e_a``
(the paper's normalised errors, ``null`` when the target is not predicted in view),
``cmd_vel_ned_m_s``, ``meas_vel_ned_m_s``, ``velocity_trim_ne_m_s`` (the part of the horizontal
command that is the velocity trim, swarm_ctl.control.velocity_trim), ``accel_ff_ne_m_s2`` (the
acceleration feed-forward sent with it, swarm_ctl.control.accel_feedforward; ``null`` when off),
``pos_ned_m``, ``yaw_rate_cmd_rad_s``,
``gimbal_pitch_rad``, ``target_pos_ned_m``, ``target_vel_ned_m_s``, ``target_cov_trace``,
``detected`` (own detection this tick), ``neighbours`` (system ids within γ).
NaN/inf become ``null`` so every line is strict JSON.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from swarm_ctl.geometry.frames import rot_ned_from_camera


def _num(f: float) -> float | None:
    return round(f, 6) if f - f == 0.0 else None  # f - f is NaN for NaN and ±inf


def _clean(x: Any) -> Any:
    if type(x) is float:  # the common cases first (one line per tick per vehicle)
        return round(x, 6) if x - x == 0.0 else None
    if isinstance(x, np.ndarray):
        if x.dtype.kind == "f" and x.ndim == 1:
            return [_num(v) for v in x.tolist()]
        return [_clean(v) for v in x.tolist()]
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, (float, np.floating)):
        f = float(x)
        return round(f, 6) if math.isfinite(f) else None
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


class StepLogger:
    """JSON-lines writer (appends unless ``append=False``); flushes every ``flush_every`` lines and
    on close. NaN/inf become ``null``."""

    def __init__(self, path: str | Path, flush_every: int = 10, *, append: bool = True) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = self.path.open("a" if append else "w", encoding="utf-8")
        self._n = 0
        self._flush_every = max(int(flush_every), 1)

    def write(self, record: dict[str, Any]) -> None:
        self._f.write(json.dumps({k: _clean(v) for k, v in record.items()}, separators=(",", ":")) + "\n")
        self._n += 1
        if self._n % self._flush_every == 0:
            self._f.flush()

    def close(self) -> None:
        if not self._f.closed:
            self._f.flush()
            self._f.close()


def read_steps(path: str | Path) -> list[dict[str, Any]]:
    """Read a step log back (for metrics, plots and tests)."""
    return [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]


def paper_errors(camera_cfg, camera, pos_ned_m, yaw_rad: float, pitch_rad: float, uv_px,
                 target_pos_ned_m, desired_distance_m: float) -> dict[str, float | None]:
    """Paper metrics: e_x = |u − c_u|/c_u, e_y = |v − c_v|/c_v, e_z = ‖p_q/c‖/d_q, e_a = e_x·e_y.

    ``uv_px`` None → the estimate's projection when it is in view; ``target_pos_ned_m`` None → no e_z.
    """
    uv = uv_px
    if uv is None and target_pos_ned_m is not None:
        p_cam = rot_ned_from_camera(yaw_rad, pitch_rad).T @ (target_pos_ned_m - pos_ned_m)
        uv_est, ok = camera.project_many(p_cam)
        uv = uv_est if bool(ok) and bool(camera.in_fov(uv_est)) else None
    out: dict[str, float | None] = {"e_x": None, "e_y": None, "e_z": None, "e_a": None}
    if uv is not None:
        ex = abs(float(uv[0]) - camera_cfg.cu_px) / camera_cfg.cu_px
        ey = abs(float(uv[1]) - camera_cfg.cv_px) / camera_cfg.cv_px
        out.update(e_x=ex, e_y=ey, e_a=ex * ey)
    if target_pos_ned_m is not None:
        out["e_z"] = float(np.linalg.norm(target_pos_ned_m - pos_ned_m)) / desired_distance_m
    return out
