"""The judge's input: a recording (:mod:`swarm_ctl.report.recorder`) of each vehicle's
GLOBAL_POSITION_INT / ATTITUDE / GIMBAL_DEVICE_ATTITUDE_STATUS and the target system's
GLOBAL_POSITION_INT resampled into a :class:`~swarm_ctl.report.judge.Track` (NED about the target's
first fix, through geodetic coordinates), and :func:`judge_recording` = that plus
:func:`~swarm_ctl.report.judge.judge_track`."""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from swarm_ctl.geometry.camera import PinholeCamera
from swarm_ctl.geometry.frames import geodetic_to_ned
from swarm_ctl.report.jsonl import read_jsonl
from swarm_ctl.report.judge import CameraMount, JudgeError, JudgeResult, Track, judge_track

#: GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME (MAVLink common)
_GIMBAL_YAW_IN_EARTH_FRAME = 64
_MAV_MODE_FLAG_SAFETY_ARMED = 128
#: the judge's default camera model
_DEFAULT_MOUNT = CameraMount()


def read_recording(path: Path) -> list[dict[str, Any]]:
    """The recorder's JSON lines (a truncated last line of a killed recorder is dropped)."""
    return read_jsonl(path, JudgeError, truncated_tail_ok=True)


def _interp(t_grid: np.ndarray, t: np.ndarray, v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, float).reshape(len(t), -1)
    out = np.stack([np.interp(t_grid, t, v[:, k]) for k in range(v.shape[1])], axis=-1)
    return out


def _series(rows: Sequence[Mapping[str, Any]], sysid: int, msg: str) -> list[Mapping[str, Any]]:
    return [r for r in rows if r.get("sys") == sysid and r.get("msg") == msg]


def mission_start_s(rows: Sequence[Mapping[str, Any]], vehicle_ids: Iterable[int]) -> float:
    """The recording's ``mission_start`` mark, else the first armed HEARTBEAT of any vehicle."""
    marks = [r["t_s"] for r in rows if r.get("event") == "mission_start"]
    if marks:
        return float(marks[0])
    ids = set(vehicle_ids)
    armed = [
        r["t_s"]
        for r in rows
        if r.get("msg") == "HEARTBEAT"
        and r.get("sys") in ids
        and int(r.get("base_mode", 0)) & _MAV_MODE_FLAG_SAFETY_ARMED
    ]
    if not armed:
        raise JudgeError("no mission_start mark and no armed vehicle in the recording")
    return float(min(armed))


