"""One run's record, its metrics, and the ``runs/<UTC stamp>/`` results directory.

:class:`RunRecord` is the common per-step record both the pure closed-loop simulation
(:func:`from_sim_result`) and the emulated demo (:func:`from_step_logs`: agent JSON-lines step logs
plus, optionally, the emulator's ground truth) are converted into. Shapes (T steps, N vehicles)::

    t_s               (T,)        time since start (s)
    uav_pos_ned_m     (T, N, 3)   UAV (camera) positions, world NED (m)
    uav_vel_ned_m_s   (T, N, 3)   UAV velocities, NED (m/s)
    uav_yaw_rad       (T, N)      headings ψ (NED yaw, from north towards east = paper θz)
    target_pos_ned_m  (T, 3)      target position, NED (m): the truth (``info["target"] == "truth"``)
    target_vel_ned_m_s(T, 3)      target velocity, NED (m/s)    or an agent's estimate ("estimate")
    uv_px             (T, N, 2)   target pixel centre in each camera; NaN where unseen

:func:`compute_metrics` evaluates the paper's metrics with :mod:`swarm_ctl.metrics` (never
re-implemented here); :func:`write_run` writes ``metrics.csv`` (one row per step × vehicle),
``summary.json`` and the PNG figures of :mod:`swarm_ctl.report.plots`;
:func:`demo_summary_text` / :func:`demo_summary_table` format a summary for the terminal and
:func:`live_table` the agents' latest step-log lines for a live display.
"""

from __future__ import annotations

import csv
import json
import logging
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from swarm_ctl.geometry.camera import PinholeCamera
from swarm_ctl.report.jsonl import read_jsonl

log = logging.getLogger(__name__)

#: The paper's convergence threshold on max_i e_a (issue 5: "max e_a < 1e-3 for the rest of the run").
CONVERGENCE_THRESHOLD = 1e-3
#: Speeds are "matched" when |‖v_c‖/‖v_q‖ − 1| stays within this (issue 2: "within 5%").
SPEED_MATCH_TOLERANCE = 0.05
#: Coverage counts as reached at this fraction of the ideal min(360°, fov·N) (issue 5: "≥ 99%").
COVERAGE_FRACTION = 0.99
#: Below this target speed the speed ratio is undefined (NaN) and matching uses this floor.
MIN_TARGET_SPEED_M_S = 0.1

CSV_COLUMNS = (
    "iteration", "t_s", "vehicle",
    "pos_n_m", "pos_e_m", "pos_d_m",
    "vel_n_m_s", "vel_e_m_s", "vel_d_m_s", "speed_m_s", "yaw_rad",
    "target_pos_n_m", "target_pos_e_m", "target_pos_d_m",
    "target_vel_n_m_s", "target_vel_e_m_s", "target_vel_d_m_s", "target_speed_m_s",
    "u_px", "v_px", "e_x", "e_y", "e_z", "e_a",
)


class RunRecordError(ValueError):
    """A run record (or the data it is built from) is malformed; the message names the field."""


