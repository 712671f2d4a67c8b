"""Formation trials beyond the paper (issue 5, docs/FORMATION.md): random starts about a target and
the formation / acquisition figures of a run of :func:`swarm_ctl.sim.simulate`.

* :func:`random_start_scenario`: N UAVs uniform in area in an annulus about the target, pairwise
  apart, with the target hidden from every camera at t = 0;
* :func:`formation_metrics`: effective view, coverage / centring / e_a times, separation, evenness.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from swarm_ctl import metrics
from swarm_ctl.config import CoreConfig
from swarm_ctl.errors import ConfigError
from swarm_ctl.geometry.frames import ned_to_camera, rot_ned_from_camera
from swarm_ctl.sim.closed_loop import EA_THRESHOLD, Scenario, SimResult, TargetMotionLike, first_from

#: Coverage target: effective view ≥ this fraction of the ideal min(360°, 80° N).
COVERAGE_FRACTION = 0.99
#: "Centred": max(e_x, e_y) below this (5 % of the half image: 16 px horizontally, 12 px vertically).
CENTRED_ERROR = 0.05


def annulus_positions(n: int, rng: np.random.Generator, centre_ne_m=(0.0, 0.0), min_radius_m: float = 50.0,
                      max_radius_m: float = 400.0, altitude_m: float = 50.0,
                      min_gap_m: float = 30.0) -> np.ndarray:
    """N positions (N, 3) NED, ``altitude_m`` up, uniform in area in the annulus ``min_radius_m ≤
    ‖(N, E) − c‖ ≤ max_radius_m`` about ``centre_ne_m``, pairwise ≥ ``min_gap_m`` apart (rejection
    sampling: ``r = sqrt(U(r_min², r_max²))``, bearing ``U(−π, π)``); :class:`ConfigError` if the
    annulus cannot take them."""
    cn, ce = float(centre_ne_m[0]), float(centre_ne_m[1])
    pos = np.zeros((0, 3))
    for _ in range(100000):
        if len(pos) == n:
            return pos
        r = math.sqrt(rng.uniform(min_radius_m**2, max_radius_m**2))
        a = rng.uniform(-math.pi, math.pi)
        p = np.array([cn + r * math.cos(a), ce + r * math.sin(a), -altitude_m])
        if len(pos) == 0 or np.min(np.linalg.norm(pos - p, axis=1)) >= min_gap_m:
            pos = np.vstack([pos, p])
    if len(pos) == n:
        return pos
    raise ConfigError("random_start", f"cannot place {n} UAVs {min_gap_m} m apart in the start annulus")


def random_start_scenario(n: int, rng: np.random.Generator, cfg: CoreConfig | None = None, *,
                          steps: int = 300, min_radius_m: float = 50.0, max_radius_m: float = 400.0,
                          altitude_m: float = 50.0, min_gap_m: float = 30.0, target_hidden: bool = True,
                          target_motion: TargetMotionLike | None = None,
                          target_velocity: Callable[[float], np.ndarray] | None = None) -> Scenario:
    """N UAVs uniform in area in the annulus ``min_radius_m ≤ ‖(N, E) − p_q‖ ≤ max_radius_m`` about the
    target's start, ``altitude_m`` up, pairwise ≥ ``min_gap_m`` apart, gimbal level (pitch 0) and
    headings uniform in [−π, π) — with ``target_hidden`` redrawn until the target is outside every
    camera's image at t = 0 (the hardest acquisition case).  The target rests unless a
    ``target_motion`` or ``target_velocity`` is given.  The annulus and gap are those of the sweep's
    random start (docs/RESULTS.md)."""
    if n < 1:
        raise ConfigError("random_start_scenario.n", f"must be >= 1, got {n}")
    cam = (cfg if cfg is not None else CoreConfig()).camera.model()
    q0 = np.zeros(3) if target_motion is None else np.asarray(target_motion.state(0.0)[0], dtype=float)
    pos = annulus_positions(n, rng, q0[:2], min_radius_m, max_radius_m, altitude_m, min_gap_m)
    yaw = rng.uniform(-math.pi, math.pi, size=n)
    for _ in range(1000):
        p_cam = ned_to_camera(q0[None, :], pos, rot_ned_from_camera(yaw, np.zeros(n)))
        uv, valid = cam.project_many(p_cam)
        hit = valid & cam.in_fov(uv)
        if not (target_hidden and hit.any()):
            break
        yaw = np.where(hit, rng.uniform(-math.pi, math.pi, size=n), yaw)
    kw: dict = {"target_motion": target_motion}
    if target_velocity is not None:
        kw["target_velocity"] = target_velocity
    elif target_motion is None:
        kw["target_velocity"] = _still
    return Scenario(uav_pos_ned_m=tuple(map(tuple, pos.tolist())), uav_yaw_rad=tuple(yaw.tolist()),
                    gimbal_pitch_rad=0.0, target_pos_ned_m=tuple(q0.tolist()), steps=steps, **kw)


def _still(t_s: float) -> np.ndarray:
    return np.zeros(3)


@dataclass(frozen=True, slots=True, eq=False)
class FormationMetrics:
    """Formation / acquisition figures of a run (times in s from the start; None = not reached).

    * ``effective_view_deg`` (K,): union of the 80° sectors of the cameras that see the target;
      ``ideal_view_deg`` = min(360°, 80° N); ``coverage_time_s``: first t from which
      ``effective ≥ COVERAGE_FRACTION · ideal`` holds to the end of the run;
    * ``centred_time_s`` (N,): per UAV, first t from which the target is in view with
      ``max(e_x, e_y) < CENTRED_ERROR`` to the end; ``ea_time_s`` (N,): the same for ``e_a < 1e-3``;
    * ``min_separation_m``: closest pair over the run (3-D); ``median_e_a``: median over UAVs and
      steps from ``from_s`` on (a camera that does not see the target counts e_a = 1);
      ``evenness`` (K,): :func:`swarm_ctl.metrics.angular_spacing_evenness`.
    """

    effective_view_deg: np.ndarray
    ideal_view_deg: float
    coverage_time_s: float | None
    centred_time_s: tuple[float | None, ...]
    ea_time_s: tuple[float | None, ...]
    min_separation_m: float
    median_e_a: float
    evenness: np.ndarray

    @property
    def acquisition_time_s(self) -> float | None:
        """Slowest UAV's time to centre (both criteria): max over UAVs of centred and e_a times."""
        ts = self.centred_time_s + self.ea_time_s
        return None if any(t is None for t in ts) else max(ts)


