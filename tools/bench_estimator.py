"""The target estimator alone on the course suite's targets: how far its velocity (what the vehicles feed
forward) and position are from the truth — seconds per course, no emulator.

Per course (``configs/courses/*.yaml``: the emulator's own target model and seed, the scenario's pixel
noise, misses and occlusions): three cameras on the d_q ring (100 m slant, 50 m up, at 0°/120°/240°)
move rigidly with the target and look at where it truly is. Fused (default, the agent with
``bus.share_detections``): one :class:`~swarm_ctl.estimation.target_ukf.TargetUKF` (the mission's
estimator settings, ``--set`` to change them) gets every camera's detections at the camera rate
(20 Hz), without the bus's delay; ``--single``: each camera's filter only its own — the worst case.
The filter is told the scenario's pixel noise (``estimator.pixel_noise_px``, as the course suite's
missions are). Reported per course, pooled over the cameras and the motion after its first
``--skip-s``: velocity error median / p95 (m/s), position error median / p95 (m), the worst position
error while every camera is blind (the prediction alone; ``-`` on a course without such a blind) and
the re-initialisations, and the median cost of an update. ``--late-s D``: the other two cameras'
detections (the neighbours' rays) reach the fused filter ``D`` seconds after they were taken, as
over the bus or a radio — with ``estimator.retrodiction_window_s`` the filter applies them at that
time, re-filtering what came after (docs/EST.md, "Late detections").

    .venv/bin/python tools/bench_estimator.py
    .venv/bin/python tools/bench_estimator.py --late-s 0.3 --set estimator.retrodiction_window_s=0
    .venv/bin/python tools/bench_estimator.py --set estimator.motion_model=cv --course wandering
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
import time

import numpy as np
import yaml
from bench_courses import COURSES
from bench_follow import course_path

from sim_bridge.scenario import load_scenario
from sim_bridge.sensors.camera import SyntheticCamera
from sim_bridge.world.target import target_from_config
from swarm_ctl.config import EstimatorConfig
from swarm_ctl.config.mission import MISSION_SECTION_DEFAULTS
from swarm_ctl.estimation.observation import CameraObservation
from swarm_ctl.estimation.target_ukf import TargetUKF
from swarm_ctl.geometry.camera import PinholeCamera
from swarm_ctl.geometry.frames import look_at_yaw_pitch, ned_to_camera, rot_ned_from_camera


def run_course(course: str, est: dict, duration_s: float = 160.0, skip_s: float = 10.0,
               seed: int | None = None, fused: bool = True, late_s: float = 0.0) -> dict:
    """One course (module doc): errors of three single-camera filters against the truth."""
    sc = load_scenario(course_path(course))
    if seed is not None:
        sc = sc.model_copy(update={"seed": seed})
    target = target_from_config(sc.target, sc.rng("target"))
    target.start(0.0)
    rng = np.random.default_rng([sc.seed, 99])
    cam = PinholeCamera()
    # the detector's noise, as a mission is told it (tools/bench_courses.py), unless a --set gives it
    cfg = EstimatorConfig(**{"pixel_noise_px": sc.camera.pixel_noise_px, **est})
    det_h = cfg.detection_height_m
    rate_hz = sc.camera.rate_hz
    filters = [TargetUKF(cfg, cam) for _ in range(1 if fused else 3)]
    slots = [np.array([86.6 * math.cos(b), 86.6 * math.sin(b), -50.0]) for b in (0.0, 2.1, 4.2)]
    sensor = SyntheticCamera.from_config(sc.camera, rng)  # the emulator's occlusion windows (no draws)
    system_ids = [i + 1 for i in range(len(slots))]
    ev, ep, e_blind = [], [], [0.0]
    reinits = 0
    in_flight: list[tuple[float, CameraObservation]] = []  # (arrival, detection) of cameras 1, 2
    cost_s: list[float] = []
    dt_phys = 0.02
    steps_per_frame = max(1, round(1.0 / (rate_hz * dt_phys)))
    for k in range(int(duration_s / dt_phys)):
        t = k * dt_phys
        st = target.update(t)
        if k % steps_per_frame:
            continue
        p_det = st.pos_ned_m + np.array([0.0, 0.0, -det_h])
        frame = []
        blind = sensor.occluded(system_ids, t)
        for i, slot in enumerate(slots):
            cam_pos = st.pos_ned_m + slot
            yaw, pitch = look_at_yaw_pitch(cam_pos, p_det)
            R = rot_ned_from_camera(float(yaw), float(pitch))
            if not blind[i] and rng.random() >= sc.camera.miss_probability:
                uv = cam.project(ned_to_camera(p_det, cam_pos, R))
                uv = uv + rng.normal(0.0, sc.camera.pixel_noise_px, 2)
                frame.append((i, CameraObservation(uv, cam_pos, R, t)))
        if late_s > 0 and fused:  # the neighbours' detections arrive late_s after they were taken
            in_flight += [(t + late_s, o) for j, o in frame if j]
            frame = [(j, o) for j, o in frame if not j] + [(1, o) for ta, o in in_flight if ta <= t + 1e-9]
            in_flight = [(ta, o) for ta, o in in_flight if ta > t + 1e-9]
        for i, f in enumerate(filters):
            obs = [o for j, o in frame if fused or j == i]
            if not f.initialised and not obs:
                continue
            t0 = time.perf_counter()
            res = f.update(obs, t)
            cost_s.append(time.perf_counter() - t0)
            reinits += int(res.initialised_now)
            if t >= skip_s and f.initialised:
                ev.append(float(np.linalg.norm(f.vel_ned_m_s[:2] - st.vel_ned_m_s[:2])))
                ep.append(float(np.linalg.norm(f.pos_ned_m[:2] - st.pos_ned_m[:2])))
                if blind.all():
                    e_blind.append(ep[-1])
    ev, ep = np.array(ev), np.array(ep)
    return {"course": course, "vel_err_median_m_s": float(np.median(ev)),
            "vel_err_p95_m_s": float(np.percentile(ev, 95)),
            "pos_err_median_m": float(np.median(ep)), "pos_err_p95_m": float(np.percentile(ep, 95)),
            "pos_err_blind_max_m": max(e_blind), "reinits": reinits - len(filters),
            "update_us_median": 1e6 * float(np.median(cost_s))}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--course", action="append", choices=COURSES)
    p.add_argument("--set", action="append", default=[], help="estimator.KEY=VALUE (YAML value)")
    p.add_argument("--duration-s", type=float, default=160.0)
    p.add_argument("--single", action="store_true", help="each camera's filter sees only its own detections")
    p.add_argument("--late-s", type=float, default=0.0,
                   help="the other cameras' detections reach the fused filter this much later (s)")
    args = p.parse_args(argv if argv is not None else (sys.argv[1:] if __name__ == "__main__" else []))
    est = dict(MISSION_SECTION_DEFAULTS["estimator"])
    for item in args.set:
        key, _, val = item.partition("=")
        est[key.removeprefix("estimator.")] = yaml.safe_load(val)
    logging.disable(logging.WARNING)  # the re-initialisations are counted in the table
    print(f"estimator {est}")
    print(f"the other cameras' detections {args.late_s} s late" if args.late_s else "no detection late")
    print("| course | velocity error median / p95 | position error median / p95 | worst in a blind "
          "| re-initialisations | update µs |")
    print("|---|---|---|---|---|---|")
    for course in args.course or COURSES:
        t0 = time.perf_counter()
        try:
            r = run_course(course, est, args.duration_s, fused=not args.single, late_s=args.late_s)
        except Exception as exc:  # noqa: BLE001 - a course the target model cannot build yet is reported
            print(f"| {course} | failed: {type(exc).__name__}: {exc} | | | | |")
            continue
        print(f"| {course} | {r['vel_err_median_m_s']:.2f} / {r['vel_err_p95_m_s']:.2f} m/s "
              f"| {r['pos_err_median_m']:.2f} / {r['pos_err_p95_m']:.2f} m "
              f"| {f'{blind:.1f} m' if (blind := r['pos_err_blind_max_m']) else '-'} | {r['reinits']} "
              f"| {r['update_us_median']:.0f} |"
              f"  ({time.perf_counter() - t0:.0f} s)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
