"""Shared pieces of the target motions (:mod:`sim_bridge.world.target`, :mod:`sim_bridge.world.route`):
time arrays in, ``(pos_ned_m, vel_ned_m_s)`` out, on the ground plane."""

from __future__ import annotations

import numpy as np

from swarm_ctl.errors import GeometryError

__all__ = ["motion_times", "motion_output", "ne_to_ned", "origin_ned"]


def motion_times(t_s) -> tuple[np.ndarray, bool]:
    t = np.asarray(t_s, dtype=float)
    if not np.all(np.isfinite(t)):
        raise GeometryError(f"t_s must be finite, got {t_s!r}")
    return np.atleast_1d(t), t.ndim == 0


def motion_output(p: np.ndarray, v: np.ndarray, scalar: bool) -> tuple[np.ndarray, np.ndarray]:
    return (p[0], v[0]) if scalar else (p, v)


def ne_to_ned(n: np.ndarray, e: np.ndarray) -> np.ndarray:
    return np.stack([n, e, np.zeros_like(n)], axis=-1)


def origin_ned(start_ned_m) -> np.ndarray:
    p = np.asarray(start_ned_m, dtype=float).reshape(-1)
    if p.shape == (2,):
        p = np.array([p[0], p[1], 0.0])
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise GeometryError(f"start position must be finite (north, east[, down]), got {start_ned_m!r}")
    return p