def _arr(name: str, value: Any, shape: tuple[int | None, ...], allow_nan: bool = False) -> np.ndarray:
    a = np.array(value, dtype=float)  # copy: the record owns its arrays
    if a.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, a.shape, strict=True)):
        want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
        raise RunRecordError(f"{name} must have shape {want}, got {a.shape}")
    bad = np.isinf(a) if allow_nan else ~np.isfinite(a)
    if np.any(bad):
        raise RunRecordError(f"{name} must be finite{' (NaN allowed)' if allow_nan else ''}")
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class RunRecord:
    """Per-step arrays of one closed-loop run (T steps, N vehicles); see the module docstring.

    ``camera`` and ``desired_distance_m`` (d_q) are what the metrics need; ``fov_deg`` is the view
    angle credited to each camera (the paper's 80°, :data:`swarm_ctl.metrics.CAMERA_VIEW_ANGLE_RAD`;
    ``None`` = the camera's horizontal FOV, 80.0002° for Table 1's intrinsics); ``info`` holds
    JSON-serialisable provenance (source, scenario, seed, mode, ...). Optional arrays: commanded
    velocity ``cmd_vel_ned_m_s`` (T, N, 3) and each vehicle's target estimate
    ``target_est_pos_ned_m`` (T, N, 3) (NaN allowed in both).
    """

    t_s: np.ndarray
    uav_pos_ned_m: np.ndarray
    uav_vel_ned_m_s: np.ndarray
    uav_yaw_rad: np.ndarray
    target_pos_ned_m: np.ndarray
    target_vel_ned_m_s: np.ndarray
    uv_px: np.ndarray
    dt_s: float
    camera: PinholeCamera = field(default_factory=PinholeCamera)
    desired_distance_m: float = 100.0
    fov_deg: float | None = 80.0
    info: Mapping[str, Any] = field(default_factory=dict)
    cmd_vel_ned_m_s: np.ndarray | None = None
    target_est_pos_ned_m: np.ndarray | None = None

    def __post_init__(self) -> None:
        t = _arr("t_s", self.t_s, (None,))
        if t.size == 0:
            raise RunRecordError("t_s must hold at least one step")
        if t.size > 1 and np.any(np.diff(t) <= 0):
            raise RunRecordError("t_s must be strictly increasing")
        T = t.size
        pos = _arr("uav_pos_ned_m", self.uav_pos_ned_m, (T, None, 3))
        N = pos.shape[1]
        if N == 0:
            raise RunRecordError("uav_pos_ned_m must hold at least one vehicle")
        sets = {
            "t_s": t,
            "uav_pos_ned_m": pos,
            "uav_vel_ned_m_s": _arr("uav_vel_ned_m_s", self.uav_vel_ned_m_s, (T, N, 3)),
            "uav_yaw_rad": _arr("uav_yaw_rad", self.uav_yaw_rad, (T, N)),
            "target_pos_ned_m": _arr("target_pos_ned_m", self.target_pos_ned_m, (T, 3)),
            "target_vel_ned_m_s": _arr("target_vel_ned_m_s", self.target_vel_ned_m_s, (T, 3)),
            "uv_px": _arr("uv_px", self.uv_px, (T, N, 2), allow_nan=True),
        }
        for name in ("cmd_vel_ned_m_s", "target_est_pos_ned_m"):
            if getattr(self, name) is not None:
                sets[name] = _arr(name, getattr(self, name), (T, N, 3), allow_nan=True)
        if not (math.isfinite(self.dt_s) and self.dt_s > 0):
            raise RunRecordError(f"dt_s must be positive and finite, got {self.dt_s!r}")
        if not (math.isfinite(self.desired_distance_m) and self.desired_distance_m > 0):
            raise RunRecordError(f"desired_distance_m must be positive, got {self.desired_distance_m!r}")
        fov = math.degrees(self.camera.hfov_rad) if self.fov_deg is None else float(self.fov_deg)
        if not (0 < fov <= 360):
            raise RunRecordError(f"fov_deg must be in (0, 360], got {fov!r}")
        sets["fov_deg"] = fov
        sets["dt_s"] = float(self.dt_s)
        sets["info"] = dict(self.info)
        for k, v in sets.items():
            object.__setattr__(self, k, v)

    @property
    def steps(self) -> int:
        return int(self.t_s.shape[0])

    @property
    def n_vehicles(self) -> int:
        return int(self.uav_pos_ned_m.shape[1])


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


# --- results directory ----------------------------------------------------------------------------
def utc_stamp(now: datetime) -> str:
    """``YYYYmmddTHHMMSSZ`` of an aware datetime (converted to UTC)."""
    return now.astimezone(UTC).strftime("%Y%m%dT%H%M%SZ")


def new_run_dir(out_dir: str | Path = "runs", now: Callable[[], datetime] | None = None) -> Path:
    """Create and return ``out_dir/<UTC stamp>/`` (``-1``, ``-2``… appended if it already exists)."""
    stamp = utc_stamp((now or (lambda: datetime.now(UTC)))())
    base = Path(out_dir)
    base.mkdir(parents=True, exist_ok=True)
    for k in range(1000):
        d = base / (stamp if k == 0 else f"{stamp}-{k}")
        try:
            d.mkdir()
            return d
        except FileExistsError:
            continue
    raise FileExistsError(f"could not create a fresh run directory under {base}")


def _fmt(x: float) -> str:
    return "" if not math.isfinite(x) else repr(float(x))


def write_metrics_csv(record: RunRecord, metrics: RunMetrics, path: str | Path) -> Path:
    """One row per step × vehicle with the columns :data:`CSV_COLUMNS` (empty cell = NaN/unseen)."""
    p = Path(path)
    speed = np.linalg.norm(record.uav_vel_ned_m_s, axis=-1)
    tspeed = np.linalg.norm(record.target_vel_ned_m_s, axis=-1)
    with p.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(CSV_COLUMNS)
        for k in range(record.steps):
            tp, tv = record.target_pos_ned_m[k], record.target_vel_ned_m_s[k]
            for i in range(record.n_vehicles):
                pp, vv, uv = record.uav_pos_ned_m[k, i], record.uav_vel_ned_m_s[k, i], record.uv_px[k, i]
                w.writerow([k, _fmt(record.t_s[k]), i, *map(_fmt, pp), *map(_fmt, vv), _fmt(speed[k, i]),
                            _fmt(record.uav_yaw_rad[k, i]), *map(_fmt, tp), *map(_fmt, tv), _fmt(tspeed[k]),
                            *map(_fmt, uv), _fmt(metrics.e_x[k, i]), _fmt(metrics.e_y[k, i]),
                            _fmt(metrics.e_z[k, i]), _fmt(metrics.e_a[k, i])])
    return p


