"""A sweep's rows aggregated and written: :func:`aggregate` reduces them to one line per
(motion, start, N) with mean ± std over seeds; :func:`write_sweep` writes ``runs.csv``,
``table.csv``, ``table.md`` and, per motion, the paper's Figs. 7–8
(:func:`~swarm_ctl.report.plots.plot_sweep_errors`, :func:`~swarm_ctl.report.plots.plot_sweep_coverage`).
"""

from __future__ import annotations

import csv
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, is_dataclass
from pathlib import Path
from typing import Any

import numpy as np

from swarm_ctl.report.sweep import Runner, RunSpec

_AGG_KEYS = ("e_x", "e_y", "e_z", "e_a_max", "e_a_median_second_half", "seen_fraction", "speed_ratio_mean",
             "coverage_total_deg", "coverage_effective_deg", "angular_evenness", "min_separation_m",
             "converged_iteration", "speed_matched_iteration", "coverage_reached_iteration")


def aggregate(rows: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """One row per (motion, start, N): ``<key>_mean`` / ``<key>_std`` over successful seeds, plus
    ``runs``, ``failed``, ``converged_fraction`` / ``speed_matched_fraction`` /
    ``coverage_reached_fraction`` (share of seeds where it happened), ``<iteration>_max``,
    ``min_separation_m_min`` (worst seed), ``coverage_ratio_min`` (min over seeds of
    effective / ideal) and ``full_360_fraction`` (effective ≥ 359.5°)."""
    groups: dict[tuple, list[Mapping[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["motion"], r["start"], r["n_vehicles"]), []).append(r)
    out = []
    for (motion, start, n), rs in sorted(groups.items()):
        ok = [r for r in rs if not r.get("error")]
        agg: dict[str, Any] = {"motion": motion, "start": start, "n_vehicles": n, "runs": len(rs),
                               "failed": len(rs) - len(ok)}
        for key in _AGG_KEYS:
            vals = np.array([np.nan if r.get(key) is None else r[key] for r in ok], dtype=float)
            vals = vals[np.isfinite(vals)]
            agg[f"{key}_mean"] = float(vals.mean()) if vals.size else None
            agg[f"{key}_std"] = float(vals.std()) if vals.size else None
            if key.endswith("_iteration"):
                agg[f"{key}_max"] = float(vals.max()) if vals.size else None
            if key == "min_separation_m":
                agg[f"{key}_min"] = float(vals.min()) if vals.size else None
        for key in ("converged_iteration", "speed_matched_iteration", "coverage_reached_iteration"):
            frac = sum(r.get(key) is not None for r in ok) / len(ok) if ok else None
            agg[key.replace("_iteration", "_fraction")] = frac
        ratios = [r["coverage_effective_deg"] / r["coverage_ideal_deg"] for r in ok
                  if r.get("coverage_effective_deg") is not None and r.get("coverage_ideal_deg")]
        agg["coverage_ratio_min"] = min(ratios) if ratios else None
        agg["full_360_fraction"] = (sum((r.get("coverage_effective_deg") or 0.0) >= 359.5 for r in ok)
                                    / len(ok)) if ok else None
        out.append(agg)
    return out


def _cell(v: Any, fmt: str = ".3g") -> str:
    if v is None:
        return "—"
    if isinstance(v, float):
        return format(v, fmt)
    return str(v)


def markdown_table(agg_rows: Sequence[Mapping[str, Any]]) -> str:
    """The aggregated table as GitHub markdown (means ± std over seeds; "a / b" = mean / max over
    the seeds where it happened; "—" = never)."""
    head = ("motion", "start", "N", "runs", "converged", "conv. iter", "speed-match iter", "e_x", "e_y",
            "e_z", "median e_a (2nd half)", "v/v_q", "total °", "effective °", "eff/ideal (min)",
            "≥99% ideal from iter", "360° frac", "evenness", "min sep m (worst)")
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]

    def pm(r: Mapping[str, Any], k: str, fmt: str) -> str:
        m, s = r.get(f"{k}_mean"), r.get(f"{k}_std")
        return "—" if m is None else f"{m:{fmt}} ± {s:{fmt}}"

    def it(r: Mapping[str, Any], k: str) -> str:
        m = r.get(f"{k}_mean")
        return "—" if m is None else f"{m:.0f} / {r[f'{k}_max']:.0f}"

    for r in agg_rows:
        lines.append("| " + " | ".join([
            str(r["motion"]), str(r["start"]), str(r["n_vehicles"]),
            f"{r['runs']}" + (f" ({r['failed']} failed)" if r["failed"] else ""),
            _cell(r.get("converged_fraction"), ".0%"), it(r, "converged_iteration"),
            it(r, "speed_matched_iteration"), pm(r, "e_x", ".1e"), pm(r, "e_y", ".1e"), pm(r, "e_z", ".1e"),
            _cell(r.get("e_a_median_second_half_mean"), ".1e"), pm(r, "speed_ratio_mean", ".3f"),
            _cell(r.get("coverage_total_deg_mean"), ".0f"),
            pm(r, "coverage_effective_deg", ".1f"), _cell(r.get("coverage_ratio_min"), ".3f"),
            it(r, "coverage_reached_iteration"), _cell(r.get("full_360_fraction"), ".0%"),
            pm(r, "angular_evenness", ".2f"), _cell(r.get("min_separation_m_min"), ".1f"),
        ]) + " |")
    return "\n".join(lines) + "\n"


def _write_csv(rows: Sequence[Mapping[str, Any]], path: Path) -> Path:
    keys: list[str] = []
    for r in rows:
        keys += [k for k in r if k not in keys and k != "traceback"]
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in keys})
    return path


