"""Sweeps: N UAVs × seeds × target motions through a pluggable runner, in parallel.

A **runner** is any picklable callable ``runner(spec: RunSpec) -> RunRecord`` (see :class:`Runner`).
:class:`SimRunner` runs CORE's pure closed-loop simulation (:mod:`swarm_ctl.sim`); an emulated
runner (emulator + agents over MAVLink) plugs in the same way — it only has to return a
:class:`~swarm_ctl.report.record.RunRecord` (e.g. via :func:`~swarm_ctl.report.converters.from_step_logs`).

Each job (:func:`run_one`) runs one spec and reduces its record to one flat row (final errors,
convergence, coverage, separation) inside the worker, so only small dicts cross process
boundaries. Backends (:func:`run_sweep`):

* ``"process"`` (default) — :class:`concurrent.futures.ProcessPoolExecutor`, ``max_workers``
  defaults to ``os.cpu_count()``;
* ``"serial"`` — in this process (debugging, tiny grids);
* ``"ray"`` / ``"dask"`` — an existing cluster at ``address`` (imported lazily; optional extra
  ``swarm-ctl[cluster]``). Workers need ``swarm_ctl`` importable.

The rows are aggregated and written by :mod:`swarm_ctl.report.sweep_table`; the command line
(``tools/sweep.py``, ``swarm-ctl sweep``) is :mod:`swarm_ctl.report.sweep_cli`.
"""

from __future__ import annotations

import itertools
import logging
import math
import os
import time
import traceback
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from swarm_ctl.report.record import RunRecord
from swarm_ctl.report.summary import compute_metrics, summarize

log = logging.getLogger(__name__)

BACKENDS = ("process", "serial", "ray", "dask")


@dataclass(frozen=True)
class RunSpec:
    """One run of a sweep.

    ``motion`` names the target motion (``"paper"``: v_q(t) = [|t sin t|, |t cos t|, 0]; others as the
    runner supports), ``start`` the initial placement (``"paper"``: the paper's three UAVs, only for
    N ≤ 3; ``"random"``: drawn from ``np.random.default_rng(seed)``; ``"ring"``: the emulator's
    generated layout; ``"scenario"``: whatever the emulated scenario says), ``steps`` × ``dt_s`` the
    duration. ``options`` are passed through to the runner (JSON-serialisable values).
    """

    n_vehicles: int
    seed: int = 0
    motion: str = "paper"
    start: str = "random"
    steps: int = 200
    dt_s: float = 0.1
    options: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if int(self.n_vehicles) < 1:
            raise ValueError(f"RunSpec.n_vehicles must be >= 1, got {self.n_vehicles!r}")
        if int(self.steps) < 1:
            raise ValueError(f"RunSpec.steps must be >= 1, got {self.steps!r}")
        if not (math.isfinite(self.dt_s) and self.dt_s > 0):
            raise ValueError(f"RunSpec.dt_s must be positive, got {self.dt_s!r}")


@runtime_checkable
class Runner(Protocol):
    """Plug-in contract: ``runner(spec) -> RunRecord``; must be picklable (a module-level class)."""

    name: str

    def __call__(self, spec: RunSpec) -> RunRecord: ...


# --- target motions: the emulator's pure motions (sim_bridge.world.target), one implementation ----------
# Each factory builds a ``sim_bridge.world.target`` motion (``state(t_s) -> (pos, vel)``). sim_bridge is
# imported lazily: ``swarm_ctl.cli`` imports this module, and the product never imports the emulator.
def _paper_motion():
    """The paper's ``v_q(t) = [|t sin t|, |t cos t|, 0]`` (m/s, NED)."""
    from sim_bridge.world.target import PaperMotion

    return PaperMotion()


def _line_motion():
    """Constant ``v_q = s [cos ψ, sin ψ, 0]``, s = 5 m/s, ψ = 0 (north)."""
    from sim_bridge.world.target import LineMotion

    return LineMotion(heading_rad=0.0, speed_m_s=5.0)


def _circle_motion():
    """Circle of radius r = 60 m at s = 5 m/s: ``v_q = s [−sin ωt, cos ωt, 0]``, ω = s / r."""
    from sim_bridge.world.target import CircleMotion

    return CircleMotion(radius_m=60.0, speed_m_s=5.0, phase0_rad=0.0, clockwise=True)


def _figure_eight_motion():
    """Gerono lemniscate, a = 80 m, peak speed √2 a ω = 8 m/s: ``v_q = aω [cos ωt, cos 2ωt, 0]``."""
    from sim_bridge.world.target import FigureEightMotion

    return FigureEightMotion(half_length_m=80.0, speed_m_s=8.0, heading_rad=0.0)