@dataclass(frozen=True)
class RunPaths:
    """Where :func:`write_run` put things."""

    run_dir: Path
    metrics_csv: Path
    summary_json: Path
    plots: Mapping[str, Path]


def write_run(record: RunRecord, out_dir: str | Path = "runs", plots: bool = True,
              now: Callable[[], datetime] | None = None,
              run_dir: str | Path | None = None) -> tuple[RunPaths, dict[str, Any]]:
    """Write ``metrics.csv``, ``summary.json`` and (if ``plots``) the run PNGs.

    Into ``run_dir`` if given, else a new ``out_dir/<UTC stamp>/``. Returns the paths and the summary.
    """
    d = Path(run_dir) if run_dir is not None else new_run_dir(out_dir, now)
    d.mkdir(parents=True, exist_ok=True)
    m = compute_metrics(record)
    summary = summarize(record, m)
    csv_path = write_metrics_csv(record, m, d / "metrics.csv")
    json_path = d / "summary.json"
    json_path.write_text(json.dumps(summary, indent=2, allow_nan=False) + "\n")
    figs: dict[str, Path] = {}
    if plots:
        from swarm_ctl.report.plots import plot_run

        figs = plot_run(record, m.e_a, d, converged_iteration=m.converged_iteration, threshold=m.threshold,
                        speed_matched_iteration=m.speed_matched_iteration)
    log.info("run written to %s", d)
    return RunPaths(d, csv_path, json_path, figs), summary


# --- terminal text --------------------------------------------------------------------------------
def _num(v: Any, fmt: str) -> str:
    return "—" if v is None else format(v, fmt)


def demo_summary_text(summary: Mapping[str, Any], paths: RunPaths | None = None) -> str:
    """Plain-text summary of a run for the terminal (what ``swarm-ctl demo`` prints)."""
    conv = summary.get("converged_iteration")
    dt = summary.get("dt_s", 0.0)
    lines = [
        f"{summary['n_vehicles']} UAVs, {summary['steps']} steps of {dt:g} s",
        "converged (max e_a < {:g}) at iteration {}".format(summary.get("convergence_threshold", 1e-3),
                                                          "never" if conv is None else
                                                          f"{conv} ({conv * dt:.1f} s)"),
        "speeds matched (±{:.0%}) at iteration {}".format(
            summary.get("speed_match_tolerance", SPEED_MATCH_TOLERANCE),
            _num(summary.get("speed_matched_iteration"), "d").replace("—", "never")),
        "coverage: effective {}° of ideal {}°, total {}°".format(
            _num(summary.get("coverage_effective_deg"), ".1f"),
            _num(summary.get("coverage_ideal_deg"), ".0f"),
            _num(summary.get("coverage_total_deg"), ".0f")),
        f"min separation: {_num(summary.get('min_separation_m'), '.1f')} m",
        "",
        f"{'UAV':>3} {'e_x':>9} {'e_y':>9} {'e_z':>9} {'e_a':>9} {'speed m/s':>9} {'v/v_q':>6}",
    ]
    for v in summary.get("vehicles", []):
        lines.append(f"{v['vehicle']:>3} {_num(v['e_x'], '9.2e')} {_num(v['e_y'], '9.2e')} "
                     f"{_num(v['e_z'], '9.2e')} {_num(v['e_a'], '9.2e')} {_num(v['speed_m_s'], '9.2f')} "
                     f"{_num(v['speed_ratio'], '6.3f')}")
    if paths is not None:
        lines += ["", f"results: {paths.run_dir}", f"  {paths.metrics_csv.name}, {paths.summary_json.name}"
                  + "".join(f", {p.name}" for p in paths.plots.values())]
    return "\n".join(lines)


# --- converters ------------------------------------------------------------------------------------
def _read_jsonl(path: Path) -> list[dict[str, Any]]:
    return read_jsonl(path, RunRecordError)


def _vec(row: Mapping[str, Any], keys: Sequence[str], n: int, where: str) -> np.ndarray:
    for k in keys:
        if k in row and row[k] is not None:
            v = np.asarray(row[k], dtype=float)
            if v.shape != (n,):
                raise RunRecordError(f"{where}: {k} must have {n} components, got {v.shape}")
            return v
    return np.full(n, np.nan)


