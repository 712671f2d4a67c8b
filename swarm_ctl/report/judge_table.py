"""The judge's result as the issue's table: Follow-Me, ours and the goal per metric
(:func:`result_rows`, :func:`format_table`), and the per-metric median over runs (:func:`median_result`)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from swarm_ctl.report.judge import FOLLOW_ME, GOAL, JudgeError, JudgeResult


def _f(x, fmt: str) -> str:
    return "—" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, fmt)


def result_rows(res: JudgeResult) -> list[tuple[str, str, str, str]]:
    """The issue's four rows: (metric, Follow-Me, ours, goal)."""
    fm, g = FOLLOW_ME, GOAL
    return [
        (
            "centring max(e_x, e_y), median / p95 (worst UAV p95)",
            f"{fm['centring_median']:.3f} / {fm['centring_p95']:.3f}",
            f"{res.centring_median:.3f} / {res.centring_p95:.3f} ({res.centring_worst_p95:.3f})",
            f"≤ {g['centring_median']:.3f} / ≤ {g['centring_p95']:.3f} (≤ {g['centring_worst_p95']:.3f})",
        ),
        (
            "slant-range error to d_q, median / p95",
            f"{fm['range_err_median_m']:.1f} / {fm['range_err_p95_m']:.1f} m",
            f"{res.range_err_median_m:.2f} / {res.range_err_p95_m:.2f} m",
            f"≤ {g['range_err_median_m']:.1f} / ≤ {g['range_err_p95_m']:.1f} m",
        ),
        (
            "form-up (mission start → centred < 0.05, range ± 10 m, N × 80°)",
            f"≈ {fm['formup_s']:.0f} s",
            f"{_f(res.formup_s, '.1f')} s",
            f"≤ {g['formup_s']:.0f} s",
        ),
        (
            "coverage over the lap (fraction at ≥ 99 % of ideal, min)",
            f"{fm['coverage_deg']:.0f}°",
            f"{res.coverage_fraction:.3f}, min {res.coverage_min_deg:.0f}° of {res.coverage_ideal_deg:.0f}°",
            f"{g['coverage_deg']:.0f}°, held",
        ),
    ]


def format_table(res: JudgeResult | Sequence[JudgeResult], label: str = "ours") -> str:
    """Markdown table of :func:`result_rows`; several results give one column each."""
    results = [res] if isinstance(res, JudgeResult) else list(res)
    head = (
        "| | Follow-Me (GPS truth) | "
        + " | ".join(f"{label} {k + 1}" if len(results) > 1 else label for k in range(len(results)))
        + " | goal |"
    )
    lines = [head, "|---" * (3 + len(results)) + "|"]
    rows = [result_rows(r) for r in results]
    for k in range(4):
        lines.append(
            f"| {rows[0][k][0]} | {rows[0][k][1]} | "
            + " | ".join(r[k][2] for r in rows)
            + f" | {rows[0][k][3]} |"
        )
    return "\n".join(lines)


def median_result(results: Sequence[JudgeResult]) -> dict[str, float | None]:
    """Per-metric median over runs (form-up: None counts as +inf)."""
    if not results:
        raise JudgeError("no results")
    keys = (
        "centring_median",
        "centring_p95",
        "centring_worst_p95",
        "range_err_median_m",
        "range_err_p95_m",
        "coverage_fraction",
        "coverage_min_deg",
        "formed_fraction",
        "min_separation_m",
    )
    out: dict[str, float | None] = {k: float(np.median([getattr(r, k) for r in results])) for k in keys}
    f = np.median([math.inf if r.formup_s is None else r.formup_s for r in results])
    out["formup_s"] = None if not math.isfinite(f) else float(f)
    return out
