"""Vectorised kinematic model of N multirotors (numpy arrays, one :meth:`Fleet.step` for all).

This is *not* rigid-body dynamics: it models what PX4's position/velocity controllers make a
multirotor do, as seen in telemetry (what an offboard client can observe).

Per vehicle i (arrays over i; NED world frame, metres, seconds, radians):

* **Guidance** (PX4 ``mc_pos_control`` P loop, ``MPC_XY_P`` = 0.95, ``MPC_Z_P`` = 1.0)::

      v_des = v_ff + K_p ⊙ (p_sp − p)      (position terms only where p_sp is finite)
      ‖v_des,xy‖ ≤ v_xy,max,  −v_up,max ≤ v_des,z ≤ v_dn,max

* **Horizontal velocity response**: two first-order lags in parallel, calibrated on PX4 SITL
  (SIH): "a 2 m/s north step reaches ≈ 1.6–1.75 m/s after 5 s and ≈ 1.9 m/s after 10–15 s,
  5.9–7.6 m covered in the first 5 s" (docs/PX4.md). A single lag cannot match
  both the quick initial rise and the slow tail, so::

      v̇_f = (v_des − v_f) / τ_f,  v̇_s = (v_des − v_s) / τ_s,  v_xy = a v_f + (1 − a) v_s
      with τ_f = 0.5 s, τ_s = 6 s, a = 0.66, and ‖Δv_xy‖ ≤ MPC_ACC_HOR_MAX · dt

  A 2 m/s step then gives v(5 s) = 1.66 m/s, v(10 s) = 1.85 m/s, v(15 s) = 1.94 m/s, and 6.8 m
  in 5 s.  (The slow tail is PX4's velocity-integrator catching up with drag in SIH.)  The slow
  lag applies only while gaining speed along the current motion (``v_des · v_s ≥ ‖v_s‖²``); when
  braking or turning both parts use τ_f — drag helps there — and a braking tail keeps a share c
  of what the slow part loses then (PX4's velocity integrator unwinding; c = 0.2, τ_t = 10 s:
  after a stop from 7.5 m/s PX4 SITL flies 1.16 m/s at 3 s and 0.67 at 8 s, the model 1.13 / 0.67)::

      ẇ = −w/τ_t − c v̇_s (while not gaining),   v_xy = a v_f + (1 − a) v_s + w

  The slow part is PX4's velocity integrator supplying the thrust against drag (d = ``drag_acc_1_s``,
  m/s² per m/s; SIH ≈ 0.98). An **acceleration feed-forward** a_ff in the setpoint (PX4 adds it to
  its velocity PID's output) supplies that thrust at once: the fast part aims ahead by a_ff/P (P =
  d a/(1 − a), the velocity loop's proportional share ≈ PX4's MPC_XY_VEL_P_ACC 1.8) and the slow
  part only at what the feed-forward leaves to the integrator::

      v_f → v_des + a_ff/P,   v_s → v_des − a_ff/d      (a_ff = 0: the two lags above, unchanged)

  so a feed-forward of the drag, a_ff = d v_des, leaves the quick lag only (PX4 SITL, an 8 m/s east
  step with a_ff = 1.0 v_sp: 4.57 / 7.63 / 7.89 m/s at 1 / 2 / 3 s instead of 4.20 / 5.96 / 6.26).
  The model takes a feed-forward as thrust against drag; one of the setpoint's own acceleration
  (inertial) is modelled for its fast part only.
* **Vertical**: one first-order lag ``v̇_z = (v_des,z − v_z)/τ_z`` (τ_z = 0.4 s), |a_z| ≤ 3 m/s².
* **Yaw**: ``ψ̇ = clip(K_ψ wrap(ψ_sp − ψ) + ψ̇_sp, ±ψ̇_max)`` when a yaw setpoint is given (the
  rate setpoint, 0 unless sent with it, is the feed-forward, as in PX4), else
  ``ψ̇ = clip(ψ̇_sp, ±ψ̇_max)``.
* **Tilt** (for ATTITUDE only): roll/pitch that produce the horizontal acceleration plus a linear
  drag term, ``θ = −atan((a_fwd + c_d v_fwd)/g)``, ``φ = atan((a_right + c_d v_right)/g)``.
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

from swarm_ctl.errors import ConfigError

G_M_S2 = 9.80665


def _nan_to_zero(x: np.ndarray) -> np.ndarray:
    """NaN -> 0, ±inf kept (every use is clipped at once, where numpy's ``nan_to_num`` ±max-float
    gives the same result; 5× cheaper than ``nan_to_num``)."""
    return np.where(np.isnan(x), 0.0, x)


@dataclass(frozen=True, slots=True)
class ResponseModel:
    """Time constants and gains of the kinematic model (defaults calibrated as in the module doc)."""

    tau_fast_s: float = 0.5
    tau_slow_s: float = 6.0
    fast_fraction: float = 0.66
    #: PX4's braking tail: a share of what the slow part loses while braking or turning lingers and
    #: decays with brake_tail_tau_s (PX4 SITL: 1.16 / 0.67 m/s 3 / 8 s after a stop from 7.5 m/s)
    brake_tail_fraction: float = 0.2
    brake_tail_tau_s: float = 10.0
    tau_z_s: float = 0.4
    acc_z_max_m_s2: float = 3.0
    kp_xy_1_s: float = 0.95  # MPC_XY_P
    kp_z_1_s: float = 1.0  # MPC_Z_P
    kp_yaw_1_s: float = 2.8  # MC_YAW_P (PX4: 2.4° short of a 90° offboard yaw step after 1 s, measured)
    drag_1_s: float = 0.1  # tilt needed per m/s of steady speed (display only)
    #: the airframe's linear drag that PX4's velocity integrator holds against, m/s² per m/s (SIH:
    #: tan(tilt) ≈ 0.1 per m/s at cruise, so ≈ 0.98); sets how an acceleration feed-forward acts
    drag_acc_1_s: float = 0.98
    max_fall_m_s: float = 20.0
    wind_coupling: float = 0.05
    gust_tau_s: float = 3.0
    gps_tau_s: float = 2.0

    def __post_init__(self) -> None:
        for name in ("tau_fast_s", "tau_slow_s", "brake_tail_tau_s", "tau_z_s", "acc_z_max_m_s2",
                     "gust_tau_s", "gps_tau_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ConfigError(f"response.{name}", f"must be a positive finite number, got {v!r}")
        if not (math.isfinite(self.drag_acc_1_s) and self.drag_acc_1_s >= 0.0):
            raise ConfigError("response.drag_acc_1_s",
                              f"must be a finite number >= 0, got {self.drag_acc_1_s!r}")
        if not 0.0 <= self.fast_fraction <= 1.0:
            raise ConfigError("response.fast_fraction", "must be within 0..1")
        if not 0.0 <= self.brake_tail_fraction <= 1.0:
            raise ConfigError("response.brake_tail_fraction", "must be within 0..1")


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
    (MPC_Z_VEL_MAX_UP), ``max_speed_down_m_s`` (MPC_Z_VEL_MAX_DN), ``max_acc_xy_m_s2`` (MPC_ACC_HOR_MAX),
    ``max_yaw_rate_rad_s`` (MPC_YAWRAUTO_MAX), ``gimbal_rate_rad_s``, ``gimbal_pitch_min/max_rad``.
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
        self._v_fast = np.zeros((n, 2))
        self._v_slow = np.zeros((n, 2))
        self._v_tail = np.zeros((n, 2))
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
        arrays = b"".join(a.tobytes() for a in vars(self).values() if isinstance(a, np.ndarray))
        return (dt_s, self.response, self.ground_down_m, arrays)

    def _lag_targets(self, v_des_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Targets of the fast and the slow lag: ``v_des`` each, moved by the acceleration feed-forward
        (``v_des + a_ff/P``, ``v_des − a_ff/d``; d = drag_acc_1_s, P = d·a/(1 − a))."""
        a_ff = np.where(np.isfinite(self.sp_acc_ned_m_s2[:, :2]), self.sp_acc_ned_m_s2[:, :2], 0.0)
        r = self.response
        d = r.drag_acc_1_s
        if not a_ff.any() or d <= 0.0 or r.fast_fraction >= 1.0:
            return v_des_xy, v_des_xy
        p_gain = d * r.fast_fraction / (1.0 - r.fast_fraction) if r.fast_fraction > 0 else math.inf
        return v_des_xy + a_ff / p_gain, v_des_xy - a_ff / d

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
        lim_xy = np.fmin(self.max_speed_xy_m_s, self.sp_speed_xy_m_s)
        sp_xy = np.hypot(v_des[:, 0], v_des[:, 1])
        scale = np.where(sp_xy > lim_xy, lim_xy / np.maximum(sp_xy, 1e-12), 1.0)
        v_des[:, :2] *= scale[:, None]
        lim_up = np.fmin(self.max_speed_up_m_s, self.sp_speed_up_m_s)
        v_des[:, 2] = np.clip(v_des[:, 2], -lim_up, self.max_speed_down_m_s)

        # two parallel first-order lags (xy), with |Δv_xy| ≤ a_max dt; an acceleration feed-forward
        # moves their targets (module doc): v_f → v_des + a_ff/P, v_s → v_des − a_ff/d
        a = r.fast_fraction
        tgt_f, tgt_s = self._lag_targets(v_des[:, :2])
        dvf = (tgt_f - self._v_fast) * (1.0 - math.exp(-dt / r.tau_fast_s))
        # the slow tail only while gaining speed along the current motion; braking and turning are
        # quick (drag helps): slow lag iff v_s,target · v_s ≥ ‖v_s‖²
        vs = self._v_slow
        gaining = (tgt_s[:, 0] * vs[:, 0] + tgt_s[:, 1] * vs[:, 1]) >= (vs[:, 0] ** 2 + vs[:, 1] ** 2)
        k_s = np.where(gaining, 1.0 - math.exp(-dt / r.tau_slow_s), 1.0 - math.exp(-dt / r.tau_fast_s))
        dvs = (tgt_s - vs) * k_s[:, None]
        # braking tail: w ← w e^(−dt/τ_t) − c Δv_s while not gaining (PX4's integrator unwinding)
        dvw = np.where(gaining[:, None], 0.0, -r.brake_tail_fraction * dvs)
        self._v_tail *= math.exp(-dt / r.brake_tail_tau_s)
        dv = a * dvf + (1.0 - a) * dvs + dvw
        dv_n = np.hypot(dv[:, 0], dv[:, 1])
        lim = self.max_acc_xy_m_s2 * dt
        k = np.where(dv_n > lim, lim / np.maximum(dv_n, 1e-12), 1.0)
        self._v_fast += dvf * k[:, None]
        self._v_slow += dvs * k[:, None]
        self._v_tail += dvw * k[:, None]
        v_xy = a * self._v_fast + (1.0 - a) * self._v_slow + self._v_tail

        # vertical: v̇_z = (v_des,z − v_z)/τ_z, |a_z| ≤ a_z,max
        dvz = (v_des[:, 2] - v[:, 2]) * (1.0 - math.exp(-dt / r.tau_z_s))
        dvz = np.clip(dvz, -r.acc_z_max_m_s2 * dt, r.acc_z_max_m_s2 * dt)
        v_z = v[:, 2] + dvz

        # motors off: free fall in the air, nothing on the ground
        off = ~self.motors_on
        if np.any(off):
            v_z = np.where(off, np.minimum(v[:, 2] + G_M_S2 * dt, r.max_fall_m_s), v_z)
            v_xy = np.where(off[:, None], v[:, :2] * math.exp(-dt), v_xy)
            self._v_fast[off] = v_xy[off]
            self._v_slow[off] = v_xy[off]
            self._v_tail[off] = 0.0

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
        self._v_fast[resting] = 0.0
        self._v_slow[resting] = 0.0
        self._v_tail[resting] = 0.0
        self.on_ground = ground
        self.acc_ned_m_s2 = (v_new - v_old) / dt
        self.vel_ned_m_s = v_new

        # yaw: ψ̇ = clip(K wrap(ψ_sp − ψ) + ψ̇_sp, ±max) (PX4: the rate is the angle's feed-forward)
        # or clip(ψ̇_sp, ±max)
        yaw_err = (self.sp_yaw_rad - self.yaw_rad + np.pi) % (2 * np.pi) - np.pi
        rate = np.where(
            np.isfinite(self.sp_yaw_rad),
            r.kp_yaw_1_s * _nan_to_zero(yaw_err),
            0.0,
        ) + _nan_to_zero(self.sp_yaw_rate_rad_s)
        rate = np.clip(rate, -self.max_yaw_rate_rad_s, self.max_yaw_rate_rad_s)
        rate[off | resting] = 0.0
        self.yaw_rate_rad_s = rate
        self.yaw_rad = (self.yaw_rad + rate * dt + np.pi) % (2 * np.pi) - np.pi

        # tilt: θ = −atan((a_fwd + c_d v_fwd)/g), φ = atan((a_right + c_d v_right)/g)
        c, s = np.cos(self.yaw_rad), np.sin(self.yaw_rad)
        ax = self.acc_ned_m_s2[:, 0] + r.drag_1_s * v_new[:, 0]
        ay = self.acc_ned_m_s2[:, 1] + r.drag_1_s * v_new[:, 1]
        a_fwd, a_right = c * ax + s * ay, -s * ax + c * ay
        self.pitch_rad = np.where(ground, 0.0, -np.arctan(a_fwd / G_M_S2))
        self.roll_rad = np.where(ground, 0.0, np.arctan(a_right / G_M_S2))

        self._step_gimbal(dt)
        if self.gps_noise_m > 0:
            # OU GPS error: de = −e/τ dt + σ sqrt(2 dt/τ) N(0, 1)
            self.gps_err_ned_m += -self.gps_err_ned_m * dt / r.gps_tau_s + self.gps_noise_m * math.sqrt(
                2 * dt / r.gps_tau_s
            ) * self.rng.standard_normal((self.n, 3))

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
        yerr = (ytgt - self.gimbal_yaw_rad + np.pi) % (2 * np.pi) - np.pi
        d_yaw = np.where(
            np.isfinite(ytgt),
            np.clip(_nan_to_zero(yerr), -lim, lim),
            np.clip(_nan_to_zero(self.gimbal_sp_yaw_rate_rad_s) * dt, -lim, lim),
        )
        self.gimbal_yaw_rad = (self.gimbal_yaw_rad + d_yaw + np.pi) % (2 * np.pi) - np.pi
        fx = self.camera_fixed
        if fx.any():  # no gimbal: the camera looks along the heading (its pitch has no setpoints)
            self.gimbal_yaw_rad[fx] = self.yaw_rad[fx]

    # ------------------------------------------------------------------------------------------
    def reported_pos_ned_m(self) -> np.ndarray:
        """Position as the vehicle's estimator reports it: truth + GPS error (N, 3)."""
        return self.pos_ned_m + self.gps_err_ned_m if self.gps_noise_m > 0 else self.pos_ned_m
