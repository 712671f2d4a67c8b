"""The course suite's targets in a fast closed loop: the agent's law and UKF flying the emulator's
PX4-calibrated vehicle model — about a second per course and seed, no MAVLink, no real time.

Per course (``configs/courses/*.yaml``: the emulator's own target model and seed, the scenario's pixel
noise and misses; its occlusions are not modelled, so the occlusion course is left out) three vehicles
start on the d_q ring (100 m slant, 50 m up, at 0°/120°/240° about the target's start, camera at −30°)
and fly :func:`swarm_ctl.sim.simulate` with the mission's defaults (``--set`` to change them): every
vehicle's filter fuses every camera's detections of the control step (10 Hz) (the bus's shared rays, without
its delay), and :class:`sim_bridge.world.dynamics.Fleet` — the emulator's model of PX4's velocity
controller on SIH's airframe (:mod:`sim_bridge.world.multicopter`) — flies the setpoints. Reported per
course after the first ``--skip-s``, median over ``--seeds``: range error p95 (|slant range − d_q|),
centring p95 (max(|e_x|, |e_y|)), the estimate's velocity error p95.

It is where a change to the law or the estimator is tried before the course suite
(:mod:`bench_courses`, real processes at twice real time) measures it: on the suite's courses it
gives the suite's range p95 within ≈ 0.5 m. ``--estimator truth`` flies ground truth instead of
the estimate; ``--truth position|velocity`` replaces one half of the estimate by the truth.

    .venv/bin/python tools/bench_loop.py
    .venv/bin/python tools/bench_loop.py --course stop_and_go --set limits.setpoint_accel_xy_m_s2=5
    .venv/bin/python tools/bench_loop.py --course wandering --truth velocity
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
import time

import numpy as np
from bench_courses import COURSES
from bench_follow import apply_sets, course_path, detector_noise_set

from sim_bridge.scenario import load_scenario
from sim_bridge.world.dynamics import Fleet
from sim_bridge.world.target import target_from_config
from swarm_ctl.agent.mount import GIMBAL_YAW_FOLLOW_GAIN_1_S
from swarm_ctl.config import CoreConfig
from swarm_ctl.config.mission import MISSION_SECTION_DEFAULTS
from swarm_ctl.control.yaw import heading_follow_rate
from swarm_ctl.report.judge import coverage_deg
from swarm_ctl.sim import Scenario, simulate

#: courses whose scenario the loop models (the occlusion course's blind cameras it does not)
LOOP_COURSES = tuple(c for c in COURSES if c != "occlusions")


class FleetVehicles:
    """:class:`~swarm_ctl.sim.VehicleModelLike` of the emulator's :class:`Fleet`: airborne, velocity and
    yaw-rate setpoints only (what OFFBOARD gets from the agent), physics at ``physics_hz``.

    ``gimbal_yaw_lock``: the camera's yaw is a gimbal's held in the earth frame, as the agent flies a
    gimbal with ``camera.gimbal_yaw_lock`` (:class:`swarm_ctl.agent.mount.CameraMount`): each step the
    gimbal is set to the camera's yaw advanced by the law's yaw rate, and the vehicle turns after it
    (the agent's :func:`~swarm_ctl.control.yaw.heading_follow_rate`, within ``max_yaw_rate_rad_s``)
    through PX4's slow yaw loop. Without it the camera looks along the heading (a fixed camera)."""

    def __init__(self, pos_ned_m, yaw_rad, physics_hz: float = 100.0, gimbal_yaw_lock: bool = False,
                 max_yaw_rate_rad_s: float = math.inf) -> None:
        self.fleet = Fleet(np.asarray(pos_ned_m, float), np.asarray(yaw_rad, float))
        self.fleet.on_ground[:] = False
        self.fleet.motors_on[:] = True
        self.fleet.sp_pos_ned_m[:] = np.nan
        self.fleet.sp_yaw_rad[:] = np.nan
        self.fleet.sp_shaped_xy[:] = False  # OFFBOARD: the setpoints fly as they come
        self.fleet.camera_fixed[:] = not gimbal_yaw_lock
        self.fleet.gimbal_yaw_lock[:] = gimbal_yaw_lock
        self.fleet.gimbal_sp_yaw_rad[:] = self.fleet.yaw_rad
        self.gimbal_yaw_lock = gimbal_yaw_lock
        self.max_yaw_rate_rad_s = max_yaw_rate_rad_s
        self.physics_hz = physics_hz

    def step(self, vel_cmd_ned_m_s, yaw_rate_rad_s, dt_s: float, acc_ne_m_s2=None):
        f = self.fleet
        f.sp_vel_ned_m_s[:] = vel_cmd_ned_m_s
        f.sp_acc_ned_m_s2[:] = np.nan
        if acc_ne_m_s2 is not None:
            f.sp_acc_ned_m_s2[:, :2] = acc_ne_m_s2
        rate = np.asarray(yaw_rate_rad_s, float)
        if self.gimbal_yaw_lock:
            cam = f.gimbal_yaw_rad.copy()
            f.gimbal_sp_yaw_rad[:] = cam + rate * dt_s
            rate = heading_follow_rate(rate, cam, f.yaw_rad, GIMBAL_YAW_FOLLOW_GAIN_1_S,
                                       self.max_yaw_rate_rad_s)
        f.sp_yaw_rate_rad_s[:] = rate
        n = max(1, round(dt_s * self.physics_hz))
        for _ in range(n):
            f.step(dt_s / n)
        return f.pos_ned_m.copy(), f.vel_ned_m_s.copy(), f.gimbal_yaw_rad.copy()


class CourseTarget:
    """A course's target as ``state(t_s) -> (pos, vel)`` for :class:`~swarm_ctl.sim.Scenario` (times
    must not decrease: the emulator's capped target integrates)."""

    def __init__(self, course: str, seed: int) -> None:
        sc = load_scenario(course_path(course)).model_copy(update={"seed": seed})
        self.target = target_from_config(sc.target, sc.rng("target"))
        self.target.start(0.0)
        self.camera = sc.camera
        self.vehicles = sc.vehicles

    def state(self, t_s: float):
        st = self.target.update(float(t_s))
        return st.pos_ned_m, st.vel_ned_m_s


def mission_core(course: str, overrides: list[str]) -> CoreConfig:
    """The mission's core config (:data:`MISSION_SECTION_DEFAULTS`) told the course's detection noise
    (:func:`bench_follow.detector_noise_set`), with the detection at the target's ground point (the
    loop projects the point itself), plus ``SECTION.KEY=VALUE`` overrides."""
    d = {k: dict(v) for k, v in MISSION_SECTION_DEFAULTS.items()}
    d["estimator"]["detection_height_m"] = 0.0
    return CoreConfig(**apply_sets(d, [*detector_noise_set(course_path(course)), *overrides]))


def ring_start(motion: CourseTarget, cfg: CoreConfig) -> tuple[tuple, tuple]:
    """Three vehicles on the d_q ring, 50 m up, at 0°/120°/240° about the target's start (0° along its
    first heading), each facing the target: ``(pos_ned_m, yaw_rad)``."""
    p0, v0 = motion.state(0.0)  # the simulation starts at t = 0 too: a second update at 0 moves nothing
    heading = math.atan2(v0[1], v0[0]) if math.hypot(v0[0], v0[1]) > 0.1 else 0.0
    ring_m = math.sqrt(cfg.control.desired_distance_m**2 - 50.0**2)
    bearings = [heading + math.radians(b) for b in (0.0, 120.0, 240.0)]
    pos = tuple((p0[0] + ring_m * math.cos(b), p0[1] + ring_m * math.sin(b), -50.0) for b in bearings)
    return pos, tuple(b + math.pi for b in bearings)


def course_start(motion: CourseTarget) -> tuple[tuple, tuple]:
    """The course's own vehicles (20 m south of the target), already at the scenario's altitude —
    the suite's form-up without the take-off: ``(pos_ned_m, yaw_rad)``."""
    items = motion.vehicles.items
    pos = tuple((v.north_m, v.east_m, -motion.vehicles.altitude_m) for v in items)
    return pos, tuple(math.radians(v.heading_deg) for v in items)


def run_course(course: str, seed: int, overrides: list[str], duration_s: float = 130.0, skip_s: float = 30.0,
               estimator: str = "ukf", truth: str | None = None, start: str = "ring",
               ray_delay_steps: int = 0, detection_delay_steps: int = 0) -> dict:
    """One course and seed (module doc): range, centring, velocity-estimate p95 and coverage after
    ``skip_s``; ``start`` ``ring`` (:func:`ring_start`) or ``course`` (:func:`course_start`)."""
    motion = CourseTarget(course, seed)
    cfg = mission_core(course, overrides)
    pos, yaw = ring_start(motion, cfg) if start == "ring" else course_start(motion)
    sc = Scenario(uav_pos_ned_m=pos, uav_yaw_rad=yaw, gimbal_pitch_rad=math.radians(-30.0),
                  steps=int(duration_s / cfg.control.dt_s), target_motion=motion)
    r = simulate(cfg, sc, estimator=estimator, pixel_noise_px=motion.camera.pixel_noise_px,
                 dropout_prob=motion.camera.miss_probability, share_detections=True,
                 vehicle_model=FleetVehicles(pos, yaw, gimbal_yaw_lock=cfg.camera.mount != "fixed"
                                             and cfg.camera.gimbal_yaw_lock,
                                             max_yaw_rate_rad_s=cfg.limits.max_yaw_rate_rad_s),
                 estimate_truth=truth, ray_delay_steps=ray_delay_steps,
                 detection_delay_steps=detection_delay_steps,
                 rng=np.random.default_rng([seed, 7]))
    w = r.t_s >= skip_s
    rng_err = r.e_z[w] * cfg.control.desired_distance_m  # e_z = |range − d_q| / d_q
    centring = np.fmax(np.abs(r.e_x), np.abs(r.e_y))[w]
    vel_err = np.linalg.norm((r.est_vel_ned_m_s - r.target_vel_ned_m_s[:, None, :])[..., :2], axis=2)[w]
    in_view = np.isfinite(r.e_x)
    cov = coverage_deg(r.pos_ned_m, r.target_pos_ned_m, in_view)[w]
    ideal = min(360.0, 80.0 * r.n_uav)  # the judge's: N 80° cameras
    return {"range_p95_m": float(np.percentile(rng_err, 95)),
            "centring_p95": float(np.nanpercentile(centring, 95)),
            "in_view": float(in_view[w].mean()),
            "vel_err_p95_m_s": float(np.percentile(vel_err, 95)),
            "coverage_held": float((cov >= 0.99 * ideal).mean()),
            "coverage_min_deg": float(cov.min())}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--course", action="append", choices=LOOP_COURSES)
    p.add_argument("--seeds", type=int, default=3, help="course seeds 10, 11, …")
    p.add_argument("--set", action="append", default=[],
                   help="SECTION.KEY=VALUE (YAML value) of the mission config")
    p.add_argument("--estimator", choices=("ukf", "truth"), default="ukf")
    p.add_argument("--truth", choices=("position", "velocity"), default=None,
                   help="replace that half of the estimate by the truth")
    p.add_argument("--start", choices=("ring", "course"), default="ring",
                   help="ring: on the d_q ring, evenly spread; course: the course's own start, 50 m up")
    p.add_argument("--ray-delay-steps", type=int, default=0,
                   help="the neighbours' detections reach each filter this many control steps late")
    p.add_argument("--detection-delay-steps", type=int, default=0,
                   help="each vehicle's own detection reaches its filter and law this many steps late "
                        "(a video stream's latency)")
    p.add_argument("--duration-s", type=float, default=130.0)
    p.add_argument("--skip-s", type=float, default=30.0)
    args = p.parse_args(argv if argv is not None else (sys.argv[1:] if __name__ == "__main__" else []))
    logging.disable(logging.WARNING)  # the filters' re-initialisations are not what this measures
    print(f"estimator {args.estimator}, truth {args.truth}, overrides {args.set}, "
          f"median of {args.seeds} seeds")
    print("| course | range p95 | centring p95 | in view | estimate velocity error p95 "
          "| coverage held (min) | s |")
    print("|---|---|---|---|---|---|---|")
    for course in args.course or LOOP_COURSES:
        t0 = time.perf_counter()
        rs = [run_course(course, 10 + k, args.set, args.duration_s, args.skip_s, args.estimator, args.truth,
                          args.start, args.ray_delay_steps, args.detection_delay_steps)
              for k in range(args.seeds)]
        med = {k: float(np.median([r[k] for r in rs])) for k in rs[0]}
        print(f"| {course} | {med['range_p95_m']:.2f} m | {med['centring_p95']:.4f} | {med['in_view']:.3f} "
              f"| {med['vel_err_p95_m_s']:.2f} m/s "
              f"| {med['coverage_held']:.2f} ({med['coverage_min_deg']:.0f}°) "
              f"| {time.perf_counter() - t0:.1f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
