"""The paper's metrics of a :class:`~swarm_ctl.report.record.RunRecord` and its ``summary.json`` content.

:func:`compute_metrics` evaluates them per step with :mod:`swarm_ctl.metrics` (never re-implemented
here); :func:`summarize` condenses them into the run summary (final values, convergence, coverage,
separation) as strict JSON.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from swarm_ctl.report.record import RunRecord

#: The paper's convergence threshold on max_i e_a (issue 5: "max e_a < 1e-3 for the rest of the run").
CONVERGENCE_THRESHOLD = 1e-3
#: Speeds are "matched" when |‖v_c‖/‖v_q‖ − 1| stays within this (issue 2: "within 5%").
SPEED_MATCH_TOLERANCE = 0.05
#: Coverage counts as reached at this fraction of the ideal min(360°, fov·N) (issue 5: "≥ 99%").
COVERAGE_FRACTION = 0.99
#: Below this target speed the speed ratio is undefined (NaN) and matching uses this floor.
MIN_TARGET_SPEED_M_S = 0.1


@dataclass(frozen=True, eq=False)
class RunMetrics:
    """The paper's metrics of a :class:`RunRecord`, per step (computed by :mod:`swarm_ctl.metrics`).

    ``e_x, e_y, e_z, e_a``: (T, N), NaN where the camera does not see the target (e_z is defined
    from the geometry and is never NaN). ``coverage_total_deg`` / ``coverage_effective_deg``: (T,)
    total (fov·N) and effective (union of the cameras' angular sectors around the target) view
    angle. ``min_separation_m``: (T,) closest UAV pair (inf for N = 1). ``speed_ratio``: (T, N)
    ‖v_c‖ / ‖v_q‖ (NaN while the target is at rest). ``converged_iteration``: first iteration from
    which max_i e_a < threshold for the rest of the run, None if never. ``speed_matched_iteration``:
    same for max_i speed-matching error < :data:`SPEED_MATCH_TOLERANCE`. ``angular_evenness``: (T,)
    1 = UAVs evenly spaced in bearing around the target, 0 = all on one bearing.
    ``coverage_reached_iteration``: first iteration from which the effective view angle stays
    ≥ :data:`COVERAGE_FRACTION` × min(360°, fov·N).
    """

    e_x: np.ndarray
    e_y: np.ndarray
    e_z: np.ndarray
    e_a: np.ndarray
    coverage_total_deg: np.ndarray
    coverage_effective_deg: np.ndarray
    min_separation_m: np.ndarray
    speed_ratio: np.ndarray
    converged_iteration: int | None
    speed_matched_iteration: int | None
    threshold: float = CONVERGENCE_THRESHOLD
    angular_evenness: np.ndarray | None = None
    coverage_reached_iteration: int | None = None


def first_iteration_holding(ok: np.ndarray) -> int | None:
    """First index k with ``ok[j]`` for every j ≥ k (None if ``ok[-1]`` is False). ``ok``: (T,) bool."""
    ok = np.asarray(ok, dtype=bool)
    if ok.size == 0 or not ok[-1]:
        return None
    bad = np.flatnonzero(~ok)
    return 0 if bad.size == 0 else int(bad[-1] + 1)


def compute_metrics(record: RunRecord, threshold: float = CONVERGENCE_THRESHOLD) -> RunMetrics:
    """Evaluate the paper's metrics on every step of ``record`` with :mod:`swarm_ctl.metrics`.

    Steps where a camera does not see the target (NaN ``uv_px``) get NaN e_x, e_y, e_a, count as
    "not converged", and that camera is left out of the total / effective view angle of that step.
    """
    from swarm_ctl import metrics as M

    seen = np.isfinite(record.uv_px).all(axis=-1)  # (T, N)
    centre = np.array([record.camera.cu_px, record.camera.cv_px])
    uv = np.where(seen[..., None], record.uv_px, centre)
    rel = record.target_pos_ned_m[:, None, :] - record.uav_pos_ned_m  # p_q/c = p_q − p_c
    ve = M.view_errors(uv, rel, record.camera, record.desired_distance_m)
    e_x = np.where(seen, ve.e_x, np.nan)
    e_y = np.where(seen, ve.e_y, np.nan)
    e_a = np.where(seen, ve.e_a, np.nan)
    w = math.radians(record.fov_deg)
    bearings = M.bearings_from_target(record.uav_pos_ned_m, record.target_pos_ned_m)
    total = np.degrees(M.total_view_angle_rad(seen, w))
    effective = np.degrees(M.effective_view_angle_rad(bearings, w, valid=seen))
    evenness = M.angular_spacing_evenness(bearings)
    min_sep = M.spacing(record.uav_pos_ned_m).min_m
    tspeed = np.linalg.norm(record.target_vel_ned_m_s, axis=-1)
    moving = tspeed >= MIN_TARGET_SPEED_M_S
    ratio = np.where(moving[:, None], np.linalg.norm(record.uav_vel_ned_m_s, axis=-1)
                     / np.where(moving, tspeed, 1.0)[:, None], np.nan)
    match_err = M.speed_matching_error(record.uav_vel_ned_m_s, record.target_vel_ned_m_s,
                                       MIN_TARGET_SPEED_M_S)
    conv = M.converged_iteration(np.where(seen, ve.e_a, np.finfo(float).max), threshold)
    matched = first_iteration_holding(np.max(match_err, axis=-1) < SPEED_MATCH_TOLERANCE)
    ideal = min(360.0, record.fov_deg * record.n_vehicles)
    covered = first_iteration_holding(effective >= COVERAGE_FRACTION * ideal)
    return RunMetrics(e_x=e_x, e_y=e_y, e_z=ve.e_z, e_a=e_a, coverage_total_deg=total,
                      coverage_effective_deg=effective, min_separation_m=min_sep, speed_ratio=ratio,
                      converged_iteration=conv, speed_matched_iteration=matched, threshold=threshold,
                      angular_evenness=evenness, coverage_reached_iteration=covered)


def _json_value(v: Any) -> Any:
    """NaN/inf -> None, numpy scalars/arrays -> Python, recursively (strict JSON)."""
    if isinstance(v, Mapping):
        return {str(k): _json_value(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_json_value(x) for x in v]
    if isinstance(v, np.ndarray):
        return [_json_value(x) for x in v.tolist()]
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        f = float(v)
        return f if math.isfinite(f) else None
    if isinstance(v, Path):
        return str(v)
    return v


def summarize(record: RunRecord, metrics: RunMetrics | None = None) -> dict[str, Any]:
    """``summary.json`` content: run shape, convergence, per-vehicle finals, coverage, separation.

    Per-vehicle ``e_x, e_y, e_a`` are the values at the final step (NaN -> null when the target is not
    seen there), ``speed_ratio`` = ‖v_c‖/‖v_q‖ at the final step; coverage is at the final step;
    ``min_separation_m`` is the minimum over the whole run (null for one vehicle); ``e_a_median``
    (``_second_half``) is the median over every seen (step, vehicle) of the run (of its second half).
    """
    m = compute_metrics(record) if metrics is None else metrics
    last = record.steps - 1
    vehicles = []
    for i in range(record.n_vehicles):
        vehicles.append({
            "vehicle": i,
            "e_x": float(m.e_x[last, i]),
            "e_y": float(m.e_y[last, i]),
            "e_z": float(m.e_z[last, i]),
            "e_a": float(m.e_a[last, i]),
            "speed_m_s": float(np.linalg.norm(record.uav_vel_ned_m_s[last, i])),
            "speed_ratio": float(m.speed_ratio[last, i]),
            "seen_fraction": float(np.mean(np.isfinite(record.uv_px[:, i]).all(axis=-1))),
        })
    sep = m.min_separation_m[np.isfinite(m.min_separation_m)]
    ea_all = m.e_a[np.isfinite(m.e_a)]
    ea_late = m.e_a[record.steps // 2:]
    ea_late = ea_late[np.isfinite(ea_late)]
    summary = {
        "n_vehicles": record.n_vehicles,
        "dt_s": record.dt_s,
        "steps": record.steps,
        "duration_s": float(record.t_s[-1] - record.t_s[0]),
        "convergence_threshold": m.threshold,
        "converged_iteration": m.converged_iteration,
        "converged_time_s": None if m.converged_iteration is None else m.converged_iteration * record.dt_s,
        "speed_matched_iteration": m.speed_matched_iteration,
        "speed_match_tolerance": SPEED_MATCH_TOLERANCE,
        "target_speed_m_s": float(np.linalg.norm(record.target_vel_ned_m_s[last])),
        "e_a_median": float(np.median(ea_all)) if ea_all.size else None,
        "e_a_median_second_half": float(np.median(ea_late)) if ea_late.size else None,
        "seen_fraction": float(np.mean(np.isfinite(record.uv_px).all(axis=-1))),
        "vehicles": vehicles,
        "fov_deg": record.fov_deg,
        "coverage_total_deg": float(m.coverage_total_deg[last]),
        "coverage_effective_deg": float(m.coverage_effective_deg[last]),
        "coverage_ideal_deg": float(min(360.0, record.fov_deg * record.n_vehicles)),
        "coverage_reached_iteration": m.coverage_reached_iteration,
        "coverage_fraction": COVERAGE_FRACTION,
        "min_separation_m": float(sep.min()) if sep.size else None,
        "final_min_separation_m": float(m.min_separation_m[last]) if np.isfinite(m.min_separation_m[last])
        else None,
        "angular_evenness": None if m.angular_evenness is None else float(m.angular_evenness[last]),
        "info": dict(record.info),
    }
    return _json_value(summary)
