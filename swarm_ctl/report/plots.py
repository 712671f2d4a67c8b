"""PNG figures reproducing the paper's Figs. 3–8 (matplotlib, Agg canvas — no display needed).

Every function draws on its own :class:`matplotlib.figure.Figure` attached to a
:class:`~matplotlib.backends.backend_agg.FigureCanvasAgg` (no ``pyplot``, no global state), writes
one PNG and returns its path.

Axes follow the paper: its x axis is NED north and its y axis is NED east (TEAM_NOTES "Paper -> NED
mapping"), so the top view plots north horizontally and east vertically; headings are NED yaw
(from north towards east), i.e. the paper's θz, drawn as ``(cos ψ, sin ψ)`` in those axes.

Run figures (one :class:`~swarm_ctl.report.record.RunRecord`):

* (a) :func:`plot_top_view`     — UAV and target trajectories, heading arrows (first 200 iterations)
* (b) :func:`plot_camera_views` — each camera's image-plane track of the target (W×H box, centre)
* (c) :func:`plot_error_area`   — e_a = e_x·e_y per UAV vs iteration (log y)
* (d) :func:`plot_speeds`       — UAV speeds vs the target's speed

Sweep figures (rows of :mod:`swarm_ctl.report.sweep_table`'s aggregated table):

* (e) :func:`plot_sweep_errors`   — e_x, e_y, e_z vs N (mean ± std over seeds)
* (f) :func:`plot_sweep_coverage` — total and effective view angle vs N, with the ideal min(360°, fov·N)
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from swarm_ctl.report.record import RunRecord

#: Floor used to draw exact zeros on a log axis (e_a = 0 when the target sits on the centre line).
LOG_FLOOR = 1e-12
_DPI = 120


def _new_figure(width_in: float, height_in: float) -> Figure:
    fig = Figure(figsize=(width_in, height_in), dpi=_DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Figure, path: str | Path) -> Path:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(p, format="png")
    return p


def _vehicle_colours(n: int) -> list:
    from matplotlib import colormaps

    cmap = colormaps["tab10"]
    return [cmap(i % 10) for i in range(n)]


# --- (a) top view -------------------------------------------------------------------------------
def plot_top_view(record: RunRecord, path: str | Path, max_iterations: int = 200,
                  n_arrows: int = 8) -> Path:
    """Top view (paper Fig. 3): trajectories of the UAVs and the target over the first iterations.

    Horizontal axis: north (paper x), vertical axis: east (paper y), equal scale. Black arrows show
    each UAV's heading ψ (NED yaw) at ``n_arrows`` evenly spaced iterations.
    """
    k = min(int(max_iterations), record.steps)
    pos = record.uav_pos_ned_m[:k]
    tgt = record.target_pos_ned_m[:k]
    yaw = record.uav_yaw_rad[:k]
    fig = _new_figure(6.4, 5.6)
    ax = fig.add_subplot()
    colours = _vehicle_colours(record.n_vehicles)
    span = max(float(np.ptp(np.concatenate([pos[..., :2].reshape(-1, 2), tgt[:, :2]]), axis=0).max()), 1.0)
    arrow_len = 0.06 * span
    idx = np.unique(np.linspace(0, k - 1, max(int(n_arrows), 1)).astype(int))
    for i in range(record.n_vehicles):
        n_m, e_m = pos[:, i, 0], pos[:, i, 1]
        ax.plot(n_m, e_m, color=colours[i], lw=1.4, label=f"UAV {i}")
        ax.plot(n_m[0], e_m[0], "o", color=colours[i], ms=6)
        ax.plot(n_m[-1], e_m[-1], "s", color=colours[i], ms=6)
        ax.quiver(n_m[idx], e_m[idx], arrow_len * np.cos(yaw[idx, i]), arrow_len * np.sin(yaw[idx, i]),
                  angles="xy", scale_units="xy", scale=1.0, color="black", width=0.004, zorder=3)
    ax.plot(tgt[:, 0], tgt[:, 1], "--", color="red", lw=1.6, label="target")
    ax.plot(tgt[0, 0], tgt[0, 1], "o", color="red", ms=6)
    ax.plot(tgt[-1, 0], tgt[-1, 1], "s", color="red", ms=6)
    ax.plot([], [], "ko", ms=5, label="start")
    ax.plot([], [], "ks", ms=5, label=f"iteration {k - 1}")
    ax.plot([], [], marker=r"$\rightarrow$", color="black", ls="none", ms=12, label="heading")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("north (m)  [paper x]")
    ax.set_ylabel("east (m)  [paper y]")
    ax.set_title(f"Top view, {record.n_vehicles} UAVs, first {k} iterations (Δt = {record.dt_s:g} s)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    return _save(fig, path)


# --- (b) camera views ---------------------------------------------------------------------------
def plot_camera_views(record: RunRecord, path: str | Path, max_columns: int = 5) -> Path:
    """Each camera's view of the target track in the image plane (paper Fig. 4).

    One panel per UAV: the target's pixel centre (u, v) over the run (v grows downwards as in the
    image), the W×H image border and the principal point (c_u, c_v). Gaps = target not detected.
    """
    cam = record.camera
    n = record.n_vehicles
    cols = min(n, max(int(max_columns), 1))
    rows = (n + cols - 1) // cols
    fig = _new_figure(3.4 * cols + 0.6, 2.9 * rows + 0.6)
    axes = fig.subplots(rows, cols, squeeze=False)
    colours = _vehicle_colours(n)
    iters = np.arange(record.steps)
    for i in range(rows * cols):
        ax = axes[i // cols][i % cols]
        if i >= n:
            ax.set_visible(False)
            continue
        uv = record.uv_px[:, i, :]
        ax.add_patch(Rectangle((0, 0), cam.width_px, cam.height_px, fill=False, ec="black", lw=1.2))
        ax.plot(uv[:, 0], uv[:, 1], "-", color=colours[i], lw=0.8, alpha=0.6)
        sc = ax.scatter(uv[:, 0], uv[:, 1], c=iters, cmap="viridis", s=6, zorder=3)
        seen = np.flatnonzero(np.isfinite(uv).all(axis=1))
        if seen.size:
            ax.plot(*uv[seen[0]], "o", mfc="none", mec="black", ms=8, label="first detection")
            ax.plot(*uv[seen[-1]], "s", mfc="none", mec="black", ms=8, label="last")
        ax.plot(cam.cu_px, cam.cv_px, "+", color="red", ms=14, mew=2, label="image centre", zorder=4)
        mx, my = 0.15 * cam.width_px, 0.15 * cam.height_px
        ax.set_xlim(-mx, cam.width_px + mx)
        ax.set_ylim(cam.height_px + my, -my)  # v down
        ax.set_aspect("equal")
        ax.set_xlabel("u (px)")
        ax.set_ylabel("v (px)")
        ax.set_title(f"UAV {i} camera ({seen.size}/{record.steps} frames seen)", fontsize=9)
        ax.tick_params(labelsize=7)
        if i == 0:
            handles, labels = ax.get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncols=3, fontsize=8)
    fig.colorbar(sc, ax=axes, shrink=0.8, label="iteration")
    fig.suptitle(f"Camera views of the target ({cam.width_px}×{cam.height_px} px)")
    return _save(fig, path)


# --- (c) error area -----------------------------------------------------------------------------
def plot_error_area(record: RunRecord, e_a, path: str | Path, threshold: float = 1e-3,
                    converged_iteration: int | None = None) -> Path:
    """Error area e_a = e_x·e_y per UAV vs iteration on a log axis (paper Fig. 5).

    ``e_a`` has shape (T, N); NaN (target unseen) leaves gaps; exact zeros are drawn at
    :data:`LOG_FLOOR`. The dashed line is the convergence threshold.
    """
    e = np.asarray(e_a, dtype=float)
    fig = _new_figure(6.4, 4.2)
    ax = fig.add_subplot()
    colours = _vehicle_colours(record.n_vehicles)
    iters = np.arange(e.shape[0])
    for i in range(e.shape[1]):
        ax.semilogy(iters, np.where(np.isfinite(e[:, i]), np.maximum(e[:, i], LOG_FLOOR), np.nan),
                    color=colours[i], lw=1.3, label=f"UAV {i}")
    ax.axhline(threshold, color="gray", ls="--", lw=1, label=f"threshold {threshold:g}")
    if converged_iteration is not None:
        ax.axvline(converged_iteration, color="black", ls=":", lw=1.2,
                   label=f"converged @ {converged_iteration}")
    ax.set_xlabel(f"iteration (Δt = {record.dt_s:g} s)")
    ax.set_ylabel("error area e_a = e_x·e_y")
    if np.any(e[np.isfinite(e)] < LOG_FLOOR):
        ax.text(0.99, 0.01, f"values below {LOG_FLOOR:g} drawn at {LOG_FLOOR:g}", transform=ax.transAxes,
                ha="right", va="bottom", fontsize=7, color="gray")
    ax.set_title("Error area vs iteration")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


# --- (d) speeds ---------------------------------------------------------------------------------
def plot_speeds(record: RunRecord, path: str | Path, max_iterations: int | None = None,
                speed_matched_iteration: int | None = None) -> Path:
    """UAV speeds ‖v_c‖ and the target's speed ‖v_q‖ vs iteration (paper Fig. 6: first 100)."""
    k = record.steps if max_iterations is None else min(int(max_iterations), record.steps)
    iters = np.arange(k)
    fig = _new_figure(6.4, 4.2)
    ax = fig.add_subplot()
    colours = _vehicle_colours(record.n_vehicles)
    for i in range(record.n_vehicles):
        ax.plot(iters, np.linalg.norm(record.uav_vel_ned_m_s[:k, i], axis=-1), color=colours[i], lw=1.3,
                label=f"UAV {i}")
    ax.plot(iters, np.linalg.norm(record.target_vel_ned_m_s[:k], axis=-1), "k--", lw=2.0, label="target")
    if speed_matched_iteration is not None and speed_matched_iteration < k:
        ax.axvline(speed_matched_iteration, color="gray", ls=":", lw=1.2,
                   label=f"within 5% from {speed_matched_iteration}")
    ax.set_xlabel(f"iteration (Δt = {record.dt_s:g} s)")
    ax.set_ylabel("speed (m/s)")
    ax.set_title(f"UAV speeds vs target speed, first {k} iterations")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def plot_run(record: RunRecord, e_a, out_dir: str | Path, converged_iteration: int | None = None,
             threshold: float = 1e-3, speed_matched_iteration: int | None = None) -> dict[str, Path]:
    """All four run figures into ``out_dir``; returns ``{name: path}``."""
    d = Path(out_dir)
    return {
        "top_view": plot_top_view(record, d / "top_view.png"),
        "camera_views": plot_camera_views(record, d / "camera_views.png"),
        "error_area": plot_error_area(record, e_a, d / "error_area.png", threshold, converged_iteration),
        "speeds": plot_speeds(record, d / "speeds.png", max_iterations=min(record.steps, 200),
                              speed_matched_iteration=speed_matched_iteration),
    }


