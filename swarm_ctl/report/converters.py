"""Converters into a :class:`~swarm_ctl.report.record.RunRecord`: from the pure simulation
(:func:`from_sim_result`) and from the emulated demo (:func:`from_step_logs`: agent JSON-lines step
logs plus, optionally, the emulator's ground truth), with the true projections the latter needs
(:func:`project_target`, :func:`project_target_box`)."""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from swarm_ctl.geometry.camera import PinholeCamera
from swarm_ctl.report.jsonl import read_jsonl
from swarm_ctl.report.record import RunRecord, RunRecordError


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
    """Target heading (T,) as the emulator keeps it (:meth:`sim_bridge.world.target.Target.update`):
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
    (:func:`swarm_ctl.geometry.box.project_box`: a ``length × width × height`` box on the ground point,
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