def _still_motion():
    """A target at rest (a line at 0 m/s)."""
    from sim_bridge.world.target import LineMotion

    return LineMotion(speed_m_s=0.0)


MOTIONS: Mapping[str, Callable[[], Any]] = {
    "paper": _paper_motion,
    "line": _line_motion,
    "circle": _circle_motion,
    "figure8": _figure_eight_motion,
    "still": _still_motion,
}


@dataclass(frozen=True)
class MotionVelocity:
    """``v_q(t)`` of a motion with ``state(t_s) -> (pos, vel)``, for ``Scenario.target_velocity``.

    The sweep keeps the paper's discretised target ``p_q ← p_q + v_q(t_k) Δt`` from the origin
    (rather than ``Scenario.target_motion``'s exact positions), so only the velocity is taken.
    """

    motion: Any

    def __call__(self, t_s: float) -> np.ndarray:
        return np.asarray(self.motion.state(float(t_s))[1], dtype=float).reshape(3)


#: The paper's first case (NED): UAV positions and headings (TEAM_NOTES paper -> NED mapping).
PAPER_START_POS_NED_M = ((300.0, 0.0, -50.0), (0.0, 50.0, -50.0), (0.0, -100.0, -50.0))
PAPER_START_YAW_RAD = (-2.0 * math.pi / 3.0, -2.0 * math.pi / 3.0, 5.0 * math.pi / 6.0)


def random_start(n: int, rng: np.random.Generator, min_radius_m: float = 50.0, max_radius_m: float = 400.0,
                 altitude_m: float = 50.0, min_gap_m: float = 30.0) -> tuple[np.ndarray, np.ndarray]:
    """N random start positions (NED, altitude ``altitude_m``) uniform in area in the annulus
    ``min_radius_m ≤ ‖(N, E)‖ ≤ max_radius_m`` around the origin, pairwise ≥ ``min_gap_m`` apart, and
    headings uniform in [−π, π) — so the target usually starts outside most cameras' view
    (:func:`swarm_ctl.sim.formation.annulus_positions`; its ConfigError, a ValueError, if they do not fit)."""
    from swarm_ctl.sim.formation import annulus_positions  # the harness above the core, imported lazily

    pos = annulus_positions(n, rng, (0.0, 0.0), min_radius_m, max_radius_m, altitude_m, min_gap_m)
    return pos, rng.uniform(-math.pi, math.pi, size=n)


#: The emulator's generated layout (sim_bridge scenario ``layout: ring``): radius and gimbal pitch.
RING_RADIUS_M = 150.0
RING_GIMBAL_PITCH_RAD = math.radians(-30.0)


def ring_start(n: int, radius_m: float = RING_RADIUS_M,
               altitude_m: float = 50.0) -> tuple[np.ndarray, np.ndarray]:
    """The emulator's ``ring`` layout: UAV i at bearing β_i = 2πi/N on a circle of ``radius_m`` about the
    origin, heading towards the centre (β_i + π) — so the pure simulation can start where
    ``swarm-ctl demo --vehicles N`` starts."""
    b = 2.0 * np.pi * np.arange(n) / n
    pos = np.stack([radius_m * np.cos(b), radius_m * np.sin(b), np.full(n, -altitude_m)], axis=1)
    return pos, (b + 2.0 * np.pi) % (2.0 * np.pi) - np.pi


