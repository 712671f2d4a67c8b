"""The pure closed-loop simulation (no MAVLink) of N camera UAVs tracking a moving ground target.

The fast reference for tests and parameter sweeps.  Per step ``k`` (``t_k = k Δt``)::

    camera:     p_C,i = R_NC,iᵀ (p_q − p_i);  uv_i = π(p_C,i)  (detection if in the image; optional
                noise σ_px and dropout probability from an injected np.random.Generator)
    estimator:  'truth' (p_q, v_q) or 'ukf' (one swarm_ctl.estimation.target_ukf.TargetUKF per UAV,
                fed with its own detections, initialised with the given p_q(0), v_q(0))
    controller: q̇_i = compute_command(...)               (swarm_ctl.control.ibvs)
    kinematics: v_i ← v_i + α (v_cmd − v_i),  α = 1 − exp(−Δt/τ)  (α = 1 without lag), or what a
                ``vehicle_model`` flies (e.g. the emulator's PX4-calibrated model, tools/bench_loop.py)
                p_i ← p_i + v_i Δt;  ψ_i ← ψ_i + ψ̇ Δt;  θ_i ← θ_i + θ̇ Δt
                (``camera.mount: fixed``: θ_i = camera.pitch_deg throughout, θ̇ = 0)
    target:     p_q ← p_q + v_q(t_k) Δt                  (the paper's discretised system), or, with
                ``Scenario.target_motion``, (p_q, v_q) = motion.state(t_k) exactly

Metrics are taken from the simulated camera at ``t_k`` (before the step's command acts).

Paper case (§V): UAVs at paper ``[300, 0]``, ``[0, 50]``, ``[0, −100]`` m, 50 m altitude; headings
``−2π/3, −2π/3, 5π/6``; target at the origin with ``v_q(t) = [|t sin t|, |t cos t|, 0]``; Δt = 0.1 s;
200 steps.  Mapping to NED: paper x -> north, paper y -> east, altitude 50 m -> down = −50 m, and the
paper heading θz (measured from x towards y) -> NED yaw (from north towards east) unchanged.
The target speed is ‖v_q‖ = t (20 m/s at t = 20 s), beyond PX4's default limits, so the paper case
runs with :func:`paper_core_config` (wider limits; everything else the paper's Table 1).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from swarm_ctl import metrics
from swarm_ctl.config import ControlConfig, CoreConfig, LimitsConfig, SwarmConfig
from swarm_ctl.control.accel_feedforward import AccelFeedforward
from swarm_ctl.control.ibvs import compute_command
from swarm_ctl.control.velocity_trim import VelocityTrim
from swarm_ctl.errors import ConfigError
from swarm_ctl.geometry.frames import ned_to_camera, rot_ned_from_camera, wrap_pi

log = logging.getLogger(__name__)


class TargetMotionLike(Protocol):
    """A target motion ``state(t_s) -> (pos_ned_m (3,), vel_ned_m_s (3,))`` (as sim_bridge.world.target's)."""

    def state(self, t_s): ...

#: The paper's convergence threshold on the error area e_a.
EA_THRESHOLD = 1e-3
#: Relative speed-match tolerance (UAV speed within 5 % of the target's).
SPEED_TOLERANCE = 0.05
#: The paper's formation: predator–prey term only (k = 10, d_U = 200 m), no bearing spread.
PAPER_SWARM = SwarmConfig(spread_gain=0.0)


class VehicleModelLike(Protocol):
    """Flies N vehicles' commands for one step: ``(pos_ned_m (N, 3), vel_ned_m_s (N, 3), yaw_rad (N,))``
    after ``dt_s`` of the velocity and yaw-rate setpoints, with ``acc_ne_m_s2`` (N, 2) their horizontal
    acceleration feed-forward when one is sent (duck typing: nothing of the emulator here)."""

    def step(self, vel_cmd_ned_m_s: np.ndarray, yaw_rate_rad_s: np.ndarray, dt_s: float,
             acc_ne_m_s2: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...


def paper_target_velocity(t_s: float) -> np.ndarray:
    """``v_q(t) = [|t sin t|, |t cos t|, 0]`` m/s in NED (north, east, down)."""
    return np.array([abs(t_s * math.sin(t_s)), abs(t_s * math.cos(t_s)), 0.0])


def paper_core_config(**overrides) -> CoreConfig:
    """The paper's Table 1 with limits wide enough for its accelerating target (‖v_q‖ = t m/s).

    Limits: horizontal 60 m/s, vertical 10 m/s up and down, 80 m/s² horizontal acceleration (the
    paper's point model has none; UAV 1 starts 204 m too far and must settle by iteration 60), yaw
    and gimbal rates 120 °/s.  Gain: ViSP's adaptive gain with λ(∞) = 1 (the paper's λ), λ(0) = 3,
    λ'(0) = 10 — it only speeds up the small-error tail.  Formation: the paper's predator–prey term
    only (k = 10, d_U = 200 m, ``spread_gain = 0``: no bearing spread, see docs/FORMATION.md), and no
    approach while a camera does not yet see the target (``acquire_approach = False``).
    ``overrides`` replace whole sections (e.g. ``control=ControlConfig()`` for the paper's constant
    λ, ``swarm=SwarmConfig()`` for the mission defaults' bearing spread).
    """
    limits = LimitsConfig(max_speed_xy_m_s=60.0, max_speed_up_m_s=10.0, max_speed_down_m_s=10.0,
                          max_accel_xy_m_s2=80.0, max_yaw_rate_deg_s=120.0, max_gimbal_rate_deg_s=120.0)
    control = ControlConfig(lambda_gain=1.0, lambda_zero=3.0, lambda_slope=10.0, acquire_approach=False)
    return CoreConfig(**{"limits": limits, "control": control, "swarm": PAPER_SWARM, **overrides})


@dataclass(frozen=True, slots=True)
class Scenario:
    """Initial conditions of a run (NED, m, rad). Defaults are the paper's first case.

    ``gimbal_pitch_rad`` is the initial gimbal pitch of every UAV (earth frame, < 0 looks down).
    ``target_velocity`` maps t (s) to the target's NED velocity (3,).  ``target_motion`` (optional)
    overrides both ``target_pos_ned_m`` and ``target_velocity``: any object with
    ``state(t_s) -> (pos_ned_m (3,), vel_ned_m_s (3,))`` — the emulator's pure motions in
    :mod:`sim_bridge.world.target` (``FigureEightMotion``, ``CircleMotion``, …) qualify; nothing is imported
    from there (duck typing), so this module stays free of the emulator.
    """

    uav_pos_ned_m: tuple[tuple[float, float, float], ...] = ((300.0, 0.0, -50.0), (0.0, 50.0, -50.0),
                                                           (0.0, -100.0, -50.0))
    uav_yaw_rad: tuple[float, ...] = (-2.0 * math.pi / 3.0, -2.0 * math.pi / 3.0, 5.0 * math.pi / 6.0)
    gimbal_pitch_rad: float = 0.0
    target_pos_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    target_velocity: Callable[[float], np.ndarray] = paper_target_velocity
    steps: int = 200
    target_motion: TargetMotionLike | None = None

    def __post_init__(self) -> None:
        pos = np.asarray(self.uav_pos_ned_m, dtype=float)
        if pos.ndim != 2 or pos.shape[1] != 3 or pos.shape[0] < 1 or not np.all(np.isfinite(pos)):
            raise ConfigError("scenario.uav_pos_ned_m", f"must be a finite (N, 3) array, got {pos.shape}")
        if len(self.uav_yaw_rad) != pos.shape[0] or not np.all(np.isfinite(self.uav_yaw_rad)):
            raise ConfigError("scenario.uav_yaw_rad", f"must hold {pos.shape[0]} finite headings")
        if self.steps < 1:
            raise ConfigError("scenario.steps", "must be >= 1")
        if not math.isfinite(self.gimbal_pitch_rad):
            raise ConfigError("scenario.gimbal_pitch_rad", "must be finite")
        if self.target_motion is not None and not callable(getattr(self.target_motion, "state", None)):
            raise ConfigError("scenario.target_motion", "must have a state(t_s) -> (pos, vel) method")

    def target_state(self, t_s: float) -> tuple[np.ndarray, np.ndarray] | None:
        """``(p_q, v_q)`` from ``target_motion`` at ``t_s``, or None (then the velocity is integrated)."""
        if self.target_motion is None:
            return None
        pq, vq = self.target_motion.state(float(t_s))
        return np.asarray(pq, dtype=float).reshape(3), np.asarray(vq, dtype=float).reshape(3)


@dataclass(frozen=True, slots=True, eq=False)
class SimResult:
    """Per-step arrays (K steps, N UAVs); state at ``t[k]``, velocity = the one flown over [t_k, t_k+1].

    ``uv_px`` / metrics are NaN where the target is not in a camera's image.  ``reason`` holds the
    controller's reason tag per step and UAV.
    """

    t_s: np.ndarray              # (K,)
    pos_ned_m: np.ndarray        # (K, N, 3)
    vel_ned_m_s: np.ndarray      # (K, N, 3)
    yaw_rad: np.ndarray          # (K, N)
    gimbal_pitch_rad: np.ndarray  # (K, N)
    uv_px: np.ndarray            # (K, N, 2)
    seen: np.ndarray             # (K, N) bool
    e: np.ndarray                # (K, N, 3) controller feature error s − s*
    e_x: np.ndarray              # (K, N)
    e_y: np.ndarray
    e_z: np.ndarray
    e_a: np.ndarray
    target_pos_ned_m: np.ndarray  # (K, 3)
    target_vel_ned_m_s: np.ndarray  # (K, 3)
    est_pos_ned_m: np.ndarray    # (K, N, 3)
    est_vel_ned_m_s: np.ndarray  # (K, N, 3)
    reason: np.ndarray           # (K, N) str
    cfg: CoreConfig = field(repr=False, default_factory=CoreConfig)

    @property
    def n_uav(self) -> int:
        return self.pos_ned_m.shape[1]

    @property
    def speed_ratio(self) -> np.ndarray:
        """``‖v_i‖ / ‖v_q‖`` (K, N) (NaN where the target is at rest)."""
        vq = np.linalg.norm(self.target_vel_ned_m_s, axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.linalg.norm(self.vel_ned_m_s, axis=2) / np.where(vq > 0, vq, np.nan)[:, None]


def _camera_metrics(uv_px: np.ndarray, rel_pos_m: np.ndarray, seen: np.ndarray,
                    cfg: CoreConfig) -> tuple[np.ndarray, ...]:
    """:func:`swarm_ctl.metrics.view_errors` where the target is in view, NaN elsewhere (e_z everywhere)."""
    e_x, e_y, e_a = (np.full(seen.shape, np.nan) for _ in range(3))
    cam = cfg.camera.model()
    if seen.any():
        ve = metrics.view_errors(uv_px[seen], rel_pos_m[seen], cam, cfg.control.desired_distance_m)
        e_x[seen], e_y[seen], e_a[seen] = ve.e_x, ve.e_y, ve.e_a
    e_z = metrics.range_error(rel_pos_m, cfg.control.desired_distance_m)
    return e_x, e_y, e_z, e_a


def simulate(cfg: CoreConfig | None = None, scenario: Scenario | None = None, *,
             estimator: str = "truth", pixel_noise_px: float = 0.0, dropout_prob: float = 0.0,
             velocity_lag_s: float = 0.0, share_detections: bool = False,
             vehicle_model: VehicleModelLike | None = None, estimate_truth: str | None = None,
             ray_delay_steps: int = 0, detection_delay_steps: int = 0,
             rng: np.random.Generator | None = None) -> SimResult:
    """Run the closed loop; see the module docstring. ``rng`` is required for noise or dropout.

    ``share_detections`` (with ``estimator='ukf'``): each UAV's filter also fuses the other UAVs'
    detections of the step (as if exchanged over the swarm bus), else only its own.
    ``vehicle_model`` flies the commands instead of the first-order lag (started at the scenario's
    positions and headings, e.g. the emulator's PX4-calibrated vehicle model through
    ``tools/bench_loop.py``); the controller is then told the velocity it reports.
    ``estimate_truth`` (with ``estimator='ukf'``): ``'position'`` or ``'velocity'`` — that half of
    every estimate is replaced by the truth (an ablation: what each half of the estimate costs).
    ``detection_delay_steps``: each UAV's own detection (pixel and filter input, stamped with its
    capture time) arrives this many steps late (a video stream's latency); ``ray_delay_steps``: the
    other UAVs' detections do (the bus's delay).
    """
    cfg = cfg if cfg is not None else paper_core_config()
    sc = scenario if scenario is not None else Scenario()
    if estimator not in ("truth", "ukf"):
        raise ConfigError("estimator", f"must be 'truth' or 'ukf', got {estimator!r}")
    if not (pixel_noise_px >= 0 and 0.0 <= dropout_prob <= 1.0 and velocity_lag_s >= 0):
        raise ConfigError("simulate", "pixel_noise_px >= 0, 0 <= dropout_prob <= 1, velocity_lag_s >= 0")
    if ray_delay_steps < 0 or detection_delay_steps < 0:
        raise ConfigError("simulate", "ray_delay_steps and detection_delay_steps must be >= 0")
    if (pixel_noise_px > 0 or dropout_prob > 0) and rng is None:
        raise ConfigError("rng", "an np.random.Generator is required for pixel noise or dropout")
    if estimate_truth not in (None, "position", "velocity") or (estimate_truth and estimator != "ukf"):
        raise ConfigError("estimate_truth", f"must be None, 'position' or 'velocity' (with estimator='ukf'), "
                          f"got {estimate_truth!r}")

    dt = cfg.control.dt_s
    cam = cfg.camera.model()
    K, N = sc.steps, len(sc.uav_pos_ned_m)
    pos = np.array(sc.uav_pos_ned_m, dtype=float)
    vel = np.zeros((N, 3))
    yaw = np.array(sc.uav_yaw_rad, dtype=float)
    # a fixed camera (camera.mount 'fixed') stays at camera.pitch_deg; 'auto' / 'gimbal' = a gimbal
    fixed = cfg.camera.mount == "fixed"
    pitch = np.full(N, cfg.camera.pitch_rad if fixed else sc.gimbal_pitch_rad)
    tgt = np.array(sc.target_pos_ned_m, dtype=float)
    st0 = sc.target_state(0.0)
    if st0 is not None:
        tgt = st0[0].copy()
    alpha = 1.0 if velocity_lag_s == 0 else 1.0 - math.exp(-dt / velocity_lag_s)
    # then the controller is told the measured velocity
    lagged = velocity_lag_s > 0 or vehicle_model is not None
    cmd_prev = np.zeros((N, 3))
    trims = [VelocityTrim.from_config(cfg.control, fixed_camera=fixed) for _ in range(N)] if lagged else []
    # the drag fed forward with each setpoint, as the agent sends it (only a vehicle model uses it)
    accel_ffs = [AccelFeedforward.from_config(cfg.control, fixed_camera=fixed) for _ in range(N)]
    send_ff = vehicle_model is not None and accel_ffs[0].enabled
    gamma2 = cfg.swarm.range_m**2

    ukfs = []
    # the detections of the last steps (what arrives late): (pixels, in view, observations)
    keep = 1 + max(ray_delay_steps, detection_delay_steps)
    obs_hist: list[tuple] = []
    if estimator == "ukf":
        from swarm_ctl.estimation.observation import CameraObservation
        from swarm_ctl.estimation.target_ukf import TargetUKF

        v0 = np.asarray(sc.target_velocity(0.0), dtype=float) if st0 is None else st0[1]
        for _ in range(N):
            f = TargetUKF(cfg.estimator, cam)
            f.initialise(tgt, v0, 0.0)
            ukfs.append(f)

    out = {name: np.full((K, N, 3), np.nan) for name in ("pos", "vel", "e", "est_p", "est_v")}
    yaw_h, pitch_h = np.zeros((K, N)), np.zeros((K, N))
    uv_h, seen_h = np.full((K, N, 2), np.nan), np.zeros((K, N), dtype=bool)
    rel_h = np.zeros((K, N, 3))
    tp_h, tv_h = np.zeros((K, 3)), np.zeros((K, 3))
    reason_h = np.empty((K, N), dtype=object)

    for k in range(K):
        t = k * dt
        exact = sc.target_state(t)
        if exact is None:
            vq = np.asarray(sc.target_velocity(t), dtype=float)
        else:
            tgt, vq = exact
        R_NC = rot_ned_from_camera(yaw, pitch)  # (N, 3, 3)
        p_cam = ned_to_camera(tgt[None, :], pos, R_NC)  # (N, 3)
        uv, valid = cam.project_many(p_cam)
        seen = valid & cam.in_fov(uv)
        out["pos"][k], yaw_h[k], pitch_h[k] = pos, yaw, pitch
        uv_h[k] = np.where(seen[:, None], uv, np.nan)
        seen_h[k] = seen
        rel_h[k] = tgt[None, :] - pos
        tp_h[k], tv_h[k] = tgt, vq

        det = uv.copy()
        if pixel_noise_px > 0:
            det = det + rng.normal(0.0, pixel_noise_px, size=det.shape)
        have = seen.copy()
        if dropout_prob > 0:
            have &= rng.random(N) >= dropout_prob
        have &= cam.in_fov(det)
        obs_hist.append((det, have, [CameraObservation(det[j], pos[j], R_NC[j], t) if have[j] else None
                                     for j in range(N)] if estimator == "ukf" else [None] * N))
        del obs_hist[:-keep]
        # what arrives now, `delay` steps after it was taken (nothing before the first such step)
        arrived = [obs_hist[-1 - d] if len(obs_hist) > d else (det, np.zeros(N, dtype=bool), [None] * N)
                   for d in (detection_delay_steps, ray_delay_steps)]
        det, have = arrived[0][0], arrived[0][1]  # the law's own pixel is as late as the filter's

        if estimator == "ukf":
            est_p = np.zeros((N, 3))
            est_v = np.zeros((N, 3))
            own, rays = arrived[0][2], arrived[1][2]
            for i, f in enumerate(ukfs):
                obs = [own[i]] if own[i] is not None else []
                if share_detections:  # every UAV fuses the whole swarm's detections (swarm bus)
                    obs += [o for j, o in enumerate(rays) if o is not None and j != i]
                f.update(obs, t)
                est_p[i], est_v[i] = f.pos_ned_m, f.vel_ned_m_s
            if estimate_truth == "position":
                est_p[:] = tgt
            elif estimate_truth == "velocity":
                est_v[:] = vq
        else:
            est_p = np.broadcast_to(tgt, (N, 3))
            est_v = np.broadcast_to(vq, (N, 3))
        out["est_p"][k], out["est_v"][k] = est_p, est_v

        d2 = np.sum((pos[:, None, :] - pos[None, :, :]) ** 2, axis=2)
        cmd_v = np.zeros((N, 3))
        law_v = np.zeros((N, 3))  # the law's own output, without the velocity trim
        yaw_rate = np.zeros(N)
        pitch_rate = np.zeros(N)
        for i in range(N):
            nb_mask = (d2[i] < gamma2)
            nb_mask[i] = False
            c = compute_command(pos[i], yaw[i], pitch[i], det[i] if have[i] else None, est_p[i], est_v[i],
                                pos[nb_mask], cfg, prev_vel_ned_m_s=cmd_prev[i],
                                vel_meas_ned_m_s=vel[i] if lagged else None, fixed_camera=fixed)
            cmd_v[i], yaw_rate[i], pitch_rate[i] = c.vel_ned_m_s, c.yaw_rate_rad_s, c.gimbal_pitch_rate_rad_s
            law_v[i] = cmd_v[i]
            if trims:
                cmd_v[i] = trims[i].apply(cmd_v[i], vel[i], dt, cfg.limits.max_speed_xy_m_s)
            out["e"][k, i] = c.e
            reason_h[k, i] = c.reason

        # v <- v + α (v_cmd − v);  p <- p + v Δt;  ψ <- ψ + ψ̇ Δt;  θ <- θ + θ̇ Δt
        cmd_prev = law_v
        if vehicle_model is not None:
            ff = () if not send_ff else (np.array([f.acceleration(v, dt)
                                                   for f, v in zip(accel_ffs, cmd_v, strict=True)]),)
            pos, vel, yaw = (np.array(a, dtype=float) for a in vehicle_model.step(cmd_v, yaw_rate, dt, *ff))
        else:
            vel = vel + alpha * (cmd_v - vel)
            pos = pos + vel * dt
            yaw = wrap_pi(yaw + yaw_rate * dt)
        out["vel"][k] = vel
        pitch = pitch + pitch_rate * dt
        tgt = tgt + vq * dt

    e_x, e_y, e_z, e_a = _camera_metrics(uv_h, rel_h, seen_h, cfg)
    return SimResult(np.arange(K) * dt, out["pos"], out["vel"], yaw_h, pitch_h, uv_h, seen_h, out["e"],
                     e_x, e_y, e_z, e_a, tp_h, tv_h, out["est_p"], out["est_v"], reason_h.astype(str), cfg)


def first_from(ok: np.ndarray) -> int | None:
    """First index k with ``ok[j]`` true for every j ≥ k (None if ``ok[-1]`` is false)."""
    if ok.size == 0 or not ok[-1]:
        return None
    bad = np.flatnonzero(~ok)
    return int(bad[-1] + 1) if bad.size else 0


@dataclass(frozen=True, slots=True)
class Summary:
    """Scalar results of a run (per-UAV tuples in UAV order; angles in degrees for display)."""

    converged_iteration: int | None      # first k after which max_i e_a < 1e-3 for the rest of the run
    speed_matched_iteration: int | None  # first k after which every |‖v_i‖ − ‖v_q‖|/‖v_q‖ < 5 %
    final_e_x: tuple[float, ...]
    final_e_y: tuple[float, ...]
    final_e_z: tuple[float, ...]
    final_e_a: tuple[float, ...]
    final_speed_ratio: tuple[float, ...]
    max_speed_error_from_60: float       # max_i,k≥60 |‖v_i‖ − ‖v_q‖|/‖v_q‖
    min_separation_m: float              # over the whole run
    final_separation_m: float
    final_total_view_deg: float          # 80° per camera that sees the target
    final_effective_view_deg: float      # union of the cameras' sectors around the target


def summary(result: SimResult) -> Summary:
    """Convergence iteration, final errors, speed match, separation and view angles of a run.

    Metrics come from :mod:`swarm_ctl.metrics`; a camera that does not see the target counts as
    not converged (its e_a is treated as 1).
    """
    e_a = np.where(result.seen, np.nan_to_num(result.e_a, nan=1.0), 1.0)
    conv = metrics.converged_iteration(e_a, EA_THRESHOLD)
    sp_err = metrics.speed_matching_error(result.vel_ned_m_s, result.target_vel_ned_m_s)
    sp_ok = np.all(sp_err < SPEED_TOLERANCE, axis=1)
    sp = metrics.spacing(result.pos_ned_m)
    bearings = metrics.bearings_from_target(result.pos_ned_m[-1], result.target_pos_ned_m[-1])
    seen = result.seen[-1]
    tail = sp_err[60:]
    return Summary(
        converged_iteration=conv,
        speed_matched_iteration=first_from(sp_ok),
        final_e_x=tuple(float(x) for x in result.e_x[-1]),
        final_e_y=tuple(float(x) for x in result.e_y[-1]),
        final_e_z=tuple(float(x) for x in result.e_z[-1]),
        final_e_a=tuple(float(x) for x in result.e_a[-1]),
        final_speed_ratio=tuple(float(x) for x in result.speed_ratio[-1]),
        max_speed_error_from_60=float(tail.max()) if tail.size else math.nan,
        min_separation_m=float(np.min(sp.min_m)),
        final_separation_m=float(sp.min_m[-1]),
        final_total_view_deg=math.degrees(float(metrics.total_view_angle_rad(seen))),
        final_effective_view_deg=math.degrees(float(metrics.effective_view_angle_rad(bearings, valid=seen))),
    )


def run_paper_case(estimator: str = "truth", cfg: CoreConfig | None = None,
                   **kwargs) -> tuple[SimResult, Summary]:
    """Simulate the paper's first case (3 UAVs, 200 steps) with :func:`paper_core_config` and summarise it.

    ``kwargs`` go to :func:`simulate` (``pixel_noise_px``, ``dropout_prob``, ``velocity_lag_s``, ``rng``).
    """
    cfg = cfg if cfg is not None else paper_core_config()
    result = simulate(cfg, Scenario(), estimator=estimator, **kwargs)
    return result, summary(result)


def format_summary(s: Summary, title: str = "paper case") -> str:
    """A short human-readable text block of a :class:`Summary`."""

    def f(xs: tuple[float, ...], fmt: str) -> str:
        return "  ".join(format(x, fmt) for x in xs)

    lines = [
        f"{title}: converged (max e_a < {EA_THRESHOLD:g} from then on) at iteration {s.converged_iteration}",
        f"  speed within {SPEED_TOLERANCE:.0%} of the target's from iteration {s.speed_matched_iteration}; "
        f"max speed error from iteration 60: {s.max_speed_error_from_60:.2%}",
        f"  final e_x: {f(s.final_e_x, '.2e')}",
        f"  final e_y: {f(s.final_e_y, '.2e')}",
        f"  final e_z: {f(s.final_e_z, '.2e')}",
        f"  final e_a: {f(s.final_e_a, '.2e')}",
        f"  final speed ratio: {f(s.final_speed_ratio, '.4f')}",
        f"  separation: min {s.min_separation_m:.1f} m, final {s.final_separation_m:.1f} m",
        f"  view angle: total {s.final_total_view_deg:.0f} deg, "
        f"effective {s.final_effective_view_deg:.0f} deg",
    ]
    return "\n".join(lines)
