"""The ``runs/<UTC stamp>/`` results directory of one run: ``metrics.csv`` (one row per step ×
vehicle), ``summary.json`` and the PNG figures of :mod:`swarm_ctl.report.plots` (:func:`write_run`)."""

from __future__ import annotations

import csv
import json
import logging
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from swarm_ctl.report.record import RunRecord
from swarm_ctl.report.summary import RunMetrics, compute_metrics, summarize

log = logging.getLogger(__name__)

CSV_COLUMNS = (
    "iteration", "t_s", "vehicle",
    "pos_n_m", "pos_e_m", "pos_d_m",
    "vel_n_m_s", "vel_e_m_s", "vel_d_m_s", "speed_m_s", "yaw_rad",
    "target_pos_n_m", "target_pos_e_m", "target_pos_d_m",
    "target_vel_n_m_s", "target_vel_e_m_s", "target_vel_d_m_s", "target_speed_m_s",
    "u_px", "v_px", "e_x", "e_y", "e_z", "e_a",
)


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
