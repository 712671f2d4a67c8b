"""Ground-target motions in world NED on the ground plane (down = 0).

Every motion is a pure function of its own clock ``t_s`` (seconds since the target started),
vectorised over time: ``state(t_s)`` accepts a scalar or an array of shape (K,) and returns
``(pos_ned_m, vel_ned_m_s)`` of shape (3,) or (K, 3).  Before ``t = 0`` a motion rests at its
start point.  Motions (``kind`` in the scenario file):

* ``paper``        ``v_q(t) = [|t sin t|, |t cos t|, 0]`` (the paper's Sec. V), closed-form integral
  ``p_N(t) = π n(n+1) + (−1)^n (sin t − t cos t)``, ``n = ⌊t/π⌋``;
  ``p_E(t) = π m² − 1 + (−1)^m (cos t + t sin t)``, ``m = ⌊(t + π/2)/π⌋``.
* ``line``         ``p(t) = p0 + v t``, ``v = s [cos ψ, sin ψ, 0]``.
* ``circle``       ``p(t) = c + r [cos φ, sin φ, 0]``, ``φ = φ0 ± (s/r) t``.
* ``figure_eight`` Gerono lemniscate ``p = c + R_ψ [a sin ωt, (a/2) sin 2ωt]`` with ω chosen so that the
  peak speed ``√2 a ω`` (reached at the crossing point) equals ``speed_m_s``.
* ``random_walk``  velocity is an Ornstein–Uhlenbeck process sampled every ``dt_s`` from an injected
  ``np.random.Generator`` — ``v_{k+1} = v_k + (μ − v_k) dt/τ + σ √(2 dt/τ) ξ_k`` — position its exact
  trapezoidal integral; the sample sequence is drawn in fixed-size chunks so the result depends
  only on the seed, never on the order of the queries.
* ``stop_and_go``  moves along a heading with a trapezoidal speed profile: accelerate at ``accel_m_s2``
  to ``speed_m_s``, cruise, decelerate, stand still for ``stop_s``; period repeats.
* ``route``        a car on a street route (:mod:`sim_bridge.world.route`): straight legs between
  ``points_ne_m``, corners rounded by fillets, speed from rest to rest within ``accel_m_s2`` and
  ``max_lat_accel_m_s2``.

Speed / acceleration caps are not a pure function of t for arbitrary motions; :class:`Target`
(the runner-facing object) applies them by following the motion with a rate-limited velocity
(see :meth:`Target.update`); without caps it reproduces the motion exactly.

:class:`Target` also owns the clock offset: with ``start = 'on_first_offboard'`` the runner calls
:meth:`Target.start` with the simulation time at which the first vehicle entered OFFBOARD — the
motion's ``t = 0`` then means what it means in the paper.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from sim_bridge.world.motion_core import motion_output, motion_times, ne_to_ned, origin_ned
from sim_bridge.world.route import RouteMotion, route_path
from swarm_ctl.errors import ConfigError, GeometryError

__all__ = [
    "TargetMotion", "TargetState", "PaperMotion", "LineMotion", "CircleMotion", "FigureEightMotion",
    "RandomWalkMotion", "StopAndGoMotion", "RouteMotion", "route_path", "Target", "motion_from_config",
    "target_from_config",
]


@dataclass(frozen=True, slots=True)
class TargetState:
    """Ground-truth target state at simulation time ``time_s`` (NED, m and m/s).

    ``heading_rad`` is the direction of travel (yaw of the target box), kept when the target stops.
    ``t_motion_s`` is the motion clock (NaN before the target started).
    """

    time_s: float
    t_motion_s: float
    pos_ned_m: np.ndarray
    vel_ned_m_s: np.ndarray
    heading_rad: float
    started: bool


@runtime_checkable
class TargetMotion(Protocol):
    """A target motion: ``state(t_s) -> (pos_ned_m, vel_ned_m_s)``; t scalar -> (3,), t (K,) -> (K, 3)."""

    def state(self, t_s) -> tuple[np.ndarray, np.ndarray]: ...


@dataclass(frozen=True)
class PaperMotion:
    """The paper's target: ``v_q(t) = [|t sin t|, |t cos t|, 0]`` m/s from ``start_ned_m`` at t = 0."""

    start_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def state(self, t_s) -> tuple[np.ndarray, np.ndarray]:
        t, scalar = motion_times(t_s)
        tt = np.maximum(t, 0.0)
        # p_N = π n(n+1) + (−1)^n (sin t − t cos t),  n = ⌊t/π⌋   (∫ s|sin s| ds, piecewise by sign)
        n = np.floor(tt / np.pi)
        pn = np.pi * n * (n + 1) + (-1.0) ** n * (np.sin(tt) - tt * np.cos(tt))
        # p_E = π m² − 1 + (−1)^m (cos t + t sin t),  m = ⌊(t + π/2)/π⌋   (∫ s|cos s| ds)
        m = np.floor((tt + np.pi / 2) / np.pi)
        pe = np.pi * m * m - 1.0 + (-1.0) ** m * (np.cos(tt) + tt * np.sin(tt))
        v = ne_to_ned(np.abs(tt * np.sin(tt)), np.abs(tt * np.cos(tt)))
        return motion_output(origin_ned(self.start_ned_m) + ne_to_ned(pn, pe), v, scalar)


