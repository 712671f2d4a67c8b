"""Vectorised kinematic model of N multirotors (numpy arrays, one :meth:`Fleet.step` for all).

This is *not* rigid-body dynamics: it models what PX4's position/velocity controllers make a
multirotor do, as seen in telemetry (what an offboard client can observe).

Per vehicle i (arrays over i; NED world frame, metres, seconds, radians):

* **Guidance** (PX4 ``mc_pos_control`` P loop, ``MPC_XY_P`` = 0.95, ``MPC_Z_P`` = 1.0)::

      v_des = v_ff + K_p ⊙ (p_sp − p)      (position terms only where p_sp is finite)
      ‖v_des,xy‖ ≤ v_xy,max,  −v_up,max ≤ v_des,z ≤ v_dn,max

* **Horizontal flight** (:mod:`sim_bridge.world.multicopter`): PX4's velocity PID with its tilt
  limit and anti-windup, a latency, PX4's attitude loop (P + rate limit + rate-loop lag), and
  thrust along the tilt against SIH's linear drag::

      a_sp = a_ff + P (v_sp − v) + I − D v̇,  ‖a_sp‖ ≤ g·tan(tilt_max)    (P 1.8, I 0.4, D 0.2, 45°)
      θ_sp = atan(‖a_sp(t − τ_lat)‖/g),  ω = K (θ_sp − θ) ≤ ω_max, lagged τ_ω   (K 4, 220 °/s)
      v̇ = g·tan θ − d v                                           (d = SIH_KDV/SIH_MASS = 1.0 /s)

  No acceleration cap: PX4's offboard velocity setpoints get none (measured: braking from 8 m/s
  at 8 m/s², 10.7 with the drag fed forward); the level top speed is g·tan(45°)/d ≈ 9.8 m/s (PX4
  SITL: 9.96). Modes with a speed profile (PX4's auto modes: RTL, take-off) and HOLD shape their
  velocity setpoint at ``max_acc_xy_m_s2`` (MPC_ACC_HOR_MAX), as PX4's trajectory generator does;
  OFFBOARD passes it through. An acceleration feed-forward ``a_ff`` is PX4's: added to the PID's
  output (``sp_acc_ned_m_s2``, horizontal axes).
* **Vertical**: one first-order lag ``v̇_z = (v_des,z − v_z)/τ_z`` (τ_z = 0.4 s), |a_z| ≤ 3 m/s².
* **Yaw** (PX4's attitude loop on a slow yaw-rate loop, fitted to PX4 SITL's yaw response)::

      r_cmd = clip(K_ψ (e_ψ − δ_rem) + ψ̇_sp, ±ψ̇_max),   ψ̇_r = r_cmd(t − τ_ψ,lat) lagged τ_ψ, |ψ̈_r| ≤ a_ψ
      ψ ← ψ + ψ̇_r dt + δ_tilt

  ``e_ψ = wrap(ψ_sp − ψ)`` when a yaw angle is given (the rate setpoint, 0 unless sent with it, is
  the feed-forward, as in PX4); with the rate alone PX4 sets its yaw setpoint to the heading it
  last estimated, ``e_ψ = −τ_h ψ̇_r`` (why it flies ≈ 0.87 of a commanded rate). ``δ_tilt`` is the
  heading change of the step's tilt change along the shortest arc, ``δ_rem`` that of the arc still
  to go to the tilt setpoint (PX4's reduced attitude: its yaw error, corrected through the slow
  yaw loop; :func:`~sim_bridge.world.multicopter.heading_change_of_tilt`). A rolled vehicle that
  pitches turns its heading (``ψ̇ = q sin φ / cos θ``): the heading wobble of PX4 SITL at SIH's
  20–40° drag tilt.
* **Tilt**: ATTITUDE's roll/pitch are the model's tilt vector θ in the body axes,
  ``pitch = −θ_fwd``, ``roll = θ_right``.
* **Ground contact** at ``down = 0`` (home ground): no penetration, no sliding; motors off in the
  air means a fall (``v̇_z = g``, capped).
* **Gimbal** (earth-frame pitch/yaw, stabilised, roll 0): rate-limited tracking of an angle
  setpoint or a rate setpoint; yaw either locked in the earth frame or relative to the heading.
* **Disturbances** (optional, injected generator): wind = constant + Ornstein–Uhlenbeck gust; the
  position controller rejects most of it, a residual ``c_w (w + g)`` drift remains. GPS error is
  an OU process of σ = ``gps_noise_m`` (τ = 2 s) reported by telemetry, never fed back into truth.

The physics step ``dt`` is independent of any telemetry rate (the runner steps at
``physics.rate_hz``; telemetry samples the latest state).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim_bridge.world import multicopter as mc
from swarm_ctl.errors import ConfigError
from swarm_ctl.geometry.frames import wrap_pi

G_M_S2 = mc.G_M_S2


def _nan_to_zero(x: np.ndarray) -> np.ndarray:
    """NaN -> 0, ±inf kept (every use is clipped at once, where numpy's ``nan_to_num`` ±max-float
    gives the same result; 5× cheaper than ``nan_to_num``)."""
    return np.where(np.isnan(x), 0.0, x)


@dataclass(frozen=True, slots=True)
class ResponseModel:
    """Time constants and gains of the kinematic model (defaults calibrated as in the module doc)."""

    #: PX4's horizontal velocity PID (MPC_XY_VEL_P_ACC, _I_ACC, _D_ACC; its tilt limit MPC_TILTMAX_AIR is
    #: the fleet's per-vehicle ``max_tilt_rad``)
    vel_p_1_s: float = 1.8
    vel_i_1_s2: float = 0.4
    vel_d: float = 0.2
    #: PX4's attitude loop: MC_ROLL_P (= MC_PITCH_P), MC_ROLLRATE_MAX; the rate loop and motors as one
    #: lag, and the latency from setpoint to thrust (both fitted to PX4 SITL's calibration flights)
    att_p_1_s: float = 4.0
    att_rate_max_deg_s: float = 220.0
    rate_tau_s: float = 0.045
    latency_s: float = 0.08
    #: the airframe's linear drag, m/s² per m/s (SIH: SIH_KDV / SIH_MASS = 1.0 / 1.0)
    drag_1_s: float = 1.0
    tau_z_s: float = 0.4
    acc_z_max_m_s2: float = 3.0
    kp_xy_1_s: float = 0.95  # MPC_XY_P
    kp_z_1_s: float = 1.0  # MPC_Z_P
    #: the yaw loop (fitted to PX4 SITL's yaw response, ``tools/px4_yaw_response.py``; MC_YAW_P is 2.8):
    #: the angle gain, the yaw-rate loop's lag and latency, the age of the heading PX4 holds as its
    #: yaw setpoint when only a rate is sent, and the airframe's yaw acceleration (its 90° step: ≈ 4 rad/s²)
    kp_yaw_1_s: float = 2.5
    yaw_rate_tau_s: float = 0.26
    yaw_latency_s: float = 0.15
    yaw_heading_lag_s: float = 0.05
    yaw_accel_max_rad_s2: float = 5.0
    max_fall_m_s: float = 20.0
    wind_coupling: float = 0.05
    gust_tau_s: float = 3.0
    gps_tau_s: float = 2.0

    def __post_init__(self) -> None:
        for name in ("vel_p_1_s", "att_p_1_s", "att_rate_max_deg_s", "rate_tau_s", "tau_z_s",
                     "yaw_rate_tau_s", "yaw_accel_max_rad_s2", "acc_z_max_m_s2", "gust_tau_s", "gps_tau_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ConfigError(f"response.{name}", f"must be a positive finite number, got {v!r}")
        for name in ("vel_i_1_s2", "vel_d", "latency_s", "drag_1_s", "kp_yaw_1_s",
                     "yaw_latency_s", "yaw_heading_lag_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ConfigError(f"response.{name}", f"must be a finite number >= 0, got {v!r}")


class DelayLine:
    """A transport delay of ``n_steps`` physics steps for an array of a fixed shape (a ring, zeros
    before the first input; rebuilt, holding the newest input, when the step count changes, e.g. with
    ``dt``)."""

    __slots__ = ("_ring", "_i", "_newest")

    def __init__(self, shape: tuple[int, ...]) -> None:
        self._ring = np.zeros((0, *shape))
        self._newest = np.zeros(shape)
        self._i = 0

    def __call__(self, x: np.ndarray, n_steps: int) -> np.ndarray:
        """``x`` as it was ``n_steps`` calls ago (``x`` itself for 0)."""
        if n_steps <= 0:
            self._newest = np.array(x, float)
            return x
        if self._ring.shape[0] != n_steps:
            self._ring = np.repeat(self._newest[None], n_steps, axis=0)
            self._i = 0
        self._newest = np.array(x, float)
        out = self._ring[self._i].copy()
        self._ring[self._i] = x
        self._i = (self._i + 1) % n_steps
        return out

    def reset(self, mask: np.ndarray) -> None:
        """Entries in ``mask`` (first axis) forget their history (zeros)."""
        if self._ring.shape[0]:
            self._ring[:, mask] = 0.0
        self._newest[mask] = 0.0

    def state_bytes(self) -> bytes:
        """The history in order, oldest first (what the next calls return, whatever the ring's phase)."""
        return np.roll(self._ring, -self._i, axis=0).tobytes() + self._newest.tobytes()


class Fleet:
    """State, setpoints and limits of N vehicles as numpy arrays (index i = vehicle i).

    State: ``pos_ned_m`` (N,3), ``vel_ned_m_s`` (N,3), ``acc_ned_m_s2`` (N,3), ``yaw_rad`` (N,),
    ``yaw_rate_rad_s`` (N,), ``roll_rad``/``pitch_rad`` (N,), ``gimbal_pitch_rad``/``gimbal_yaw_rad``
    (N,, earth frame), ``on_ground`` (N,) bool, ``gps_err_ned_m`` (N,3).

    Setpoints (written by the PX4 mode machines, read by :meth:`step`):
    ``sp_pos_ned_m`` (N,3; NaN = no position term on that axis), ``sp_vel_ned_m_s`` (N,3, feed-forward),
    ``sp_acc_ned_m_s2`` (N,3; the acceleration feed-forward, NaN = none; horizontal axes modelled),
    ``sp_yaw_rad`` (N,; NaN = use ``sp_yaw_rate_rad_s``), ``sp_yaw_rate_rad_s`` (N,),
    ``sp_speed_xy_m_s`` / ``sp_speed_up_m_s`` (N,; NaN = the parameter limit, used by takeoff/RTL
    profiles), ``motors_on`` (N,) bool, gimbal: ``gimbal_sp_pitch_rad``, ``gimbal_sp_yaw_rad`` (NaN =
    use the rate), ``gimbal_sp_pitch_rate_rad_s``, ``gimbal_sp_yaw_rate_rad_s``, ``gimbal_yaw_lock``
    (True: the yaw setpoint is earth-frame, else relative to the heading).

    Limits (PX4 parameters, per vehicle): ``max_speed_xy_m_s`` (MPC_XY_VEL_MAX), ``max_speed_up_m_s``
    (MPC_Z_VEL_MAX_UP), ``max_speed_down_m_s`` (MPC_Z_VEL_MAX_DN), ``max_acc_xy_m_s2`` (MPC_ACC_HOR_MAX: the
    shaped modes' setpoint slew), ``max_tilt_rad`` (MPC_TILTMAX_AIR), ``max_yaw_rate_rad_s``
    (MPC_YAWRAUTO_MAX), ``gimbal_rate_rad_s``, ``gimbal_pitch_min/max_rad``.
    """

    def __init__(
        self,
        pos_ned_m,
        yaw_rad,
        *,
        gimbal_pitch_rad=0.0,
        rng: np.random.Generator | None = None,
        response: ResponseModel | None = None,
        wind_ned_m_s=(0.0, 0.0, 0.0),
        wind_gust_sigma_m_s: float = 0.0,
        gps_noise_m: float = 0.0,
        ground_down_m: float = 0.0,
    ) -> None:
        p = np.array(pos_ned_m, dtype=float).reshape(-1, 3)
        n = p.shape[0]
        if not np.all(np.isfinite(p)):
            raise ConfigError("vehicles.pos_ned_m", "start positions must be finite")
        self.n = n
        self.response = response or ResponseModel()
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.ground_down_m = float(ground_down_m)
        p[:, 2] = np.minimum(p[:, 2], self.ground_down_m)
        self.pos_ned_m = p
        self.vel_ned_m_s = np.zeros((n, 3))
        # horizontal flight (sim_bridge.world.multicopter): the shaped velocity setpoint, PX4's velocity
        # integrator, the setpoint delay line, tilt and its rate (its D term reads acc_ned_m_s2)
        self._vel_sp_xy = np.zeros((n, 2))
        self._vel_int_xy = np.zeros((n, 2))
        self._acc_delay = DelayLine((n, 2))
        self._tilt_xy_rad = np.zeros((n, 2))
        self._tilt_rate_xy_rad_s = np.zeros((n, 2))
        self._tilt_sp_xy_rad = np.zeros((n, 2))
        # yaw: the rate loop's command delay line and its output (the body yaw rate it flies)
        self._yaw_cmd_delay = DelayLine((n,))
        self._yaw_rate_loop_rad_s = np.zeros(n)
        self.acc_ned_m_s2 = np.zeros((n, 3))
        self.yaw_rad = np.broadcast_to(np.asarray(yaw_rad, float), (n,)).copy()
        self.yaw_rate_rad_s = np.zeros(n)
        self.roll_rad = np.zeros(n)
        self.pitch_rad = np.zeros(n)
        self.on_ground = p[:, 2] >= self.ground_down_m - 1e-6
        self.gimbal_pitch_rad = np.broadcast_to(np.asarray(gimbal_pitch_rad, float), (n,)).copy()
        self.gimbal_yaw_rad = self.yaw_rad.copy()
        # setpoints
        self.sp_pos_ned_m = p.copy()
        self.sp_vel_ned_m_s = np.zeros((n, 3))
        self.sp_acc_ned_m_s2 = np.full((n, 3), np.nan)
        self.sp_yaw_rad = self.yaw_rad.copy()
        self.sp_yaw_rate_rad_s = np.zeros(n)
        self.sp_speed_xy_m_s = np.full(n, np.nan)
        self.sp_speed_up_m_s = np.full(n, np.nan)
        #: True: the mode shapes its horizontal velocity setpoint at max_acc_xy_m_s2 (PX4's auto modes and
        #: HOLD, through its trajectory generator); False: passed through as it comes (OFFBOARD)
        self.sp_shaped_xy = np.ones(n, bool)
        self.motors_on = ~self.on_ground
        self.gimbal_sp_pitch_rad = self.gimbal_pitch_rad.copy()
        self.gimbal_sp_yaw_rad = np.zeros(n)
        self.gimbal_sp_pitch_rate_rad_s = np.zeros(n)
        self.gimbal_sp_yaw_rate_rad_s = np.zeros(n)
        self.gimbal_yaw_lock = np.zeros(n, bool)
        # limits (PX4 defaults)
        self.max_speed_xy_m_s = np.full(n, 12.0)
        self.max_speed_up_m_s = np.full(n, 3.0)
        self.max_speed_down_m_s = np.full(n, 1.5)
        self.max_acc_xy_m_s2 = np.full(n, 5.0)
        self.max_tilt_rad = np.full(n, math.radians(45.0))
        self.max_yaw_rate_rad_s = np.full(n, math.radians(60.0))
        self.gimbal_rate_rad_s = np.full(n, math.radians(90.0))
        self.gimbal_pitch_min_rad = np.full(n, math.radians(-90.0))
        self.gimbal_pitch_max_rad = np.full(n, math.radians(30.0))
        #: vehicles without a gimbal: the camera keeps its pitch and follows the heading exactly
        self.camera_fixed = np.zeros(n, bool)
        # disturbances
        self.wind_ned_m_s = np.asarray(wind_ned_m_s, float).reshape(3)
        self.wind_gust_sigma_m_s = float(wind_gust_sigma_m_s)
        self.gps_noise_m = float(gps_noise_m)
        self.gust_ned_m_s = np.zeros((n, 3))
        self.gps_err_ned_m = np.zeros((n, 3))
        if self.gps_noise_m > 0:
            self.gps_err_ned_m = self.rng.standard_normal((n, 3)) * self.gps_noise_m
        self._rest_fingerprint: tuple | None = None
        #: counts the steps that ran (a skipped step at rest changes no bit): state caches key on it
        self.version = 0

    # ------------------------------------------------------------------------------------------
    def step(self, dt_s: float) -> None:
        """Advance every vehicle by ``dt_s`` seconds (see the module docstring for the equations).

        A fleet at rest (PX4 SITL's idle state: every vehicle disarmed on the ground) is a fixed point
        of the step: when the state and every input are bit-identical to those of an earlier step
        that changed nothing, the step is skipped — the result would be the same bits.
        """
        if not (dt_s > 0 and math.isfinite(dt_s)):
            raise ValueError(f"dt_s must be a positive finite number, got {dt_s!r}")
        # only worth checking with every motor off and no random disturbance (no draws to skip)
        quiet = self.gps_noise_m == 0 and self.wind_gust_sigma_m_s == 0 and not self.motors_on.any()
        if not quiet:
            self._rest_fingerprint = None
            self._step(float(dt_s))
            self.version += 1
            return
        before = self._fingerprint(dt_s)
        if before == self._rest_fingerprint:
            return
        self._step(float(dt_s))
        self.version += 1
        self._rest_fingerprint = before if self._fingerprint(dt_s) == before else None

    def _fingerprint(self, dt_s: float) -> tuple:
        """Everything :meth:`_step` reads or writes: ``dt``, the model, and every array's bytes."""
        arrays = b"".join(a.tobytes() if isinstance(a, np.ndarray) else a.state_bytes()
                          for a in vars(self).values() if isinstance(a, np.ndarray | DelayLine))
        return (dt_s, self.response, self.ground_down_m, arrays)

    def _step_horizontal(self, v_des_xy: np.ndarray, v_xy: np.ndarray, dt: float) -> np.ndarray:
        """One step of :mod:`~sim_bridge.world.multicopter` (module doc); returns the new velocity."""
        r = self.response
        shaped = mc.slew(self._vel_sp_xy, v_des_xy, self.max_acc_xy_m_s2 * dt)
        vel_sp = np.where(self.sp_shaped_xy[:, None], shaped, v_des_xy)
        self._vel_sp_xy = vel_sp
        a_ff = np.where(np.isfinite(self.sp_acc_ned_m_s2[:, :2]), self.sp_acc_ned_m_s2[:, :2], 0.0)
        acc_sp, self._vel_int_xy = mc.velocity_control(
            vel_sp, v_xy, self._vel_int_xy, self.acc_ned_m_s2[:, :2], a_ff, p_1_s=r.vel_p_1_s,
            i_1_s2=r.vel_i_1_s2, d=r.vel_d, acc_max_m_s2=G_M_S2 * np.tan(self.max_tilt_rad), dt_s=dt)
        self._tilt_sp_xy_rad = mc.tilt_of_acc(self._acc_delay(acc_sp, int(round(r.latency_s / dt))))
        self._tilt_xy_rad, self._tilt_rate_xy_rad_s = mc.attitude_step(
            self._tilt_xy_rad, self._tilt_rate_xy_rad_s, self._tilt_sp_xy_rad,
            att_p_1_s=r.att_p_1_s, rate_max_rad_s=math.radians(r.att_rate_max_deg_s), rate_tau_s=r.rate_tau_s,
            dt_s=dt)
        return mc.airframe_step(v_xy, mc.acc_of_tilt(self._tilt_xy_rad), drag_1_s=r.drag_1_s, dt_s=dt)

    def _reset_horizontal(self, mask: np.ndarray, v_xy: np.ndarray) -> None:
        """Vehicles in ``mask`` (motors off, or resting on the ground) keep no controller state."""
        self._vel_sp_xy[mask] = v_xy[mask]
        for a in (self._vel_int_xy, self._tilt_xy_rad, self._tilt_rate_xy_rad_s, self._tilt_sp_xy_rad,
                  self._yaw_rate_loop_rad_s):
            a[mask] = 0.0
        self._acc_delay.reset(mask)
        self._yaw_cmd_delay.reset(mask)

    def _step(self, dt: float) -> None:
        r = self.response
        p, v = self.pos_ned_m, self.vel_ned_m_s
        v_old = v.copy()

        # v_des = v_ff + K_p (p_sp − p) where p_sp is finite
        err = self.sp_pos_ned_m - p
        kp = np.array([r.kp_xy_1_s, r.kp_xy_1_s, r.kp_z_1_s])
        pos_term = np.where(np.isfinite(err), err * kp, 0.0)
        v_des = np.where(np.isfinite(self.sp_vel_ned_m_s), self.sp_vel_ned_m_s, 0.0) + pos_term

        # ‖v_des,xy‖ ≤ min(v_xy,max, profile limit);  −v_up ≤ v_des,z ≤ v_dn
        v_des[:, :2] = mc.cap_norm(v_des[:, :2], np.fmin(self.max_speed_xy_m_s, self.sp_speed_xy_m_s))
        lim_up = np.fmin(self.max_speed_up_m_s, self.sp_speed_up_m_s)
        v_des[:, 2] = np.clip(v_des[:, 2], -lim_up, self.max_speed_down_m_s)

        # horizontal: PX4's velocity controller on the airframe (sim_bridge.world.multicopter)
        tilt_before = self._tilt_xy_rad.copy()
        v_xy = self._step_horizontal(v_des[:, :2], v[:, :2], dt)

        # vertical: v̇_z = (v_des,z − v_z)/τ_z, |a_z| ≤ a_z,max
        dvz = (v_des[:, 2] - v[:, 2]) * (1.0 - math.exp(-dt / r.tau_z_s))
        dvz = np.clip(dvz, -r.acc_z_max_m_s2 * dt, r.acc_z_max_m_s2 * dt)
        v_z = v[:, 2] + dvz

        # motors off: free fall in the air, nothing on the ground
        off = ~self.motors_on
        if np.any(off):
            v_z = np.where(off, np.minimum(v[:, 2] + G_M_S2 * dt, r.max_fall_m_s), v_z)
            v_xy = np.where(off[:, None], v[:, :2] * math.exp(-dt), v_xy)
            self._reset_horizontal(off, v_xy)

        v_new = np.column_stack([v_xy, v_z])
        drift = np.zeros_like(v_new)
        if self.wind_gust_sigma_m_s > 0:
            # OU gust: dg = −g/τ dt + σ sqrt(2 dt/τ) N(0, 1)
            self.gust_ned_m_s += (
                -self.gust_ned_m_s * dt / r.gust_tau_s
                + self.wind_gust_sigma_m_s
                * math.sqrt(2 * dt / r.gust_tau_s)
                * self.rng.standard_normal((self.n, 3))
            )
        if self.wind_gust_sigma_m_s > 0 or np.any(self.wind_ned_m_s):
            drift = r.wind_coupling * (self.wind_ned_m_s + self.gust_ned_m_s)
            drift[self.on_ground] = 0.0

        # p += ½ (v_old + v_new) dt + drift dt
        p += 0.5 * (v_old + v_new) * dt + drift * dt
        # ground contact: no penetration, no sliding
        ground = p[:, 2] >= self.ground_down_m
        p[ground, 2] = self.ground_down_m
        v_new[ground, 2] = np.minimum(v_new[ground, 2], 0.0)
        resting = ground & (v_des[:, 2] >= -1e-3)
        v_new[resting, :2] = 0.0
        if resting.any():
            self._reset_horizontal(resting, v_new[:, :2])
        self.on_ground = ground
        self.acc_ned_m_s2 = (v_new - v_old) / dt
        self.vel_ned_m_s = v_new

        self._step_yaw(tilt_before, off | resting, dt)

        # tilt: the model's tilt vector in the body axes, pitch = −θ_fwd, roll = θ_right
        c, s = np.cos(self.yaw_rad), np.sin(self.yaw_rad)
        tn, te = self._tilt_xy_rad[:, 0], self._tilt_xy_rad[:, 1]
        self.pitch_rad = np.where(ground, 0.0, -(c * tn + s * te))
        self.roll_rad = np.where(ground, 0.0, -s * tn + c * te)

        self._step_gimbal(dt)
        if self.gps_noise_m > 0:
            # OU GPS error: de = −e/τ dt + σ sqrt(2 dt/τ) N(0, 1)
            self.gps_err_ned_m += -self.gps_err_ned_m * dt / r.gps_tau_s + self.gps_noise_m * math.sqrt(
                2 * dt / r.gps_tau_s
            ) * self.rng.standard_normal((self.n, 3))

    def _step_yaw(self, tilt_before: np.ndarray, idle: np.ndarray, dt: float) -> None:
        """The yaw loop of the module doc: ``ψ̇_r`` from the lagged command, plus the tilt's heading change."""
        r = self.response
        psi = self.yaw_rad
        angle = np.isfinite(self.sp_yaw_rad)
        e_psi = np.where(angle, wrap_pi(_nan_to_zero(self.sp_yaw_rad) - psi),
                         -r.yaw_heading_lag_s * self._yaw_rate_loop_rad_s)
        d_tilt, d_rem = mc.heading_changes_along(psi, tilt_before, self._tilt_xy_rad, self._tilt_sp_xy_rad)
        cmd = np.clip(r.kp_yaw_1_s * (e_psi - d_rem) + _nan_to_zero(self.sp_yaw_rate_rad_s),
                      -self.max_yaw_rate_rad_s, self.max_yaw_rate_rad_s)
        cmd = self._yaw_cmd_delay(cmd, int(round(r.yaw_latency_s / dt)))
        w = self._yaw_rate_loop_rad_s
        w = w + np.clip((cmd - w) * (1.0 - math.exp(-dt / r.yaw_rate_tau_s)),
                        -r.yaw_accel_max_rad_s2 * dt, r.yaw_accel_max_rad_s2 * dt)
        w[idle] = 0.0
        d_tilt[idle] = 0.0
        self._yaw_rate_loop_rad_s = w
        self.yaw_rate_rad_s = w + d_tilt / dt
        self.yaw_rad = wrap_pi(psi + w * dt + d_tilt)

    def _step_gimbal(self, dt: float) -> None:
        lim = self.gimbal_rate_rad_s * dt
        # pitch: angle setpoint if finite, else rate setpoint
        tgt = self.gimbal_sp_pitch_rad
        d_angle = np.clip(_nan_to_zero(tgt - self.gimbal_pitch_rad), -lim, lim)
        d_rate = np.clip(_nan_to_zero(self.gimbal_sp_pitch_rate_rad_s) * dt, -lim, lim)
        self.gimbal_pitch_rad = np.clip(
            self.gimbal_pitch_rad + np.where(np.isfinite(tgt), d_angle, d_rate),
            self.gimbal_pitch_min_rad,
            self.gimbal_pitch_max_rad,
        )
        # yaw: earth-frame target = sp (locked) or vehicle yaw + sp (follow)
        ytgt = np.where(self.gimbal_yaw_lock, self.gimbal_sp_yaw_rad, self.yaw_rad + self.gimbal_sp_yaw_rad)
        yerr = wrap_pi(ytgt - self.gimbal_yaw_rad)
        d_yaw = np.where(
            np.isfinite(ytgt),
            np.clip(_nan_to_zero(yerr), -lim, lim),
            np.clip(_nan_to_zero(self.gimbal_sp_yaw_rate_rad_s) * dt, -lim, lim),
        )
        self.gimbal_yaw_rad = wrap_pi(self.gimbal_yaw_rad + d_yaw)
        fx = self.camera_fixed
        if fx.any():  # no gimbal: the camera looks along the heading (its pitch has no setpoints)
            self.gimbal_yaw_rad[fx] = self.yaw_rad[fx]

    # ------------------------------------------------------------------------------------------
    def reported_pos_ned_m(self) -> np.ndarray:
        """Position as the vehicle's estimator reports it: truth + GPS error (N, 3)."""
        return self.pos_ned_m + self.gps_err_ned_m if self.gps_noise_m > 0 else self.pos_ned_m
