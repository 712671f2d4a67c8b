"""Input checks of the control core's public functions (caller bugs raise :class:`GeometryError`)."""

from __future__ import annotations

import math

import numpy as np

from swarm_ctl.errors import GeometryError


def checked_array(name: str, value, shape: tuple[int, ...]) -> np.ndarray:
    """``value`` as a finite float array of ``shape``; raises :class:`GeometryError`."""
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise GeometryError(f"{name} must be numeric with shape {shape}, got {value!r}") from None
    if a.shape != shape:
        raise GeometryError(f"{name} must have shape {shape}, got {a.shape}")
    if not np.isfinite(a).all():
        raise GeometryError(f"{name} must be finite, got {a!r}")
    return a


def checked_number(name: str, value) -> float:
    """``value`` as a finite float; raises :class:`GeometryError`."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise GeometryError(f"{name} must be a real number, got {value!r}") from None
    if not math.isfinite(x):
        raise GeometryError(f"{name} must be finite, got {value!r}")
    return x


def finite_or_none(name: str, value, shape: tuple[int, ...]) -> np.ndarray | None:
    """``None`` for missing or non-finite *data*; raises on a wrong shape (a caller bug)."""
    if value is None:
        return None
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise GeometryError(f"{name} must be numeric with shape {shape}, got {value!r}") from None
    if a.shape != shape:
        raise GeometryError(f"{name} must have shape {shape}, got {a.shape}")
    return a if np.isfinite(a).all() else None