@dataclass(frozen=True)
class LineMotion:
    """``p(t) = p0 + s t [cos ψ, sin ψ, 0]`` (ψ = ``heading_rad`` from north towards east)."""

    start_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    heading_rad: float = 0.0
    speed_m_s: float = 5.0

    def state(self, t_s) -> tuple[np.ndarray, np.ndarray]:
        t, scalar = motion_times(t_s)
        tt = np.maximum(t, 0.0)
        d = np.array([math.cos(self.heading_rad), math.sin(self.heading_rad), 0.0])
        moving = (t >= 0)[:, None]
        p = origin_ned(self.start_ned_m) + self.speed_m_s * tt[:, None] * d
        v = np.where(moving, self.speed_m_s * d, 0.0) * np.ones_like(p)
        return motion_output(p, v, scalar)


@dataclass(frozen=True)
class CircleMotion:
    """``p(t) = c + r [cos φ, sin φ, 0]``, ``φ(t) = φ0 + σ (s/r) t`` (σ = +1 clockwise seen from above)."""

    center_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    radius_m: float = 50.0
    speed_m_s: float = 5.0
    phase0_rad: float = math.pi
    clockwise: bool = True

    def state(self, t_s) -> tuple[np.ndarray, np.ndarray]:
        t, scalar = motion_times(t_s)
        tt = np.maximum(t, 0.0)
        w = (1.0 if self.clockwise else -1.0) * self.speed_m_s / self.radius_m
        phi = self.phase0_rad + w * tt
        c = origin_ned(self.center_ned_m)
        p = c + self.radius_m * ne_to_ned(np.cos(phi), np.sin(phi))
        # v = r φ̇ [−sin φ, cos φ, 0]
        v = self.radius_m * w * ne_to_ned(-np.sin(phi), np.cos(phi)) * (t >= 0)[:, None]
        return motion_output(p, v, scalar)


def _eight_peak_speed_factor() -> float:
    """max_θ ‖(cos θ, cos 2θ)‖ for the Gerono lemniscate (a sin θ, (a/2) sin 2θ): √2 at θ = 0."""
    return math.sqrt(2.0)


@dataclass(frozen=True)
class FigureEightMotion:
    """Gerono lemniscate ``p = c + R_ψ [a sin ωt, (a/2) sin 2ωt, 0]`` starting at its crossing point.

    ``v = R_ψ a ω [cos ωt, cos 2ωt, 0]``; its peak ``√2 a ω`` (at the crossing) equals ``speed_m_s``,
    so ``ω = speed_m_s / (√2 a)``; the lap time is ``2π/ω``.
    """

    center_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    half_length_m: float = 60.0
    speed_m_s: float = 8.0
    heading_rad: float = 0.0

    @property
    def omega_rad_s(self) -> float:
        return self.speed_m_s / (_eight_peak_speed_factor() * self.half_length_m)

    def state(self, t_s) -> tuple[np.ndarray, np.ndarray]:
        t, scalar = motion_times(t_s)
        tt = np.maximum(t, 0.0)
        a, w = self.half_length_m, self.omega_rad_s
        ch, sh = math.cos(self.heading_rad), math.sin(self.heading_rad)
        x, y = a * np.sin(w * tt), 0.5 * a * np.sin(2 * w * tt)
        vx, vy = a * w * np.cos(w * tt), a * w * np.cos(2 * w * tt)
        moving = t >= 0
        p = origin_ned(self.center_ned_m) + ne_to_ned(ch * x - sh * y, sh * x + ch * y)
        v = ne_to_ned(ch * vx - sh * vy, sh * vx + ch * vy) * moving[:, None]
        return motion_output(p, v, scalar)


