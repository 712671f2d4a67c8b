"""The control step of one vehicle: mode + measured state + estimate + neighbours → a safe command.

Pure (no I/O): :meth:`ControlStep.compute` picks the law for the failsafe mode — the core's
``compute_command`` (IBVS + swarm + saturation) while tracking, a slow yaw sweep while searching,
hold or orbit of the last estimate (camera pointed at it) when the target is lost — then the safety
layer (separation, geofence, saturation). The caller sends the result.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from swarm_ctl.agent.safety import Mode, SafeCommand, orbit_velocity, safe_velocity
from swarm_ctl.config import CoreConfig, MissionConfig
from swarm_ctl.control.composition import altitude_hold_velocity
from swarm_ctl.control.ibvs import compute_command
from swarm_ctl.control.ibvs_model import acquisition_rates
from swarm_ctl.control.saturation import lag_compensated_velocity, smoothed_velocity
from swarm_ctl.control.velocity_trim import VelocityTrim

#: Yaw rate of the search pattern (slow sweep) and the gimbal pitch while searching.
SEARCH_YAW_RATE_RAD_S = math.radians(15.0)
SEARCH_GIMBAL_PITCH_RAD = math.radians(-35.0)


@dataclass(frozen=True, slots=True)
class StepInputs:
    """Measured own state and what perception and the bus know, at vehicle time ``t_s``."""

    t_s: float
    pos_ned_m: np.ndarray
    vel_ned_m_s: np.ndarray
    yaw_rad: float
    pitch_rad: float                      # camera (gimbal) earth pitch used for this step
    uv_px: np.ndarray | None              # fresh own detection
    target_pos_ned_m: np.ndarray | None   # estimate (None = none)
    target_vel_ned_m_s: np.ndarray | None
    neighbours_pos_ned_m: np.ndarray      # (k, 3)
    neighbours_vel_ned_m_s: np.ndarray    # (k, 3)
    fixed_camera: bool = False            # the mount actuates [v_N, v_E, v_D, ψ̇] only
    #: sweep the camera's yaw while searching; off during the take-off climb, where the camera sees
    #: no ground far out yet: the launch heading (towards the target's area) is kept until the
    #: vehicle flies its own setpoints (a yaw-locked gimbal would otherwise sweep away before
    #: the target can come into view: real PX4, docs/RESULTS.md)
    search_yaw: bool = True


class ControlStep:
    """Keeps the previous command (acceleration limits) and the velocity trim's state
    (:mod:`swarm_ctl.control.velocity_trim`); ``compute`` is otherwise a pure function."""

    def __init__(self, cfg: MissionConfig, core: CoreConfig, dt_s: float, home_ned_m=None) -> None:
        self.cfg = cfg
        self.core = core
        self.dt_s = dt_s
        self.prev_cmd = np.zeros(3)
        self.prev_law = np.zeros(3)
        self.trim = VelocityTrim.from_config(core.control, fixed_camera=False)  # re-made for a fixed mount
        #: home in the vehicle's local frame: the geofence is a cylinder about *home* (PX4's local
        #: origin is its EKF origin, which need not be home)
        self.home_ned_m = np.zeros(3) if home_ned_m is None else np.asarray(home_ned_m, float).copy()

    @property
    def fixed_camera(self) -> bool:
        """The camera mount the last step flew with is fixed (a gimbal until one resolves otherwise)."""
        return self.trim.fixed_camera

    def hover(self, pos_ned_m, vel_ned_m_s, neighbours_pos_ned_m, neighbours_vel_ned_m_s) -> SafeCommand:
        """Zero velocity through the safety layer (separation, geofence, acceleration limit): the
        command while the camera's pose is unknown."""
        h = self.home_ned_m
        safe = safe_velocity(np.zeros(3), 0.0, 0.0, pos_ned_m - h, neighbours_pos_ned_m - h, self.prev_cmd,
                             swarm=self.core.swarm, fence=self.cfg.geofence, limits=self.core.limits,
                             dt_s=self.dt_s, own_vel_ned_m_s=vel_ned_m_s,
                             neighbours_vel_ned_m_s=neighbours_vel_ned_m_s)
        self.prev_cmd = self.prev_law = safe.vel_ned_m_s
        self.trim.reset()
        return safe

    def climb_out(self, safe: SafeCommand) -> SafeCommand:
        """``safe`` with the velocity replaced by a straight climb at ``limits.max_speed_up_m_s``
        (yaw and gimbal rates kept): an OFFBOARD take-off below ``takeoff_handover_m``. PX4 flies
        horizontal setpoints from the moment it leaves the ground (measured, SITL), and the
        neighbours started beside this vehicle: nothing but up until the vehicle is clear."""
        v = np.array([0.0, 0.0, -self.core.limits.max_speed_up_m_s])
        self.prev_cmd = self.prev_law = v
        self.trim.reset()
        return replace(safe, vel_ned_m_s=v, separation_active=False)

    def compute(self, mode: Mode, x: StepInputs) -> SafeCommand:
        ctl, lim = self.core.control, self.core.limits
        pos, pitch, tq = x.pos_ned_m, x.pitch_rad, x.target_pos_ned_m
        have_est = tq is not None
        if self.trim.fixed_camera != x.fixed_camera:  # the mount resolved ('auto') to the other kind
            self.trim = VelocityTrim.from_config(self.core.control, fixed_camera=x.fixed_camera)
        if mode is Mode.TRACK or (mode is Mode.SEARCH and have_est):
            k_v = ctl.velocity_error_gain
            # a non-finite measured velocity (an autopilot's invalid estimate) falls back to the command
            measured = ((k_v > 0 or ctl.rate_compensation == "measured")
                        and bool(np.isfinite(x.vel_ned_m_s).all()))
            cmd = compute_command(pos, x.yaw_rad, pitch, x.uv_px, tq, x.target_vel_ned_m_s,
                                  x.neighbours_pos_ned_m, self.core, gimbal_yaw_rad=0.0,
                                  prev_vel_ned_m_s=self.prev_law, fixed_camera=x.fixed_camera,
                                  vel_meas_ned_m_s=x.vel_ned_m_s if measured else None)
            v, yr, pr = cmd.vel_ned_m_s, cmd.yaw_rate_rad_s, cmd.gimbal_pitch_rate_rad_s
            if k_v > 0 and measured:
                v = lag_compensated_velocity(v, x.vel_ned_m_s, k_v, lim.max_speed_xy_m_s)
            if np.isfinite(x.vel_ned_m_s).all():  # apply is the law's v itself while the trim is off
                v = self.trim.apply(v, x.vel_ned_m_s, self.dt_s, lim.max_speed_xy_m_s)
            else:
                self.trim.reset()
            if ctl.setpoint_smoothing_s > 0:
                v = smoothed_velocity(v, self.prev_cmd, self.dt_s, ctl.setpoint_smoothing_s)
        else:
            self.trim.reset()
            v = np.zeros(3)
            v[2] = altitude_hold_velocity(pos[2], ctl.altitude_m, max(ctl.altitude_gain, 0.3))
            if mode is Mode.SEARCH or tq is None:
                yr = SEARCH_YAW_RATE_RAD_S if x.search_yaw else 0.0
                gmax = lim.max_gimbal_rate_rad_s
                pr = float(np.clip(ctl.acquire_gain * (SEARCH_GIMBAL_PITCH_RAD - pitch), -gmax, gmax))
            else:
                yr, pr = acquisition_rates(pos, x.yaw_rad, pitch, tq, ctl.acquire_gain, lim)
                if mode is Mode.TARGET_LOST_ORBIT:
                    h = max(-(pos[2] - tq[2]), 0.0)
                    radius = math.sqrt(max(ctl.desired_distance_m ** 2 - h ** 2, 25.0))
                    v[:2] = orbit_velocity(pos, tq, radius, self.cfg.failsafe.orbit_speed_m_s)[:2]
            if x.fixed_camera:
                pr = 0.0
        h = self.home_ned_m  # positions about home for the fence; separation only sees differences
        safe = safe_velocity(v, yr, pr, pos - h, x.neighbours_pos_ned_m - h, self.prev_cmd,
                             swarm=self.core.swarm, fence=self.cfg.geofence, limits=lim, dt_s=self.dt_s,
                             gimbal_pitch_rad=pitch,
                             own_vel_ned_m_s=x.vel_ned_m_s, neighbours_vel_ned_m_s=x.neighbours_vel_ned_m_s)
        self.prev_cmd = safe.vel_ned_m_s
        # the law's own previous output (the trim is not the law's: its limits would count it twice)
        self.prev_law = safe.vel_ned_m_s.copy()
        self.prev_law[:2] -= self.trim.trim_xy_m_s  # zero unless tracking
        return safe
