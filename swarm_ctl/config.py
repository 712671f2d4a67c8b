"""Typed, validated configuration: one schema, defaults = the paper's Table 1.

Units are in the key names (``_m``, ``_m_s``, ``_deg``, ``_hz``); degrees appear only here and in
display — :meth:`ControlConfig` users convert with the ``*_rad`` properties.  Errors raised by
:func:`load_yaml` / :func:`validate` are :class:`~swarm_ctl.errors.ConfigError` naming the dotted field.

Sections (edit with small targeted changes; every section is frozen and forbids unknown keys):

* ``camera``     pinhole intrinsics (Table 1)
* ``control``    IBVS gain λ, desired range d_q, Δt, task mode, secondary tasks
* ``swarm``      predator–prey gain k, spacing d_U, neighbour range γ, minimum separation
* ``limits``     speed / rate limits applied by saturation
* ``estimator``  UKF noise and gating parameters
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from swarm_ctl.errors import ConfigError
from swarm_ctl.geometry.camera import PinholeCamera


class _Section(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


class CameraConfig(_Section):
    """Pinhole intrinsics; defaults are the paper's Table 1 (80° horizontal FOV)."""

    width_px: int = Field(640, gt=0)
    height_px: int = Field(480, gt=0)
    cu_px: float = 320.5
    cv_px: float = 240.5
    fx_px: float = Field(381.36, gt=0)
    fy_px: float = Field(381.36, gt=0)

    def model(self) -> PinholeCamera:
        return PinholeCamera(self.width_px, self.height_px, self.cu_px, self.cv_px, self.fx_px, self.fy_px)


class ControlConfig(_Section):
    """IBVS law ``q̇ = −λ (L_e J)⁺ e + q̇_ff`` (+ secondary tasks) sampled every ``dt_s``."""

    lambda_gain: float = Field(1.0, gt=0, description="λ, 1/s")
    desired_distance_m: float = Field(100.0, gt=0, description="d_q")
    dt_s: float = Field(0.1, gt=0, le=1.0, description="Δt")
    mode: Literal["nullspace", "paper"] = Field(
        "nullspace", description="'paper': plain sum V_c = −λL⁺e + V_q + u_s; 'nullspace': secondary tasks projected")
    altitude_m: float = Field(50.0, gt=0, description="altitude held by the secondary task (m above home)")
    altitude_gain: float = Field(0.5, ge=0, description="1/s, secondary altitude-hold task")
    gimbal_yaw: bool = Field(False, description="the gimbal also actuates yaw (else yaw comes from the vehicle)")


class SwarmConfig(_Section):
    """Predator–prey term ``u_i = Σ_j k((r_i − r_j)/‖r_ij‖² − (r_i − r_j)/d_U²)`` over ‖r_ij‖ < γ."""

    k_gain: float = Field(10.0, ge=0, description="k")
    spacing_m: float = Field(200.0, gt=0, description="d_U")
    range_m: float = Field(1000.0, gt=0, description="γ, neighbour range")
    min_separation_m: float = Field(15.0, ge=0, description="hard repulsion inside this distance")
    horizontal_only: bool = Field(True, description="apply the swarm term in the horizontal plane only")

    @model_validator(mode="after")
    def _check(self) -> SwarmConfig:
        if self.min_separation_m >= self.spacing_m:
            raise ValueError("min_separation_m must be smaller than spacing_m")
        return self


class LimitsConfig(_Section):
    """Saturation limits (direction-preserving). PX4 defaults where PX4 has one."""

    max_speed_xy_m_s: float = Field(12.0, gt=0, description="MPC_XY_VEL_MAX")
    max_speed_up_m_s: float = Field(3.0, gt=0, description="MPC_Z_VEL_MAX_UP")
    max_speed_down_m_s: float = Field(1.5, gt=0, description="MPC_Z_VEL_MAX_DN")
    max_accel_xy_m_s2: float = Field(5.0, gt=0, description="MPC_ACC_HOR")
    max_yaw_rate_deg_s: float = Field(60.0, gt=0, description="MPC_YAWRAUTO_MAX")
    max_gimbal_rate_deg_s: float = Field(90.0, gt=0)
    gimbal_pitch_min_deg: float = Field(-90.0, ge=-180, le=0)
    gimbal_pitch_max_deg: float = Field(30.0, ge=0, le=180)

    @property
    def max_yaw_rate_rad_s(self) -> float:
        return math.radians(self.max_yaw_rate_deg_s)

    @property
    def max_gimbal_rate_rad_s(self) -> float:
        return math.radians(self.max_gimbal_rate_deg_s)


class EstimatorConfig(_Section):
    """Target UKF (constant-velocity model in NED) noise and gating parameters."""

    pixel_noise_px: float = Field(2.0, gt=0, description="1-σ detection noise")
    accel_noise_m_s2: float = Field(3.0, gt=0, description="white-acceleration process noise density")
    gate_chi2: float = Field(13.8, gt=0, description="Mahalanobis² gate (13.8 = 99.9% for 2 dof)")
    stale_after_s: float = Field(0.5, gt=0, description="detections older than this are rejected")
    ground_prior: bool = Field(True, description="target on the ground plane (down = ground_down_m)")
    ground_down_m: float = 0.0
    ground_sigma_m: float = Field(0.5, gt=0)
    init_pos_sigma_m: float = Field(20.0, gt=0)
    init_vel_sigma_m_s: float = Field(5.0, gt=0)


class CoreConfig(_Section):
    """The pure core's configuration (every section defaults to the paper)."""

    camera: CameraConfig = CameraConfig()
    control: ControlConfig = ControlConfig()
    swarm: SwarmConfig = SwarmConfig()
    limits: LimitsConfig = LimitsConfig()
    estimator: EstimatorConfig = EstimatorConfig()


def _field_path(loc: tuple[Any, ...]) -> str:
    return ".".join(str(p) for p in loc) or "<root>"


def validate(model: type[BaseModel], data: Any, source: str = "") -> BaseModel:
    """Validate ``data`` against ``model``; the first error becomes a ConfigError naming its field."""
    try:
        return model.model_validate(data if data is not None else {})
    except ValidationError as exc:
        err = exc.errors()[0]
        where = f"{source}: " if source else ""
        raise ConfigError(where + _field_path(tuple(err["loc"])), err["msg"]) from None


def load_yaml(path: str | Path, model: type[BaseModel] = CoreConfig) -> BaseModel:
    """Read a YAML file and validate it against ``model`` (errors name file and field)."""
    p = Path(path)
    try:
        data = yaml.safe_load(p.read_text())
    except FileNotFoundError:
        raise ConfigError(str(p), "file not found") from None
    except yaml.YAMLError as exc:
        raise ConfigError(str(p), f"not valid YAML: {exc}") from None
    if data is not None and not isinstance(data, dict):
        raise ConfigError(str(p), "top level must be a mapping")
    return validate(model, data, source=str(p))