def formation_metrics(result: SimResult, from_s: float = 0.0) -> FormationMetrics:
    """:class:`FormationMetrics` of a run (vectorised over the whole run; ``from_s`` for the median e_a)."""
    dt = result.cfg.control.dt_s
    n = result.n_uav
    bearings = metrics.bearings_from_target(result.pos_ned_m, result.target_pos_ned_m)
    eff = np.degrees(metrics.effective_view_angle_rad(bearings, valid=result.seen))
    ideal = min(360.0, 80.0 * n)

    def t_of(ok: np.ndarray) -> float | None:
        k = first_from(ok)
        return None if k is None else k * dt

    ex = np.nan_to_num(result.e_x, nan=1.0)
    ey = np.nan_to_num(result.e_y, nan=1.0)
    e_a = np.where(result.seen, np.nan_to_num(result.e_a, nan=1.0), 1.0)
    centred = result.seen & (np.maximum(ex, ey) < CENTRED_ERROR)
    ea_ok = e_a < EA_THRESHOLD
    k0 = min(int(round(from_s / dt)), result.t_s.size - 1)
    return FormationMetrics(
        effective_view_deg=eff,
        ideal_view_deg=ideal,
        coverage_time_s=t_of(eff >= COVERAGE_FRACTION * ideal - 1e-9),
        centred_time_s=tuple(t_of(centred[:, i]) for i in range(n)),
        ea_time_s=tuple(t_of(ea_ok[:, i]) for i in range(n)),
        min_separation_m=float(np.min(metrics.spacing(result.pos_ned_m).min_m)) if n > 1 else math.inf,
        median_e_a=float(np.median(e_a[k0:])),
        evenness=metrics.angular_spacing_evenness(bearings),
    )