@dataclass(frozen=True)
class SimRunner:
    """Runs a :class:`RunSpec` through CORE's pure simulation (:func:`swarm_ctl.sim.simulate`).

    ``mode``: the controller's ``control.mode`` (``"nullspace"`` or the paper's plain sum
    ``"paper"``); ``limits``: ``"paper"`` (:func:`swarm_ctl.sim.paper_core_config`, wide enough for
    the paper's accelerating target) or ``"px4"`` (PX4 defaults from :class:`~swarm_ctl.config.CoreConfig`);
    ``estimator``, ``pixel_noise_px``, ``dropout_prob``, ``velocity_lag_s`` are passed to ``simulate``
    (the noise / dropout generator is seeded from the spec's seed). ``spread``: the bearing-spread
    formation task (``SwarmConfig.spread_gain``): True = on at the mission default gain, False = off
    (the paper's formation), None = as the limits' base config has it (``paper``: off, ``px4``: on).
    """

    mode: str | None = None
    limits: str = "paper"
    estimator: str = "truth"
    pixel_noise_px: float = 0.0
    dropout_prob: float = 0.0
    velocity_lag_s: float = 0.0
    spread: bool | None = None
    name: str = "sim"

    def config(self, dt_s: float):
        from swarm_ctl.config import ControlConfig, CoreConfig, SwarmConfig
        from swarm_ctl.sim import paper_core_config

        if self.limits not in ("paper", "px4"):
            raise ValueError(f"SimRunner.limits must be 'paper' or 'px4', got {self.limits!r}")
        base = paper_core_config() if self.limits == "paper" else CoreConfig()
        ctl = base.control.model_dump()
        ctl["dt_s"] = dt_s
        if self.mode is not None:
            ctl["mode"] = self.mode
        update: dict[str, Any] = {"control": ControlConfig(**ctl)}
        if self.spread is not None:
            sw = base.swarm.model_dump()
            sw["spread_gain"] = SwarmConfig().spread_gain if self.spread else 0.0
            update["swarm"] = SwarmConfig(**sw)
        return base.model_copy(update=update)

    def __call__(self, spec: RunSpec) -> RunRecord:
        from swarm_ctl.report.converters import from_sim_result
        from swarm_ctl.sim import Scenario, simulate

        if spec.motion not in MOTIONS:
            raise ValueError(f"unknown target motion {spec.motion!r}; known: {', '.join(MOTIONS)}")
        rng = np.random.default_rng(spec.seed)
        if spec.start == "paper":
            if spec.n_vehicles > len(PAPER_START_POS_NED_M):
                raise ValueError(f"start 'paper' defines {len(PAPER_START_POS_NED_M)} UAVs, "
                                 f"got n_vehicles={spec.n_vehicles}")
            pos = np.array(PAPER_START_POS_NED_M[:spec.n_vehicles])
            yaw = np.array(PAPER_START_YAW_RAD[:spec.n_vehicles])
        elif spec.start == "random":
            pos, yaw = random_start(spec.n_vehicles, rng)
        elif spec.start == "ring":
            pos, yaw = ring_start(spec.n_vehicles)
        else:
            raise ValueError(f"RunSpec.start must be 'paper', 'random' or 'ring', got {spec.start!r}")
        pitch = RING_GIMBAL_PITCH_RAD if spec.start == "ring" else 0.0
        scenario = Scenario(uav_pos_ned_m=tuple(map(tuple, pos.tolist())), uav_yaw_rad=tuple(yaw.tolist()),
                            gimbal_pitch_rad=pitch, target_velocity=MotionVelocity(MOTIONS[spec.motion]()),
                            steps=int(spec.steps))
        result = simulate(self.config(spec.dt_s), scenario, estimator=self.estimator,
                          pixel_noise_px=self.pixel_noise_px, dropout_prob=self.dropout_prob,
                          velocity_lag_s=self.velocity_lag_s, rng=rng)
        return from_sim_result(result, info={"runner": self.name, "seed": spec.seed, "motion": spec.motion,
                                             "start": spec.start, "estimator": self.estimator,
                                             "limits": self.limits,
                                             "spread_gain": result.cfg.swarm.spread_gain})


def grid(n_vehicles: Iterable[int], seeds: Iterable[int], motions: Iterable[str] = ("paper",),
         start: str = "random", steps: int = 200, dt_s: float = 0.1,
         options: Mapping[str, Any] | None = None) -> list[RunSpec]:
    """The cartesian product motions × N × seeds as :class:`RunSpec` s."""
    return [RunSpec(n, s, m, start, steps, dt_s, dict(options or {}))
            for m, n, s in itertools.product(list(motions), list(n_vehicles), list(seeds))]


def _row_from_summary(spec: RunSpec, summary: Mapping[str, Any]) -> dict[str, Any]:
    veh = summary["vehicles"]

    def stat(key: str, fn: Callable) -> float | None:
        vals = np.array([np.nan if v[key] is None else v[key] for v in veh], dtype=float)
        vals = vals[np.isfinite(vals)]
        return float(fn(vals)) if vals.size else None

    return {
        "motion": spec.motion,
        "start": spec.start,
        "n_vehicles": spec.n_vehicles,
        "seed": spec.seed,
        "steps": summary["steps"],
        "converged_iteration": summary["converged_iteration"],
        "speed_matched_iteration": summary["speed_matched_iteration"],
        "e_x": stat("e_x", np.mean),
        "e_y": stat("e_y", np.mean),
        "e_z": stat("e_z", np.mean),
        "e_a_max": stat("e_a", np.max),
        "e_a_median_second_half": summary["e_a_median_second_half"],
        "seen_fraction": summary["seen_fraction"],
        "speed_ratio_mean": stat("speed_ratio", np.mean),
        "seen_all_final": all(v["e_a"] is not None for v in veh),
        "coverage_total_deg": summary["coverage_total_deg"],
        "coverage_effective_deg": summary["coverage_effective_deg"],
        "coverage_ideal_deg": summary["coverage_ideal_deg"],
        "coverage_reached_iteration": summary["coverage_reached_iteration"],
        "angular_evenness": summary["angular_evenness"],
        "min_separation_m": summary["min_separation_m"],
        "error": None,
    }