def _scalar(row: Mapping[str, Any], keys: Sequence[str]) -> float:
    for k in keys:
        if k in row and row[k] is not None:
            return float(row[k])
    return float("nan")


def _nearest_rows(rows: Sequence[Mapping[str, Any]], times: np.ndarray, t_grid: np.ndarray) -> list[int]:
    """Index of the row whose time is nearest to each grid time (``times`` sorted; of equal times
    the last line wins)."""
    j = np.clip(np.searchsorted(times, t_grid, side="right"), 1, max(len(times) - 1, 1))
    prev = np.maximum(j - 1, 0)
    j = np.minimum(j, len(times) - 1)
    return np.where(np.abs(times[prev] - t_grid) <= np.abs(times[j] - t_grid), prev, j).tolist()


def _interp(t_grid: np.ndarray, t: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Linear interpolation of (K, ...) samples at sorted times ``t`` onto ``t_grid``."""
    flat = values.reshape(values.shape[0], -1)
    out = np.stack([np.interp(t_grid, t, flat[:, c]) for c in range(flat.shape[1])], axis=-1)
    return out.reshape((t_grid.size,) + values.shape[1:])


def _vehicles_from_logs(files: Sequence[Path], logs: Sequence[Sequence[Mapping[str, Any]]],
                        times: Sequence[np.ndarray], t: np.ndarray,
                        offsets: np.ndarray) -> tuple[np.ndarray, ...]:
    """Each vehicle's logged position (+ home offset), velocity, yaw and detection at its nearest tick."""
    T, N = t.size, len(files)
    pos, vel, yaw, uv = np.empty((T, N, 3)), np.empty((T, N, 3)), np.empty((T, N)), np.empty((T, N, 2))
    for i, (f, rows) in enumerate(zip(files, logs, strict=True)):
        for k, j in enumerate(_nearest_rows(rows, times[i], t)):
            r, w = rows[j], f"{f}:{j + 1}"
            pos[k, i] = _vec(r, ("pos_ned_m",), 3, w) + offsets[i]
            vel[k, i] = _vec(r, ("meas_vel_ned_m_s", "vel_ned_m_s"), 3, w)
            yaw[k, i] = _scalar(r, ("yaw_rad",))
            uv[k, i] = _vec(r, ("uv_px",), 2, w)
    for name, a in (("pos_ned_m", pos), ("meas_vel_ned_m_s", vel), ("yaw_rad", yaw)):
        if not np.all(np.isfinite(a)):
            raise RunRecordError(f"step logs lack {name} on some steps (and no vehicle truth was given)")
    return pos, vel, yaw, uv


def project_target(camera: PinholeCamera, uav_pos_ned_m, cam_yaw_rad, cam_pitch_rad,
                   target_pos_ned_m) -> np.ndarray:
    """True pixel position of the target in each camera, NaN where it is not in the image.

    ``uv = π(R_NCᵀ (p_q − p_c))`` with ``R_NC = rot_ned_from_camera(yaw, pitch)`` (earth-frame gimbal
    attitude). Shapes: positions (T, N, 3) / (T, 3), angles (T, N) -> (T, N, 2).
    """
    from swarm_ctl.geometry.frames import ned_to_camera, rot_ned_from_camera

    R_NC = rot_ned_from_camera(np.asarray(cam_yaw_rad, float), np.asarray(cam_pitch_rad, float))
    p_c = ned_to_camera(np.asarray(target_pos_ned_m, float)[:, None, :], uav_pos_ned_m, R_NC)
    uv, valid = camera.project_many(p_c)
    ok = valid & camera.in_fov(uv)
    return np.where(ok[..., None], uv, np.nan)


def heading_from_velocity(vel_ned_m_s, initial_rad: float = 0.0, min_speed_m_s: float = 1e-6) -> np.ndarray:
    """Target heading (T,) as the emulator keeps it (:meth:`sim_bridge.target.Target.update`):
    ``ψ_k = atan2(v_E, v_N)`` while ``‖v_NE‖ > min_speed_m_s``, else the previous heading
    (``initial_rad`` before the first move)."""
    v = np.asarray(vel_ned_m_s, dtype=float).reshape(-1, 3)
    out = np.empty(v.shape[0])
    last = float(initial_rad)
    for k, (vn, ve) in enumerate(v[:, :2]):
        if math.hypot(vn, ve) > min_speed_m_s:
            last = math.atan2(ve, vn)
        out[k] = last
    return out


def project_target_box(camera: PinholeCamera, uav_pos_ned_m, cam_yaw_rad, cam_pitch_rad, target_pos_ned_m,
                       target_heading_rad, box_lwh_m) -> np.ndarray:
    """True detector centre: the centre of the target box's clipped bounding rectangle, NaN where
    the emulated camera would not see it.

    The paper's (u, v) is the bounding-box centre; this is the emulator's noise-free measurement
    (:func:`sim_bridge.camera.project_box`: a ``length × width × height`` box on the ground point,
    length along the heading, the rectangle around its 8 projected corners, clipped to the image).
    For a zero-size box it equals :func:`project_target`. Shapes: positions (T, N, 3) / (T, 3),
    angles (T, N), heading (T,) -> (T, N, 2).
    """
    from swarm_ctl.geometry.box import project_box

    pos = np.asarray(uav_pos_ned_m, float)
    tp = np.asarray(target_pos_ned_m, float)
    yaw = np.asarray(cam_yaw_rad, float)
    pitch = np.asarray(cam_pitch_rad, float)
    hdg = np.broadcast_to(np.asarray(target_heading_rad, float), (pos.shape[0],))
    box = tuple(float(x) for x in box_lwh_m)
    out = np.full(pos.shape[:2] + (2,), np.nan)
    for k in range(pos.shape[0]):
        proj = project_box(camera, pos[k], yaw[k], pitch[k], tp[k], float(hdg[k]), box)
        out[k] = np.where(proj.valid[:, None], proj.centre_px, np.nan)
    return out


def from_step_logs(paths: Iterable[str | Path], truth_path: str | Path | None = None,
                   dt_s: float | None = None, camera: PinholeCamera | None = None,
                   desired_distance_m: float = 100.0, fov_deg: float | None = 80.0,
                   phases: Iterable[str] | None = None, origin_offsets_ned_m=None,
                   resample_dt_s: float | None = None,
                   info: Mapping[str, Any] | None = None,
                   target_box_lwh_m: Sequence[float] | None = None) -> RunRecord:
    """Agent step logs (one JSON-lines file per vehicle, in vehicle order) + emulator truth -> record.

    The iterations are the control ticks of the first vehicle's log (``t_s``) — only those whose
    ``phase`` is in ``phases`` if given (e.g. ``{"tracking"}``, :class:`swarm_ctl.agent.agent.Phase`
    values). Every time is in one time base (the emulator's simulation clock).

    **With** ``truth_path`` (the emulator's ground truth, one JSON line per tick, as written by
    :class:`swarm_ctl.report.truth.TruthLogger`)::

        {"t_s": 12.3, "target_pos_ned_m": [3], "target_vel_ned_m_s": [3],
         "vehicles": [{"pos_ned_m": [3], "vel_ned_m_s": [3], "yaw_rad": ψ,
                       "gimbal_pitch_rad": θ, "gimbal_yaw_rad": optional (earth frame; default ψ)}, ...]}

    UAV and target states are the truth interpolated linearly onto the ticks, and ``uv_px`` is the
    true projection of the target (NaN outside the image) — what a perfect detector reports, so the
    errors measure control, not detection. With a target box (``target_box_lwh_m`` (length, width,
    height) m, or ``"target_box_lwh_m"`` in the truth lines, which wins) ``uv_px`` is the centre of
    the box's noiseless bounding rectangle (:func:`project_target_box`, what the emulated camera
    reports and the paper's (u, v)), the box along ``"target_heading_rad"`` of the truth lines or,
    without it, along the target's velocity (:func:`heading_from_velocity`); without a box (or a
    zero-size one) it is the ground point's projection (:func:`project_target`). The agents' logs add
    ``cmd_vel_ned_m_s`` and their target estimate (``target_pos_ned_m`` in the agent log,
    :mod:`swarm_ctl.agent.steplog`) by nearest tick.

    A truth file whose lines have no ``"vehicles"`` is *target-only* truth (e.g. the emulator's target
    system heard on the GCS link, :mod:`swarm_ctl.report.emulated`): the target is the truth, and the
    vehicles and detections come from the agents' logs as below.

    **Without** truth the record comes from the agent logs alone: ``pos_ned_m``,
    ``meas_vel_ned_m_s`` (or ``vel_ned_m_s``), ``yaw_rad`` and ``uv_px`` (null when unseen) are
    required, and the target is the first vehicle's *estimate* (``info["target"] = "estimate"``;
    ticks before its first estimate are dropped).

    With ``resample_dt_s`` the iterations are a uniform grid ``t_0 + k Δt`` over the first vehicle's
    wanted ticks, each filled from every vehicle's nearest tick (agents tick on detections, so
    their logs are irregular); without it, repeated tick times keep their last line.

    Each agent logs NED about its *own* origin (docs/AGENT.md); ``origin_offsets_ned_m`` (N, 3) is each
    vehicle's origin in the common world frame and is added to its logged ``pos_ned_m`` and target
    estimate (needed without truth whenever the origins differ; the truth is already in the world
    frame). Without truth and offsets, logs that carry ``origin_lla`` (the geodetic point of the
    vehicle's origin, written by the agent) are put into the first vehicle's frame through it.

    ``dt_s`` defaults to the median tick interval. Raises :class:`RunRecordError` naming the file.
    """
    files = [Path(p) for p in paths]
    if not files:
        raise RunRecordError("from_step_logs needs at least one step log")
    logs = [_read_jsonl(f) for f in files]
    for f, rows in zip(files, logs, strict=True):
        if not rows:
            raise RunRecordError(f"empty step log: {f}")
    N = len(files)
    cam = camera or PinholeCamera()
    if origin_offsets_ned_m is None:
        offsets = np.zeros((N, 3))
        origins = [next((r.get("origin_lla") for r in rows if r.get("origin_lla")), None) for rows in logs]
        if truth_path is None and N > 1 and all(o is not None for o in origins):
            # each agent logs its own origin's geodetic point: the common frame is the first vehicle's
            from swarm_ctl.geometry.frames import geodetic_to_ned
            offsets = np.array([geodetic_to_ned(*o, *origins[0]) for o in origins], dtype=float).reshape(N, 3)
    else:
        offsets = np.asarray(origin_offsets_ned_m, dtype=float)
        if offsets.shape != (N, 3) or not np.all(np.isfinite(offsets)):
            raise RunRecordError(f"origin_offsets_ned_m must be a finite ({N}, 3) array, got {offsets.shape}")
    times = []
    for f, rows in zip(files, logs, strict=True):
        tt = np.array([_scalar(r, ("t_s", "t")) for r in rows])
        if not np.all(np.isfinite(tt)) or np.any(np.diff(tt) < 0):
            raise RunRecordError(f"{f}: t_s must be present, finite and non-decreasing")
        times.append(tt)
    keep0 = np.ones(len(logs[0]), dtype=bool)
    if phases is not None:
        wanted = set(phases)
        keep0 &= np.array([r.get("phase") in wanted for r in logs[0]])
    if truth_path is None:
        keep0 &= np.array([r.get("target_pos_ned_m") is not None for r in logs[0]])
    if not np.any(keep0):
        raise RunRecordError(f"{files[0]}: no step in the wanted phases"
                             + ("" if truth_path is not None else " with a target estimate"))
    logs[0] = [r for r, k in zip(logs[0], keep0, strict=True) if k]
    times[0] = times[0][keep0]
    if phases is not None:  # the other vehicles' ticks in the wanted phases, if they have any
        for i in range(1, N):
            keep = np.array([r.get("phase") in wanted for r in logs[i]])
            if np.any(keep):
                logs[i] = [r for r, k in zip(logs[i], keep, strict=True) if k]
                times[i] = times[i][keep]
    t = times[0]
    extra: dict[str, Any] = {}
    if resample_dt_s is not None:
        if not (math.isfinite(resample_dt_s) and resample_dt_s > 0):
            raise RunRecordError(f"resample_dt_s must be positive, got {resample_dt_s!r}")
        # iteration k at t_0 + k Δt; each vehicle's nearest logged tick supplies its values
        t = t[0] + np.arange(int(math.floor((t[-1] - t[0]) / resample_dt_s + 1e-9)) + 1) * resample_dt_s
        dt_s = resample_dt_s if dt_s is None else dt_s
        extra["resampled_dt_s"] = resample_dt_s
    else:
        # ticks logged twice at the same vehicle time (bursts): keep the last of each
        last = np.append(np.diff(t) > 0, True)
        t = t[last]
    if truth_path is not None:
        truth = _read_jsonl(Path(truth_path))
        if not truth:
            raise RunRecordError(f"empty ground-truth log: {truth_path}")
        tt = np.array([_scalar(r, ("t_s", "t")) for r in truth])
        order = np.argsort(tt, kind="stable")
        truth = [truth[j] for j in order]
        tt = tt[order]
        keep = (t >= tt[0]) & (t <= tt[-1])
        if not np.any(keep):
            raise RunRecordError(f"{truth_path}: its times [{tt[0]}, {tt[-1]}] do not cover the step logs")
        t = t[keep]
        where = str(truth_path)

        def veh(j: int, key: str, n: int, default: float | None = None) -> np.ndarray:
            vs = truth[j].get("vehicles")
            if not isinstance(vs, list) or len(vs) < N:
                raise RunRecordError(f"{where}:{j + 1}: 'vehicles' must list {N} vehicles")
            out = np.empty((N, n))
            for i in range(N):
                v = vs[i].get(key)
                if v is None and default is not None:
                    out[i] = default
                elif v is None and key == "gimbal_yaw_rad":
                    out[i] = vs[i]["yaw_rad"]
                else:
                    out[i] = np.asarray(v, float).reshape(n) if v is not None else np.nan
            return out

        J = range(len(truth))
        tp = _interp(t, tt, np.array([_vec(r, ("target_pos_ned_m",), 3, where) for r in truth]))
        tv = _interp(t, tt, np.array([_vec(r, ("target_vel_ned_m_s",), 3, where) for r in truth]))
        extra["truth"] = str(truth_path)
    if truth_path is not None and not all("vehicles" in r for r in truth):
        # target-only truth (e.g. the emulator's target system heard on the GCS link): vehicles,
        # detections from the agents' logs
        pos, vel, yaw, uv = _vehicles_from_logs(files, logs, times, t, offsets)
        extra["target"] = "truth"
        extra["vehicles"] = "logs"
    elif truth_path is not None:
        pos = _interp(t, tt, np.array([veh(j, "pos_ned_m", 3) for j in J]))
        vel = _interp(t, tt, np.array([veh(j, "vel_ned_m_s", 3) for j in J]))
        yaw_raw = np.array([veh(j, "yaw_rad", 1)[:, 0] for j in J])
        gyaw_raw = np.array([veh(j, "gimbal_yaw_rad", 1)[:, 0] for j in J])
        pitch = _interp(t, tt, np.array([veh(j, "gimbal_pitch_rad", 1, 0.0)[:, 0] for j in J]))
        yaw = _interp(t, tt, np.unwrap(yaw_raw, axis=0))
        gyaw = _interp(t, tt, np.unwrap(gyaw_raw, axis=0))
        yaw = (yaw + np.pi) % (2 * np.pi) - np.pi
        box_rows = [r.get("target_box_lwh_m") for r in truth if r.get("target_box_lwh_m") is not None]
        box = box_rows[0] if box_rows else target_box_lwh_m
        if box is not None:
            box = np.asarray(box, float).reshape(-1)
            if box.shape != (3,) or not np.all(np.isfinite(box)) or np.any(box < 0):
                raise RunRecordError(f"target_box_lwh_m must be 3 finite lengths >= 0 (m), "
                                     f"got {box.tolist()}")
        if box is not None and np.any(box > 0):
            if all(r.get("target_heading_rad") is not None for r in truth):
                hdg = _interp(t, tt, np.unwrap(np.array([float(r["target_heading_rad"]) for r in truth])))
                extra["target_heading"] = "truth"
            else:
                hdg = heading_from_velocity(tv)
                extra["target_heading"] = "velocity"
            uv = project_target_box(cam, pos, gyaw, pitch, tp, hdg, box)
            extra["uv"] = "box_centre"
            extra["target_box_lwh_m"] = box.tolist()
        else:
            uv = project_target(cam, pos, gyaw, pitch, tp)
            extra["uv"] = "ground_point"
        extra["target"] = "truth"
        extra["vehicles"] = "truth"
    else:
        pos, vel, yaw, uv = _vehicles_from_logs(files, logs, times, t, offsets)
        idx0 = _nearest_rows(logs[0], times[0], t)
        tp = np.array([_vec(logs[0][j], ("target_pos_ned_m",), 3, str(files[0])) for j in idx0]) + offsets[0]
        tv = np.array([_vec(logs[0][j], ("target_vel_ned_m_s",), 3, str(files[0])) for j in idx0])
        extra["target"] = "estimate"
        for name, a in (("target_pos_ned_m", tp), ("target_vel_ned_m_s", tv)):
            if not np.all(np.isfinite(a)):
                raise RunRecordError(f"step logs lack {name} on some steps (and no truth_path was given)")
    T = t.size
    cmd = np.full((T, N, 3), np.nan)
    est = np.full((T, N, 3), np.nan)
    for i, (f, rows) in enumerate(zip(files, logs, strict=True)):
        for k, j in enumerate(_nearest_rows(rows, times[i], t)):
            cmd[k, i] = _vec(rows[j], ("cmd_vel_ned_m_s",), 3, f"{f}:{j + 1}")
            est[k, i] = _vec(rows[j], ("target_pos_ned_m",), 3, f"{f}:{j + 1}") + offsets[i]
    if dt_s is None:
        dt_s = float(np.median(np.diff(t))) if T > 1 else 0.1
    return RunRecord(t_s=t - t[0], uav_pos_ned_m=pos, uav_vel_ned_m_s=vel, uav_yaw_rad=yaw,
                     target_pos_ned_m=tp, target_vel_ned_m_s=tv, uv_px=uv, dt_s=dt_s, camera=cam,
                     desired_distance_m=desired_distance_m, fov_deg=fov_deg,
                     info={"source": "step_logs", "logs": [str(f) for f in files], **extra, **(info or {})},
                     cmd_vel_ned_m_s=cmd, target_est_pos_ned_m=est)


def from_sim_result(result: Any, info: Mapping[str, Any] | None = None) -> RunRecord:
    """CORE's :class:`swarm_ctl.sim.SimResult` -> :class:`RunRecord`.

    Camera, d_q and Δt come from the result's ``cfg`` (a :class:`~swarm_ctl.config.CoreConfig`); the
    controller's target estimate (``est_pos_ned_m``) is kept as ``target_est_pos_ned_m``.
    """
    cfg = result.cfg
    return RunRecord(
        t_s=result.t_s, uav_pos_ned_m=result.pos_ned_m, uav_vel_ned_m_s=result.vel_ned_m_s,
        uav_yaw_rad=result.yaw_rad, target_pos_ned_m=result.target_pos_ned_m,
        target_vel_ned_m_s=result.target_vel_ned_m_s, uv_px=result.uv_px, dt_s=cfg.control.dt_s,
        camera=cfg.camera.model(), desired_distance_m=cfg.control.desired_distance_m,
        info={"source": "sim", "mode": cfg.control.mode, **(info or {})},
        target_est_pos_ned_m=getattr(result, "est_pos_ned_m", None),
    )


def demo_summary_table(summary: Mapping[str, Any]):
    """The same summary as a :class:`rich.table.Table` (per-vehicle rows, run facts in the caption)."""
    from rich.table import Table

    conv = summary.get("converged_iteration")
    matched = summary.get("speed_matched_iteration")
    dt = summary.get("dt_s", 0.0)
    title = (f"{summary['n_vehicles']} UAVs · {summary['steps']} steps × {dt:g} s · converged "
             + ("never" if conv is None else f"@ {conv} ({conv * dt:.1f} s)")
             + " · speeds matched " + ("never" if matched is None else f"@ {matched}"))
    table = Table(title=title, caption=(
        f"coverage effective {_num(summary.get('coverage_effective_deg'), '.1f')}° / ideal "
        f"{_num(summary.get('coverage_ideal_deg'), '.0f')}° "
        f"(total {_num(summary.get('coverage_total_deg'), '.0f')}°)"
        f" · min separation {_num(summary.get('min_separation_m'), '.1f')} m"))
    for col in ("UAV", "e_x", "e_y", "e_z", "e_a", "speed m/s", "v / v_q"):
        table.add_column(col, justify="right")
    for v in summary.get("vehicles", []):
        table.add_row(str(v["vehicle"]), _num(v["e_x"], ".2e"), _num(v["e_y"], ".2e"), _num(v["e_z"], ".2e"),
                      _num(v["e_a"], ".2e"), _num(v["speed_m_s"], ".2f"), _num(v["speed_ratio"], ".3f"))
    return table


def live_table(latest: Mapping[str, Mapping[str, Any]], fov_deg: float = 80.0):
    """A :class:`rich.table.Table` of the swarm's latest agent step-log lines (``{vehicle: row}``, rows
    as in :mod:`swarm_ctl.agent.steplog`) for a live display (``rich.live.Live``): per UAV the phase,
    e_a, speed, range to its target estimate and whether it detects the target; the caption gives
    the effective coverage of the UAVs that detect it (bearings about the first estimate)."""
    from rich.table import Table

    from swarm_ctl import metrics as M

    table = Table(title="swarm")
    for col in ("UAV", "phase", "e_a", "speed m/s", "range m", "sees"):
        table.add_column(col, justify="right")
    pos, seen, tgt = [], [], None
    for name, r in latest.items():
        p = r.get("pos_ned_m")
        v = r.get("meas_vel_ned_m_s") or r.get("vel_ned_m_s")
        q = r.get("target_pos_ned_m")
        rng = None if p is None or q is None else float(np.linalg.norm(np.subtract(q, p)))
        if q is not None and tgt is None:
            tgt = np.asarray(q, float)
        if p is not None:
            pos.append(np.asarray(p, float))
            seen.append(bool(r.get("detected", r.get("uv_px") is not None)))
        table.add_row(str(name), str(r.get("phase", r.get("mode", "?"))), _num(r.get("e_a"), ".1e"),
                      _num(None if v is None else float(np.linalg.norm(v)), ".1f"), _num(rng, ".0f"),
                      "yes" if r.get("detected", r.get("uv_px") is not None) else "no")
    if tgt is not None and pos:
        b = M.bearings_from_target(np.array(pos), tgt)
        eff = math.degrees(float(M.effective_view_angle_rad(b, math.radians(fov_deg), valid=np.array(seen))))
        table.caption = f"effective coverage {eff:.0f}° of {min(360.0, fov_deg * len(pos)):.0f}°"
    return table