def track_from_recording(
    path: str | Path,
    vehicle_ids: Sequence[int] | None = None,
    target_sysid: int = 200,
    dt_s: float = 0.05,
    time_scale: float = 1.0,
) -> Track:
    """Resample a recorder file onto a uniform grid (``dt_s``), NED about the target's first fix.

    ``time_scale``: simulated seconds per recorded second (the emulator's ``--speed``); the recording's
    ``time_scale`` field, when present, wins. Vehicles default to every system with GLOBAL_POSITION_INT
    other than the target, in id order.
    """
    path = Path(path)
    rows = read_recording(path)
    for r in rows:
        if r.get("event") == "recorder" and "time_scale" in r:
            time_scale = float(r["time_scale"])
    gpos_ids = sorted({int(r["sys"]) for r in rows if r.get("msg") == "GLOBAL_POSITION_INT"})
    if target_sysid not in gpos_ids:
        raise JudgeError(f"{path}: no GLOBAL_POSITION_INT from the target (system {target_sysid})")
    ids = list(vehicle_ids) if vehicle_ids is not None else [s for s in gpos_ids if s != target_sysid]
    if not ids:
        raise JudgeError(f"{path}: no vehicle telemetry (GLOBAL_POSITION_INT) in the recording")
    t0 = mission_start_s(rows, ids)
    tgt = _series(rows, target_sysid, "GLOBAL_POSITION_INT")
    home = (tgt[0]["lat"] / 1e7, tgt[0]["lon"] / 1e7, tgt[0]["alt"] / 1e3)

    def geo(series) -> tuple[np.ndarray, np.ndarray]:
        t = np.array([r["t_s"] for r in series], float)
        lla = np.array([[r["lat"] / 1e7, r["lon"] / 1e7, r["alt"] / 1e3] for r in series])
        return (t - t0) * time_scale, geodetic_to_ned(lla[:, 0], lla[:, 1], lla[:, 2], *home)

    tt, tp = geo(tgt)
    series = {}
    for s in ids:
        g, a = _series(rows, s, "GLOBAL_POSITION_INT"), _series(rows, s, "ATTITUDE")
        if len(g) < 2 or len(a) < 2:
            raise JudgeError(
                f"{path}: vehicle {s} has {len(g)} GLOBAL_POSITION_INT and {len(a)} ATTITUDE messages"
            )
        series[s] = (geo(g), a, _series(rows, s, "GIMBAL_DEVICE_ATTITUDE_STATUS"))
    lo = max(
        [tt[0]]
        + [series[s][0][0][0] for s in ids]
        + [(series[s][1][0]["t_s"] - t0) * time_scale for s in ids]
    )
    hi = min(
        [tt[-1]]
        + [series[s][0][0][-1] for s in ids]
        + [(series[s][1][-1]["t_s"] - t0) * time_scale for s in ids]
    )
    if hi - lo < 2 * dt_s:
        raise JudgeError(
            f"{path}: the vehicles' and the target's telemetry overlap for only {max(hi - lo, 0):.2f} s"
        )
    grid = np.arange(math.ceil(lo / dt_s) * dt_s, hi, dt_s)
    pos, yaw, pitch, roll, gq, earth = [], [], [], [], [], []
    for s in ids:
        (gt, gp), att, gim = series[s]
        pos.append(_interp(grid, gt, gp))
        at = (np.array([r["t_s"] for r in att]) - t0) * time_scale
        eul = np.array([[r["yaw"], r["pitch"], r["roll"]] for r in att], float)
        eul = np.unwrap(eul, axis=0)
        e = _interp(grid, at, eul)
        yaw.append(e[:, 0])
        pitch.append(e[:, 1])
        roll.append(e[:, 2])
        q = np.full((grid.size, 4), np.nan)
        if len(gim) >= 1:
            gt_ = (np.array([r["t_s"] for r in gim]) - t0) * time_scale
            qs = np.array([r["q"] for r in gim], float)
            # nearest-earlier sample (a quaternion is not linearly interpolated); NaN before the first
            k = np.searchsorted(gt_, grid, side="right") - 1
            q = np.where((k >= 0)[:, None], qs[np.clip(k, 0, None)], np.nan)
        gq.append(q)
        earth.append(bool(gim) and bool(int(gim[-1].get("flags", 0)) & _GIMBAL_YAW_IN_EARTH_FRAME))
    return Track(
        t_s=grid,
        pos_ned_m=np.stack(pos, 1),
        yaw_rad=np.stack(yaw, 1),
        pitch_rad=np.stack(pitch, 1),
        roll_rad=np.stack(roll, 1),
        target_pos_ned_m=_interp(grid, tt, tp),
        gimbal_q_wxyz=np.stack(gq, 1),
        gimbal_earth_yaw=np.array(earth, bool),
        system_ids=tuple(ids),
    )


def judge_recording(
    path: str | Path,
    camera: PinholeCamera | None = None,
    mount: CameraMount = _DEFAULT_MOUNT,
    vehicle_ids: Sequence[int] | None = None,
    target_sysid: int = 200,
    time_scale: float = 1.0,
    **kwargs,
) -> JudgeResult:
    """:func:`track_from_recording` then :func:`judge_track` (kwargs: d_q, lap_s, hold_s, window_start_s…)."""
    track = track_from_recording(path, vehicle_ids, target_sysid, time_scale=time_scale)
    res = judge_track(track, camera or PinholeCamera(), mount, **kwargs)
    res.info["system_ids"] = list(track.system_ids)
    res.info["recording"] = str(path)
    return res
