"""Camera mount (pure description): where the camera looks and which DOF the IBVS law actuates.

Two mounts PX4 vehicles really have (``camera.mount`` in the config; ``auto`` is resolved at run time
by :func:`resolve_auto` from whether the vehicle announces a gimbal):

* ``fixed``  — a levelled camera at a constant earth pitch θ₀ (``camera.pitch_deg``), yaw = the
  vehicle heading ψ: camera pose ``(ψ, θ₀)``; actuated ``q̇ = [v_N, v_E, v_D, ψ̇]``.
* ``gimbal`` — PX4's gimbal manager: the pose is the *measured* GIMBAL_DEVICE_ATTITUDE_STATUS
  ``(ψ_g, θ_g)`` (earth frame), never the commanded one; actuated ``q̇ = [v_N, v_E, v_D, ψ̇, θ̇]``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

MountKind = Literal["fixed", "gimbal"]

FIXED_DOF = ("v_n_m_s", "v_e_m_s", "v_d_m_s", "yaw_rate_rad_s")
GIMBAL_DOF = FIXED_DOF + ("gimbal_pitch_rate_rad_s",)


@dataclass(frozen=True, slots=True)
class MountModel:
    """One resolved mount. ``fixed_pitch_rad`` is used by ``fixed`` only."""

    kind: MountKind
    fixed_pitch_rad: float = math.radians(-30.0)

    @property
    def fixed_camera(self) -> bool:
        return self.kind == "fixed"

    @property
    def actuated(self) -> tuple[str, ...]:
        """Names of the actuated DOF, in the order of the robot Jacobian's columns."""
        return FIXED_DOF if self.fixed_camera else GIMBAL_DOF

    def camera_pose(self, vehicle_yaw_rad: float | None, gimbal_yaw_rad: float | None,
                    gimbal_pitch_rad: float | None) -> tuple[float, float] | None:
        """Camera earth ``(yaw, pitch)`` from *measurements*, or None when they are missing.

        fixed: ``(ψ, θ₀)``; gimbal: ``(ψ_g, θ_g)`` (``ψ_g`` missing → the heading, as PX4 reports a
        pitch-only gimbal's yaw relative to the vehicle as 0).
        """
        if self.fixed_camera:
            return None if vehicle_yaw_rad is None else (float(vehicle_yaw_rad), self.fixed_pitch_rad)
        if gimbal_pitch_rad is None:
            return None
        yaw = gimbal_yaw_rad if gimbal_yaw_rad is not None else vehicle_yaw_rad
        return None if yaw is None else (float(yaw), float(gimbal_pitch_rad))


def acts_on_mount(mounts, fixed_camera: bool) -> bool:
    """Whether a feature configured for ``mounts`` (e.g. ``("gimbal",)``) acts on a vehicle whose
    resolved camera is fixed (``fixed_camera``) or a gimbal."""
    kind: MountKind = "fixed" if fixed_camera else "gimbal"
    return kind in mounts


def resolve_auto(gimbal_heard: bool, waited_s: float, detect_s: float) -> MountKind | None:
    """``auto``: ``gimbal`` as soon as the vehicle announced one, ``fixed`` after ``detect_s`` without,
    None while still waiting."""
    if gimbal_heard:
        return "gimbal"
    return "fixed" if waited_s >= detect_s else None


#: :func:`gimbal_pitch_target` re-anchors an integrated target to the measured pitch beyond this
#: difference (the gimbal could not follow: rate limit, end of range, a reset)
GIMBAL_REANCHOR_RAD = math.radians(3.0)


def gimbal_pitch_target(measured_rad: float, rate_rad_s: float, dt_s: float, lo_rad: float, hi_rad: float,
                        prev_target_rad: float | None = None) -> float:
    """The gimbal pitch target one step ahead, clipped to ``[lo, hi]``::

        θ*_k = clip(b + θ̇ Δt, lo, hi),   b = θ*_{k−1}  if given and |θ*_{k−1} − θ_meas| ≤ 3°,  else θ_meas

    Stepping from the measured pitch (``prev_target_rad`` None) closes a position loop through the
    attitude status, which arrives at 10 Hz (up to 0.1 s stale): with a fast centring gain that delayed
    loop rings at the control rate's Nyquist frequency. Integrating the commanded rate from the previous
    target leaves the loop to the image, which is current."""
    base = measured_rad
    if prev_target_rad is not None and abs(prev_target_rad - measured_rad) <= GIMBAL_REANCHOR_RAD:
        base = prev_target_rad
    return float(min(max(base + rate_rad_s * dt_s, lo_rad), hi_rad))
