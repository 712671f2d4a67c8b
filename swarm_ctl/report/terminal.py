"""A run's summary for the terminal: plain text (:func:`demo_summary_text`, what ``swarm-ctl demo``
prints), a :mod:`rich` table (:func:`demo_summary_table`) and the live table of the agents' latest
step-log lines (:func:`live_table`)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from swarm_ctl.report.results_dir import RunPaths
from swarm_ctl.report.summary import SPEED_MATCH_TOLERANCE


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
