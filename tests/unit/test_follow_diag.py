"""tools/follow_diag.py: the split of a step log's e_x into its slow and fast parts, the LOS rates."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import pytest

from swarm_ctl.config import CameraConfig

_SPEC = importlib.util.spec_from_file_location(
    "follow_diag", Path(__file__).resolve().parents[2] / "tools" / "follow_diag.py")
follow_diag = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(follow_diag)


def _log(n: int = 1200, slow_amp: float = 0.02, fast_amp: float = 0.01, lag_m_s: float = 2.0):
    """10 Hz track rows: 86.6 m south of a target moving east at 5 m/s, the setpoint 5 m/s east, the
    vehicle flying ``5 − lag`` m/s; e_x = a slow 0.05 Hz plus a fast 0.5 Hz sine."""
    cam = CameraConfig()
    rows = []
    for k in range(n):
        t = 0.1 * k
        ex = slow_amp * math.sin(2 * math.pi * 0.05 * t) + fast_amp * math.sin(2 * math.pi * 0.5 * t)
        rows.append({"t_s": t, "mode": "track", "uv_px": [cam.cu_px + cam.fx_px * ex, cam.cv_px],
                     "pos_ned_m": [-86.6, 5.0 * t, -50.0], "target_pos_ned_m": [0.0, 5.0 * t, 0.0],
                     "cmd_vel_ned_m_s": [0.0, 5.0, 0.0], "meas_vel_ned_m_s": [0.0, 5.0 - lag_m_s, 0.0],
                     "target_vel_ned_m_s": [0.0, 5.0, 0.0], "yaw_rad": 0.0})
    return rows, cam


def test_diagnose_splits_the_slow_and_fast_heading_error_and_the_los_rates():
    rows, cam = _log()
    d = follow_diag.diagnose(rows, cam)
    assert d["e_x_slow_rms"] == pytest.approx(0.02 / math.sqrt(2), rel=0.1)
    assert d["e_x_fast_rms"] == pytest.approx(0.01 / math.sqrt(2), rel=0.1)
    # the setpoint flies with the target (no LOS rotation), the vehicle 2 m/s behind: constant rates
    assert d["los_rate_setpoint_std"] < 1e-9 and d["los_rate_measured_std"] < 1e-9
    assert d["setpoint_gap_median_m_s"] == pytest.approx(2.0)
    assert d["setpoint_band_m_s"] < 1e-6


def test_diagnose_refuses_a_log_without_enough_tracked_steps():
    rows, cam = _log(n=420)  # 42 s: 2 s after the settle time
    with pytest.raises(ValueError, match="tracked steps"):
        follow_diag.diagnose(rows, cam)
    with pytest.raises(ValueError, match="no tracked steps"):
        follow_diag.diagnose([dict(r, mode="search") for r in rows], cam)


def test_diagnose_has_no_correlation_for_a_constant_los_rate():
    rows, cam = _log()
    assert math.isnan(follow_diag.diagnose(rows, cam)["corr_slow_e_x_los_setpoint"])