@dataclass(frozen=True)
class SweepPaths:
    """Files written by :func:`write_sweep`."""

    out_dir: Path
    runs_csv: Path
    table_csv: Path
    table_md: Path
    figures: Mapping[str, Path]


def write_sweep(rows: Sequence[Mapping[str, Any]], out_dir: str | Path, fov_deg: float = 80.0,
                plots: bool = True, specs: Sequence[RunSpec] | None = None,
                runner: Runner | None = None) -> SweepPaths:
    """Write the per-run rows, the aggregated table (CSV + markdown) and Figs. 7–8 per motion/start."""
    d = Path(out_dir)
    d.mkdir(parents=True, exist_ok=True)
    agg = aggregate(rows)
    runs_csv = _write_csv(rows, d / "runs.csv")
    table_csv = _write_csv(agg, d / "table.csv")
    table_md = d / "table.md"
    table_md.write_text(markdown_table(agg))
    import json

    if specs is not None:
        (d / "specs.json").write_text(json.dumps([asdict(s) for s in specs], indent=1) + "\n")
    if runner is not None:
        desc = asdict(runner) if is_dataclass(runner) else {"repr": repr(runner)}
        cls = f"{type(runner).__module__}.{type(runner).__name__}"
        (d / "runner.json").write_text(json.dumps({"class": cls, **desc}, indent=1, default=str) + "\n")
    figs: dict[str, Path] = {}
    if plots:
        from swarm_ctl.report.plots import plot_sweep_coverage, plot_sweep_errors

        for motion, start in sorted({(r["motion"], r["start"]) for r in agg}):
            sel = [r for r in agg if r["motion"] == motion and r["start"] == start
                   and r.get("e_x_mean") is not None]
            if not sel:
                continue
            tag = f"{motion}_{start}"
            title = f"target motion '{motion}', {start} starts"
            figs[f"errors_{tag}"] = plot_sweep_errors(sel, d / f"errors_vs_n_{tag}.png", title=title)
            figs[f"coverage_{tag}"] = plot_sweep_coverage(sel, d / f"coverage_vs_n_{tag}.png",
                                                          fov_deg=fov_deg, title=title)
    return SweepPaths(d, runs_csv, table_csv, table_md, figs)