@dataclass
class RandomWalkMotion:
    """Ornstein–Uhlenbeck velocity random walk (deterministic for a given generator seed).

    ``v_{k+1} = v_k + (μ − v_k) dt/τ + σ √(2 dt/τ) ξ_k``, ξ ~ N(0, I₂); μ = ``mean_vel_ne_m_s``;
    ``σ`` = ``speed_sigma_m_s`` (stationary per-axis spread); speeds above ``max_speed_m_s`` are
    scaled back.  Position ``p_{k+1} = p_k + (v_k + v_{k+1}) dt / 2``; between samples ``state``
    interpolates velocity linearly and position exactly (quadratic), so ``ṗ = v`` everywhere.
    """

    rng: np.random.Generator
    start_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    mean_vel_ne_m_s: tuple[float, float] = (0.0, 0.0)
    speed_sigma_m_s: float = 3.0
    tau_s: float = 10.0
    dt_s: float = 0.1
    max_speed_m_s: float = 10.0
    _chunk: int = 1024
    _v: np.ndarray = field(init=False, repr=False)
    _p: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if self.dt_s <= 0 or self.tau_s <= 0:
            raise GeometryError("random walk dt_s and tau_s must be > 0")
        self._v = np.zeros((1, 2))
        self._p = origin_ned(self.start_ned_m)[None, :2].copy()

    def _extend(self, k_needed: int) -> None:
        mu = np.asarray(self.mean_vel_ne_m_s, dtype=float)
        a = self.dt_s / self.tau_s
        while self._v.shape[0] <= k_needed:
            xi = self.rng.standard_normal((self._chunk, 2))
            v = np.empty((self._chunk, 2))
            last = self._v[-1]
            for i in range(self._chunk):
                nxt = last + (mu - last) * a + self.speed_sigma_m_s * math.sqrt(2 * a) * xi[i]
                sp = math.hypot(nxt[0], nxt[1])
                if sp > self.max_speed_m_s:
                    nxt = nxt * (self.max_speed_m_s / sp)
                v[i] = last = nxt
            prev = np.vstack([self._v[-1:], v[:-1]])
            p = self._p[-1] + np.cumsum(0.5 * (prev + v) * self.dt_s, axis=0)
            self._v = np.vstack([self._v, v])
            self._p = np.vstack([self._p, p])

    def state(self, t_s) -> tuple[np.ndarray, np.ndarray]:
        t, scalar = motion_times(t_s)
        tt = np.maximum(t, 0.0)
        k = np.floor(tt / self.dt_s).astype(int)
        self._extend(int(k.max()) + 1)
        tau = tt - k * self.dt_s
        v0, v1 = self._v[k], self._v[k + 1]
        frac = (tau / self.dt_s)[:, None]
        v = v0 + (v1 - v0) * frac
        p = self._p[k] + v0 * tau[:, None] + 0.5 * (v1 - v0) / self.dt_s * tau[:, None] ** 2
        v = v * (t >= 0)[:, None]
        down = origin_ned(self.start_ned_m)[2]
        pos = np.concatenate([p, np.full((p.shape[0], 1), down)], axis=1)
        vel = np.concatenate([v, np.zeros((v.shape[0], 1))], axis=1)
        return motion_output(pos, vel, scalar)