# --- sweep figures ------------------------------------------------------------------------------
def _col(rows: Sequence[Mapping], key: str) -> np.ndarray:
    return np.array([np.nan if r.get(key) is None else float(r[key]) for r in rows], dtype=float)


def plot_sweep_errors(rows: Sequence[Mapping], path: str | Path, title: str = "",
                      log_y: bool | None = None) -> Path:
    """Final normalised errors e_x, e_y, e_z vs number of UAVs (paper Fig. 7).

    ``rows``: one per N with ``n_vehicles`` and ``<e>_mean`` / ``<e>_std`` for e in e_x, e_y, e_z
    (means over vehicles and seeds of the final-step error). ``log_y`` None: a log axis when the
    means span more than two decades (then the error bars are omitted), else linear as in the paper.
    """
    rows = sorted(rows, key=lambda r: r["n_vehicles"])
    n = _col(rows, "n_vehicles")
    means = np.concatenate([_col(rows, f"{k}_mean") for k in ("e_x", "e_y", "e_z")])
    finite = means[np.isfinite(means)]
    if log_y is None:
        log_y = bool(finite.size and finite.min() > 0 and finite.max() / finite.min() > 100.0)
    fig = _new_figure(6.4, 4.2)
    ax = fig.add_subplot()
    for key, marker in (("e_x", "o"), ("e_y", "s"), ("e_z", "^")):
        m = _col(rows, f"{key}_mean")
        if log_y:
            ax.semilogy(n, np.where(m > 0, m, np.nan), marker=marker, lw=1.4, label=key)
        else:
            ax.errorbar(n, m, yerr=np.nan_to_num(_col(rows, f"{key}_std")), marker=marker, capsize=3, lw=1.4,
                        label=key)
    ax.set_xlabel("number of UAVs N")
    ax.set_ylabel("normalised error (final step, mean over UAVs and seeds)" if log_y
                  else "normalised error (final step, mean ± std)")
    ax.set_xticks(n)
    ax.set_title(title or "Normalised errors vs number of UAVs")
    ax.grid(True, alpha=0.3)
    ax.legend()
    return _save(fig, path)


