"""Ground-truth log of an emulated run, the counterpart of the agents' step logs.

The emulator writes one JSON line per tick (e.g. per camera frame). The schema is what
:func:`swarm_ctl.report.converters.from_step_logs` reads through ``truth_path``::

    {"t_s": 12.3,                                  simulated time (the agents' time base)
     "target_pos_ned_m": [n, e, d], "target_vel_ned_m_s": [n, e, d],
     "vehicles": [{"pos_ned_m": [3], "vel_ned_m_s": [3], "yaw_rad": ψ,
                   "gimbal_yaw_rad": earth-frame gimbal yaw, "gimbal_pitch_rad": θ}, ...],
     "target_heading_rad": ψ_q, "target_box_lwh_m": [L, W, H]}   optional: the camera's target box

With the box (and heading; else the heading follows the target's velocity) the report measures
(u, v) on the box's noiseless bounding-rectangle centre, as the emulated camera does.

Vehicles are listed in the same order as the step logs passed to ``from_step_logs``; positions are
NED (m) about the common world origin. Non-finite values become ``null`` (strict JSON).

Use (the emulator side: two lines, nothing else to know)::

    truth = TruthLogger(run_dir / "truth.jsonl")
    truth.write(t, target.pos_ned_m, target.vel_ned_m_s, fleet.pos_ned_m, fleet.vel_ned_m_s,
                fleet.yaw_rad, fleet.gimbal_yaw_rad, fleet.gimbal_pitch_rad)
    ...
    truth.close()
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from swarm_ctl.agent.steplog import StepLogger


def _num(x: float) -> float | None:
    f = float(x)
    return round(f, 6) if math.isfinite(f) else None


def _vec(a) -> list[float | None]:
    return [_num(v) for v in np.asarray(a, dtype=float).reshape(-1)]


class TruthLogger:
    """Append-only JSON-lines writer of the emulator's ground truth (flushes every ``flush_every``)."""

    def __init__(self, path: str | Path, flush_every: int = 50) -> None:
        self._out = StepLogger(path, flush_every, append=False)
        self.path = self._out.path

    def write(self, t_s: float, target_pos_ned_m, target_vel_ned_m_s, pos_ned_m, vel_ned_m_s, yaw_rad,
              gimbal_yaw_rad, gimbal_pitch_rad, *, target_heading_rad: float | None = None,
              target_box_lwh_m=None) -> None:
        """One tick: target (3,) + (3,), vehicles (N, 3) + (N, 3) and angles (N,) in radians; optionally
        the target box's heading (rad) and (length, width, height) (m), written only when given."""
        pos = np.asarray(pos_ned_m, float).reshape(-1, 3)
        vel = np.asarray(vel_ned_m_s, float).reshape(-1, 3)
        n = pos.shape[0]
        yaw = np.broadcast_to(np.asarray(yaw_rad, float), (n,))
        gyaw = np.broadcast_to(np.asarray(gimbal_yaw_rad, float), (n,))
        gpitch = np.broadcast_to(np.asarray(gimbal_pitch_rad, float), (n,))
        if vel.shape != pos.shape:
            raise ValueError(f"vel_ned_m_s must have shape {pos.shape}, got {vel.shape}")
        row: dict[str, Any] = {
            "t_s": _num(t_s),
            "target_pos_ned_m": _vec(target_pos_ned_m),
            "target_vel_ned_m_s": _vec(target_vel_ned_m_s),
            "vehicles": [{"pos_ned_m": _vec(pos[i]), "vel_ned_m_s": _vec(vel[i]), "yaw_rad": _num(yaw[i]),
                          "gimbal_yaw_rad": _num(gyaw[i]), "gimbal_pitch_rad": _num(gpitch[i])}
                         for i in range(n)],
        }
        if target_heading_rad is not None:
            row["target_heading_rad"] = _num(target_heading_rad)
        if target_box_lwh_m is not None:
            row["target_box_lwh_m"] = _vec(target_box_lwh_m)
        self._out.write(row)

    def close(self) -> None:
        self._out.close()

    def __enter__(self) -> TruthLogger:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
