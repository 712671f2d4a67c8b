"""Benchmark of the pure core: one control step for one vehicle, and the pure paper-case simulation.

One control step = UKF update with this step's detection (``TargetUKF.update``) + ``compute_command``
(IBVS task stack, swarm term over 10 neighbours, saturation).  Target: median ≤ 300 µs.
Prints medians and 90th percentiles (``time.perf_counter_ns`` over many repetitions); never fails
on a number.  Run: ``python tools/bench_core.py`` or ``python tools/bench.py core`` (either holds
``$SWARM_CTL_BENCH_LOCK`` when set, see ``tools/_procs.py``).
"""

from __future__ import annotations

import math
import time

import numpy as np
from _procs import bench_lock

from swarm_ctl.control.ibvs import compute_command
from swarm_ctl.estimation.observation import CameraObservation
from swarm_ctl.estimation.target_ukf import TargetUKF
from swarm_ctl.geometry.frames import ned_to_camera, rot_ned_from_camera
from swarm_ctl.sim import paper_core_config, run_paper_case

REPS = 3000
WARMUP = 200


def _stats(ns: list[int]) -> tuple[float, float]:
    a = np.asarray(ns, dtype=float) / 1e3
    return float(np.median(a)), float(np.percentile(a, 90))


def _line(name: str, ns: list[int]) -> str:
    med, p90 = _stats(ns)
    return f"{name:44s} median {med:8.1f} us   p90 {p90:8.1f} us   (n={len(ns)})"


def bench_control_step(reps: int = REPS) -> dict[str, list[int]]:
    """Time UKF update, compute_command (10 neighbours) and both together, on a moving target."""
    cfg = paper_core_config()
    cam = cfg.camera.model()
    rng = np.random.default_rng(0)
    pos = np.array([-80.0, 0.0, -50.0])
    angles = np.linspace(0.0, 2.0 * np.pi, 10, endpoint=False)
    neighbours = np.stack([150.0 * np.cos(angles), 150.0 * np.sin(angles), np.full(10, -50.0)], axis=1)
    ukf = TargetUKF(cfg.estimator, cam)
    ukf.initialise(np.zeros(3), np.array([2.0, 1.0, 0.0]), 0.0)
    dt = cfg.control.dt_s
    out: dict[str, list[int]] = {"ukf": [], "command": [], "step": []}
    prev = np.zeros(3)
    for k in range(1, reps + WARMUP + 1):
        t = k * dt
        target = np.array([2.0 * t, 1.0 * t, 0.0])
        d = target - pos
        yaw = math.atan2(d[1], d[0]) + 0.02 * math.sin(t)
        pitch = math.atan2(-d[2], math.hypot(d[0], d[1]))
        R_NC = rot_ned_from_camera(yaw, pitch)
        uv = cam.project(ned_to_camera(target, pos, R_NC)) + rng.normal(0.0, 1.0, 2)
        obs = [CameraObservation(uv, pos, R_NC, t)]
        t0 = time.perf_counter_ns()
        ukf.update(obs, t)
        t1 = time.perf_counter_ns()
        c = compute_command(pos, yaw, pitch, uv, ukf.pos_ned_m, ukf.vel_ned_m_s, neighbours, cfg,
                            prev_vel_ned_m_s=prev)
        t2 = time.perf_counter_ns()
        prev = c.vel_ned_m_s
        pos = target - 100.0 * d / np.linalg.norm(d)  # keep the geometry steady (no dynamics here)
        if k > WARMUP:
            out["ukf"].append(t1 - t0)
            out["command"].append(t2 - t1)
            out["step"].append(t2 - t0)
    return out


def bench_paper_sim(reps: int = 7) -> list[int]:
    """Time the whole pure paper case (3 UAVs × 200 steps, truth estimator)."""
    run_paper_case()
    ns = []
    for _ in range(reps):
        t0 = time.perf_counter_ns()
        run_paper_case()
        ns.append(time.perf_counter_ns() - t0)
    return ns


def main() -> None:
    r = bench_control_step()
    print(_line("UKF update (1 detection)", r["ukf"]))
    print(_line("compute_command (10 neighbours)", r["command"]))
    print(_line("control step = UKF + compute_command", r["step"]))
    med, _ = _stats(r["step"])
    print(f"   target: median <= 300 us -> {'met' if med <= 300 else 'NOT met'} ({med:.0f} us)")
    sim = bench_paper_sim()
    print(f"{'pure paper case, 3 UAVs x 200 steps':44s} median {np.median(sim) / 1e6:8.1f} ms")


if __name__ == "__main__":
    with bench_lock():
        main()