def plot_sweep_coverage(rows: Sequence[Mapping], path: str | Path, fov_deg: float = 80.0,
                        title: str = "") -> Path:
    """Total and effective (non-overlapping) view angle vs N, normalised by 360° (paper Fig. 8).

    ``rows``: one per N with ``n_vehicles``, ``coverage_total_deg_mean`` and
    ``coverage_effective_deg_mean`` (``_std`` optional). Also drawn: the ideal effective coverage
    min(360°, fov·N). The right axis gives degrees.
    """
    rows = sorted(rows, key=lambda r: r["n_vehicles"])
    n = _col(rows, "n_vehicles")
    fig = _new_figure(6.4, 4.4)
    ax = fig.add_subplot()
    total = _col(rows, "coverage_total_deg_mean") / 360.0
    eff = _col(rows, "coverage_effective_deg_mean") / 360.0
    has_std = "coverage_effective_deg_std" in rows[0]
    eff_std = np.nan_to_num(_col(rows, "coverage_effective_deg_std") / 360.0) if has_std else None
    ax.plot(n, total, "o-", lw=1.4, label="total view angle (Σ cameras)")
    ax.errorbar(n, eff, yerr=eff_std, fmt="s-", capsize=3, lw=1.4, label="effective (non-overlapping)")
    ax.plot(n, np.minimum(360.0, fov_deg * n) / 360.0, "k--", lw=1.4, zorder=5,
            label=f"ideal min(360°, {fov_deg:g}°·N)")
    ax.axhline(1.0, color="gray", lw=0.8, ls=":")
    ax.set_xlabel("number of UAVs N")
    ax.set_ylabel("view angle / 360°")
    ax.set_xticks(n)
    sec = ax.secondary_yaxis("right", functions=(lambda x: x * 360.0, lambda d: d / 360.0))
    sec.set_ylabel("view angle (deg)")
    ax.set_title(title or "Total vs effective view angle")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)