@dataclass(frozen=True)
class StopAndGoMotion:
    """Straight-line stop-and-go: per period, accelerate (a), cruise at s, brake (a), stand ``stop_s``.

    Per-period phases: ``t_a = s/a`` ramp up, ``go_s`` cruise, ``t_a`` ramp down, ``stop_s`` still;
    distance per period ``D = s (t_a + go_s)``.  Speed ``s(τ)`` is trapezoidal,
    ``p = p0 + d(t) [cos ψ, sin ψ, 0]``.
    """

    start_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    heading_rad: float = 0.0
    speed_m_s: float = 5.0
    accel_m_s2: float = 2.0
    go_s: float = 10.0
    stop_s: float = 5.0

    def state(self, t_s) -> tuple[np.ndarray, np.ndarray]:
        t, scalar = motion_times(t_s)
        tt = np.maximum(t, 0.0)
        s, a = self.speed_m_s, self.accel_m_s2
        ta = s / a
        period = 2 * ta + self.go_s + self.stop_s
        per_dist = s * (ta + self.go_s)
        k = np.floor(tt / period)
        tau = tt - k * period
        t1, t2, t3 = ta, ta + self.go_s, 2 * ta + self.go_s
        # trapezoid: ½aτ² | ½a t_a² + s(τ−t_a) | D − ½a(t3−τ)² | D
        d_up = 0.5 * a * tau**2
        d_cruise = 0.5 * a * ta**2 + s * (tau - t1)
        d_down = per_dist - 0.5 * a * (t3 - tau) ** 2
        dist = np.select([tau < t1, tau < t2, tau < t3], [d_up, d_cruise, d_down], per_dist)
        phases = [tau < t1, tau < t2, tau < t3]
        speed = np.select(phases, [a * tau, np.full_like(tau, s), a * (t3 - tau)], 0.0)
        speed = speed * (t >= 0)
        d = np.array([math.cos(self.heading_rad), math.sin(self.heading_rad), 0.0])
        p = origin_ned(self.start_ned_m) + (k * per_dist + dist)[:, None] * d
        v = speed[:, None] * d
        return motion_output(p, v, scalar)


