"""The IBVS gains: ViSP's adaptive gain and the per-row λ of the centring and depth rows."""

from __future__ import annotations

import math

from swarm_ctl.config import ControlConfig
from swarm_ctl.control.checks import checked_number
from swarm_ctl.errors import GeometryError


def adaptive_gain(err: float, lambda_inf: float, lambda_zero: float | None, slope: float) -> float:
    """ViSP's ``vpAdaptiveGain``: ``λ(x) = (λ₀ − λ∞) exp(−λ'₀ x / (λ₀ − λ∞)) + λ∞`` for ``x = err ≥ 0``.

    ``λ(0) = λ₀``, ``λ(∞) = λ∞``, ``−dλ/dx(0) = λ'₀``.  ``lambda_zero`` None or ≤ ``lambda_inf`` gives
    the constant ``λ∞`` (the paper's law).
    """
    x = checked_number("err", err)
    if x < 0:
        raise GeometryError(f"err must be >= 0, got {x}")
    if lambda_zero is None or lambda_zero <= lambda_inf:
        return float(lambda_inf)
    dl = lambda_zero - lambda_inf
    return float(dl * math.exp(-slope * x / dl) + lambda_inf)


def centring_lambda(control: ControlConfig, fixed_camera: bool = True) -> float:
    """λ₁ of the centring rows: with a gimbal ``control.gimbal_centring_gain`` if set, else
    ``control.centring_gain`` if set, else ``control.lambda_gain``.

    Per-row gains keep the exponential decay per feature, ``ė_i = −λ_i e_i`` with
    ``Λ = diag(λ₁, λ₁, λ₂)``; unsaturated, a target-velocity error δv (m/s, across the line of sight)
    leaves a steady centring error ``e ≈ δv / (λ₁ Z)`` — λ₁ = 2 halves it — while the depth row keeps
    λ₂ = ``lambda_gain`` (its correction is flown through the vehicle's lagging velocity loop).
    """
    if not fixed_camera and control.gimbal_centring_gain is not None:
        return float(control.gimbal_centring_gain)
    return control.lambda_gain if control.centring_gain is None else float(control.centring_gain)


def depth_lambda(control: ControlConfig, fixed_camera: bool = True) -> float:
    """λ₂ of the depth row: ``control.gimbal_lambda_gain`` with a gimbal if set, else ``lambda_gain``."""
    if not fixed_camera and control.gimbal_lambda_gain is not None:
        return float(control.gimbal_lambda_gain)
    return control.lambda_gain
