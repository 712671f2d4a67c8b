"""Where a follow-benchmark run's centring error comes from: the agents' step logs, per vehicle.

    .venv/bin/python tools/follow_diag.py runs/follow/run0 [runs/follow/run1 ...]

From 40 s after each vehicle's first tracked step (the formation transient left out), with the
agent's own detection (signed ``e_x = (u − c_u)/f``, 2 px noise included):

* ``e_x`` split at 0.2 Hz (zero-phase Butterworth): RMS and |·| p95 of the slow part (heading bias)
  and of the fast part (heading wobble);
* the 0.25–0.9 Hz band RMS of the horizontal setpoint, of the target estimate's velocity (the
  feed-forward) and of the heading — the tilt-oscillation band of docs/RESULTS.md;
* the line-of-sight rotation rate ``ω = (u × (v_q − v))_z / ρ`` with ``v`` the setpoint and with
  the measured velocity (std), the correlation of the slow ``e_x`` with the setpoint's, and the
  median setpoint − measured speed gap.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from scipy.signal import butter, filtfilt

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from swarm_ctl.agent.steplog import read_steps  # noqa: E402
from swarm_ctl.config import CameraConfig  # noqa: E402

SETTLE_S = 40.0
RATE_HZ = 10.0  # the step log's rate (one row per control tick)


def _lowpass(x: np.ndarray, hz: float) -> np.ndarray:
    b, a = butter(2, hz / (RATE_HZ / 2))
    return filtfilt(b, a, x, axis=0)


def _band(x: np.ndarray, lo_hz: float = 0.25, hi_hz: float = 0.9) -> np.ndarray:
    b, a = butter(2, [lo_hz / (RATE_HZ / 2), hi_hz / (RATE_HZ / 2)], btype="band")
    return filtfilt(b, a, x, axis=0)


def _rms(x: np.ndarray) -> np.ndarray:
    return np.sqrt(np.mean(np.square(x), axis=0))


def diagnose(steps: list[dict], cam: CameraConfig) -> dict[str, float]:
    """The numbers above for one vehicle's step-log rows (dicts as written by the agent)."""
    rows = [s for s in steps if s.get("mode") == "track" and s.get("uv_px") and s.get("target_pos_ned_m")]
    if not rows:
        raise ValueError("no tracked steps with a detection and an estimate")
    t0 = rows[0]["t_s"]
    rows = [s for s in rows if s["t_s"] > t0 + SETTLE_S]
    if len(rows) < 60:
        raise ValueError(f"only {len(rows)} tracked steps after the first {SETTLE_S:.0f} s")
    col = lambda k: np.array([s[k] for s in rows], float)  # noqa: E731
    ex = (col("uv_px")[:, 0] - cam.cu_px) / cam.fx_px
    p, q = col("pos_ned_m"), col("target_pos_ned_m")
    v_cmd, v_meas, v_q = col("cmd_vel_ned_m_s"), col("meas_vel_ned_m_s"), col("target_vel_ned_m_s")
    d = (q - p)[:, :2]
    rho = np.linalg.norm(d, axis=1)
    u = d / rho[:, None]

    def los_rate(v: np.ndarray) -> np.ndarray:
        rel = (v_q - v)[:, :2]
        return (u[:, 0] * rel[:, 1] - u[:, 1] * rel[:, 0]) / rho

    slow = _lowpass(ex, 0.2)
    fast = ex - slow
    w_cmd = los_rate(v_cmd)
    w_slow = _lowpass(w_cmd, 0.2)
    corr = float(np.corrcoef(slow, w_slow)[0, 1]) if np.std(w_slow) > 1e-12 else float("nan")
    return {
        "e_x_p95": float(np.percentile(np.abs(ex), 95)),
        "e_x_slow_rms": float(_rms(slow)),
        "e_x_slow_p95": float(np.percentile(np.abs(slow), 95)),
        "e_x_fast_rms": float(_rms(fast)),
        "e_x_fast_p95": float(np.percentile(np.abs(fast), 95)),
        "setpoint_band_m_s": float(np.max(_rms(_band(v_cmd[:, :2])))),
        "estimate_vel_band_m_s": float(np.max(_rms(_band(v_q[:, :2])))),
        "heading_band_rad": float(_rms(_band(np.unwrap(col("yaw_rad"))))),
        "los_rate_setpoint_std": float(np.std(w_cmd)),
        "los_rate_measured_std": float(np.std(los_rate(v_meas))),
        "corr_slow_e_x_los_setpoint": corr,  # NaN when the setpoint's LOS rate is constant
        "setpoint_gap_median_m_s": float(np.median(np.linalg.norm((v_cmd - v_meas)[:, :2], axis=1))),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path, help="bench run directories (with logs/vehicle*.jsonl)")
    args = ap.parse_args(argv)
    cam = CameraConfig()
    for run in args.runs:
        logs = sorted((run / "logs").glob("vehicle*.jsonl"))
        if not logs:
            print(f"{run}: no logs/vehicle*.jsonl", file=sys.stderr)
            return 2
        for path in logs:
            steps = read_steps(path)
            try:
                res = diagnose(steps, cam)
            except ValueError as exc:
                print(f"{run} {path.stem}: {exc}")
                continue
            print(f"{run} {path.stem}: " + ", ".join(f"{k} {v:.3f}" for k, v in res.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