class Target:
    """Runner-facing target: motion + start rule + clock offset + speed/accel caps.

    * ``start_on_first_offboard=False``: the motion clock is ``t = time_s − clock_offset_s``
      with offset 0 (the motion starts at simulation time 0).
    * ``True``: the target rests at the motion's ``t = 0`` point until :meth:`start` is called
      (the runner calls it once, with the sim time at which the first vehicle entered OFFBOARD).

    Caps (``max_speed_m_s``, ``max_accel_m_s2``; ``None`` = none): the capped target follows the
    motion with ``v_cmd = v_m + k_p (p_m − p)``, limited to ``‖v − v_prev‖ ≤ a_max dt`` and
    ``‖v‖ ≤ v_max``; ``p += v dt``.  Uncapped, :meth:`update` returns the motion state exactly.
    :meth:`update` must be called with non-decreasing times (it is stateful only when capped).
    """

    #: position-following gain of the capped follower (1/s)
    FOLLOW_GAIN_1_S = 1.0

    def __init__(self, motion: TargetMotion, *, start_on_first_offboard: bool = False,
                 max_speed_m_s: float | None = None, max_accel_m_s2: float | None = None,
                 system_id: int = 200) -> None:
        self.motion = motion
        self.system_id = system_id
        self.start_on_first_offboard = start_on_first_offboard
        self.max_speed_m_s = max_speed_m_s
        self.max_accel_m_s2 = max_accel_m_s2
        self.clock_offset_s: float | None = None if start_on_first_offboard else 0.0
        p0, _ = motion.state(0.0)
        self._p = np.asarray(p0, float).copy()
        self._v = np.zeros(3)
        self._last_time_s: float | None = None
        self._heading = 0.0

    @property
    def capped(self) -> bool:
        return self.max_speed_m_s is not None or self.max_accel_m_s2 is not None

    @property
    def started(self) -> bool:
        return self.clock_offset_s is not None

    def start(self, time_s: float) -> None:
        """Start the motion clock at simulation time ``time_s`` (idempotent: the first call wins)."""
        if self.clock_offset_s is None:
            self.clock_offset_s = float(time_s)

    def motion_time(self, time_s: float) -> float:
        """Motion clock ``t = time_s − clock_offset_s`` (NaN before start)."""
        return math.nan if self.clock_offset_s is None else float(time_s) - self.clock_offset_s

    def update(self, time_s: float) -> TargetState:
        """Ground-truth state at simulation time ``time_s``."""
        t = self.motion_time(time_s)
        tm = t if math.isfinite(t) else 0.0
        pm, vm = self.motion.state(tm)
        pm, vm = np.asarray(pm, float), np.asarray(vm, float) * (1.0 if math.isfinite(t) else 0.0)
        if not self.capped:
            p, v = pm, vm
        else:
            dt = 0.0 if self._last_time_s is None else max(0.0, float(time_s) - self._last_time_s)
            p, v = self._follow(pm, vm, dt)
        self._last_time_s = float(time_s)
        sp = math.hypot(v[0], v[1])
        if sp > 1e-6:
            self._heading = math.atan2(v[1], v[0])
        return TargetState(float(time_s), t, p.copy(), v.copy(), self._heading, math.isfinite(t))

    def _follow(self, pm: np.ndarray, vm: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        if dt <= 0.0:
            return self._p, self._v
        # v_cmd = v_m + k_p (p_m − p), then |Δv| ≤ a_max dt, |v| ≤ v_max
        v_cmd = vm + self.FOLLOW_GAIN_1_S * (pm - self._p)
        v_cmd[2] = 0.0
        if self.max_accel_m_s2 is not None:
            dv = v_cmd - self._v
            n = float(np.linalg.norm(dv))
            lim = self.max_accel_m_s2 * dt
            if n > lim:
                v_cmd = self._v + dv * (lim / n)
        if self.max_speed_m_s is not None:
            n = float(np.linalg.norm(v_cmd))
            if n > self.max_speed_m_s:
                v_cmd = v_cmd * (self.max_speed_m_s / n)
        # p += ½ (v_prev + v) dt
        self._p = self._p + 0.5 * (self._v + v_cmd) * dt
        self._p[2] = pm[2]
        self._v = v_cmd
        return self._p, self._v


def motion_from_config(cfg, rng: np.random.Generator | None = None) -> TargetMotion:
    """Build the motion named by ``cfg.motion`` (a :mod:`sim_bridge.scenario` motion section).

    ``rng`` is required for ``random_walk`` (pass a generator derived from the scenario seed).
    """
    m = cfg.motion if hasattr(cfg, "motion") else cfg
    kind = m.kind
    start = tuple(getattr(m, "start_ned_m", (0.0, 0.0, 0.0)))
    if kind == "paper":
        return PaperMotion(start)
    if kind == "line":
        return LineMotion(start, math.radians(m.heading_deg), m.speed_m_s)
    if kind == "circle":
        return CircleMotion(tuple(m.center_ned_m), m.radius_m, m.speed_m_s, math.radians(m.phase0_deg),
                            m.clockwise)
    if kind == "figure_eight":
        return FigureEightMotion(tuple(m.center_ned_m), m.half_length_m, m.speed_m_s,
                                 math.radians(m.heading_deg))
    if kind == "random_walk":
        if rng is None:
            raise ConfigError("target.motion", "random_walk needs a np.random.Generator (rng)")
        return RandomWalkMotion(rng, start, tuple(m.mean_vel_ne_m_s), m.speed_sigma_m_s, m.tau_s, m.dt_s,
                                m.max_speed_m_s)
    if kind == "stop_and_go":
        return StopAndGoMotion(start, math.radians(m.heading_deg), m.speed_m_s, m.accel_m_s2, m.go_s,
                               m.stop_s)
    if kind == "route":
        return RouteMotion(tuple(tuple(p) for p in m.points_ne_m), m.speed_m_s,
                           None if m.leg_speeds_m_s is None else tuple(m.leg_speeds_m_s), m.turn_radius_m,
                           m.max_lat_accel_m_s2, m.accel_m_s2, m.closed, m.laps)
    raise ConfigError("target.motion.kind", f"unknown motion kind {kind!r}")


def target_from_config(cfg, rng: np.random.Generator | None = None) -> Target:
    """A :class:`Target` from a scenario ``target`` section (:class:`sim_bridge.scenario.TargetConfig`)."""
    return Target(motion_from_config(cfg, rng), start_on_first_offboard=cfg.start == "on_first_offboard",
                  max_speed_m_s=cfg.max_speed_m_s, max_accel_m_s2=cfg.max_accel_m_s2, system_id=cfg.system_id)