def run_dir_name(spec: RunSpec) -> str:
    """``<motion>_<start>_n<N>_s<seed>`` — the per-run directory name under ``save_dir``."""
    return f"{spec.motion}_{spec.start}_n{spec.n_vehicles:02d}_s{spec.seed}"


def run_one(runner: Runner, spec: RunSpec, save_dir: str | Path | None = None) -> dict[str, Any]:
    """Run ``spec`` with ``runner`` and reduce it to one flat row; a failing run gives a row with
    ``error`` set (the sweep goes on) rather than killing the pool. With ``save_dir`` the full run
    (``metrics.csv``, ``summary.json``, plots) is also written to ``save_dir/<run_dir_name>/``."""
    t0 = time.perf_counter()
    try:
        record = runner(spec)
        if save_dir is not None:
            from swarm_ctl.report.results_dir import write_run

            _, summary = write_run(record, run_dir=Path(save_dir) / run_dir_name(spec))
        else:
            summary = summarize(record, compute_metrics(record))
        row = _row_from_summary(spec, summary)
    except Exception as exc:  # noqa: BLE001 - reported in the row, logged with traceback
        log.warning("run %s failed: %s", spec, exc)
        row = {"motion": spec.motion, "start": spec.start, "n_vehicles": spec.n_vehicles, "seed": spec.seed,
               "error": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc(limit=5)}
    row["runner"] = getattr(runner, "name", type(runner).__name__)
    row["wall_s"] = time.perf_counter() - t0
    return row


def run_sweep(runner: Runner, specs: Sequence[RunSpec], backend: str = "process",
              max_workers: int | None = None, address: str | None = None,
              progress: Callable[[int, int, dict[str, Any]], None] | None = None,
              save_dir: str | Path | None = None) -> list[dict[str, Any]]:
    """Run every spec through ``runner`` on ``backend``; rows come back in ``specs`` order.

    ``progress(done, total, row)`` is called as rows complete (process/serial backends);
    ``save_dir``: also write every run's full results directory there (see :func:`run_one`).
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    specs = list(specs)
    total = len(specs)
    if backend in ("ray", "dask"):
        if not address:
            raise ValueError(f"backend {backend!r} needs an address (e.g. ray://head:10001, tcp://sched:8786)")
        return (_run_ray if backend == "ray" else _run_dask)(runner, specs, address, save_dir)
    rows: list[dict[str, Any] | None] = [None] * total
    if backend == "serial" or total <= 1:
        for i, s in enumerate(specs):
            rows[i] = run_one(runner, s, save_dir)
            if progress:
                progress(i + 1, total, rows[i])
        return rows  # type: ignore[return-value]
    workers = max(1, min(max_workers or os.cpu_count() or 1, total))
    from concurrent.futures import as_completed

    with ProcessPoolExecutor(max_workers=workers) as pool:
        futs = {pool.submit(run_one, runner, s, save_dir): i for i, s in enumerate(specs)}
        for done, fut in enumerate(as_completed(futs), 1):
            rows[futs[fut]] = fut.result()
            if progress:
                progress(done, total, rows[futs[fut]])
    return rows  # type: ignore[return-value]


def _run_ray(runner: Runner, specs: list[RunSpec], address: str,
             save_dir: str | Path | None) -> list[dict[str, Any]]:
    try:
        import ray
    except ImportError as exc:  # pragma: no cover - optional extra
        raise ImportError("the ray backend needs `pip install 'swarm-ctl[cluster]'` (ray)") from exc
    if not ray.is_initialized():
        ray.init(address=address)
    remote = ray.remote(run_one)
    ref_runner = ray.put(runner)
    return ray.get([remote.remote(ref_runner, s, save_dir) for s in specs])


def _run_dask(runner: Runner, specs: list[RunSpec], address: str,
              save_dir: str | Path | None) -> list[dict[str, Any]]:
    try:
        from dask.distributed import Client
    except ImportError as exc:  # pragma: no cover - optional extra
        raise ImportError("the dask backend needs `pip install 'swarm-ctl[cluster]'` "
                          "(dask[distributed])") from exc
    with Client(address) as client:
        futs = client.map(run_one, [runner] * len(specs), specs, [save_dir] * len(specs), pure=False)
        return client.gather(futs)
