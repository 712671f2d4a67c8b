"""The judge's pure metrics (issue 10) on hand-made tracks and recordings."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from swarm_ctl.geometry.camera import PinholeCamera
from swarm_ctl.geometry.frames import ned_to_geodetic, quat_wxyz_from_rot, rot_ned_from_body
from swarm_ctl.report.judge import (
    BEHIND,
    CameraMount,
    JudgeError,
    Track,
    centring_error,
    first_time_holding,
    judge_track,
)
from swarm_ctl.report.judge_recording import track_from_recording
from swarm_ctl.report.judge_table import format_table, median_result

CAM = PinholeCamera()
HOME = (47.397742, 8.545594, 488.0)


def ring_track(T: int = 1201, dt: float = 0.1, n: int = 3, omega: float = 0.1) -> Track:
    """n vehicles on the d_q = 100 m slant ring (86.6 m out, 50 m up) around a target on a circle,
    bearings evenly spaced, each heading at the target: a levelled −30° camera centres it exactly."""
    t = np.arange(T) * dt
    tgt = np.stack([30 * np.sin(omega * t), 30 * (1 - np.cos(omega * t)), np.zeros(T)], -1)
    phi = 2 * np.pi * np.arange(n) / n
    rho = 100 * math.cos(math.radians(30))
    off = np.stack([rho * np.cos(phi), rho * np.sin(phi), np.full(n, -50.0)], -1)
    pos = tgt[:, None, :] + off[None]
    yaw = np.broadcast_to(np.arctan2(-off[:, 1], -off[:, 0]), (T, n)).copy()
    z = np.zeros((T, n))
    return Track(t, pos, yaw, z, z.copy(), tgt)


def test_first_time_holding():
    t = np.arange(10) * 1.0
    ok = np.array([1, 0, 1, 1, 1, 0, 1, 1, 1, 1], bool)
    assert first_time_holding(t, ok, 2.0) == 2.0  # samples 2, 3, 4 true
    assert first_time_holding(t, ok, 3.0) == 6.0  # 6..9
    assert first_time_holding(t, ok, 4.0) is None  # the window would run past the data
    assert first_time_holding(t, np.zeros(10, bool), 0.0) is None
    assert first_time_holding(t, np.ones(10, bool), 0.0) == 0.0


def test_a_perfect_ring_scores_zero_and_forms_up_at_once():
    res = judge_track(ring_track(), CAM)
    assert res.centring_median < 1e-9 and res.centring_p95 < 1e-9 and res.centring_worst_p95 < 1e-9
    assert res.range_err_median_m < 1e-9 and res.range_err_p95_m < 1e-9
    assert res.formup_s == 0.0
    assert res.coverage_fraction == 1.0 and res.coverage_min_deg == pytest.approx(240.0)
    assert (res.lap_start_s, res.lap_end_s) == (0.0, pytest.approx(60.0))
    assert "0.000 / 0.000 (0.000)" in format_table(res)


def test_known_offsets_give_known_errors_and_form_up_time():
    tr = ring_track()
    pos = tr.pos_ned_m.copy()
    early = tr.t_s < 5.0
    # vehicle 0: 20 m too far out for the first 5 s (range error > 10 m), then 3 m too far (holds)
    d = pos[:, 0, :2] - tr.target_pos_ned_m[:, :2]
    u = d / np.linalg.norm(d, axis=1, keepdims=True)
    pos[:, 0, :2] += np.where(early[:, None], 20.0, 3.0) * u
    # vehicle 1: heading 0.03 rad off (the target sits off-centre horizontally by f tan 0.03 px)
    yaw = tr.yaw_rad.copy()
    yaw[:, 1] += 0.03
    tr2 = Track(tr.t_s, pos, yaw, tr.pitch_rad, tr.roll_rad, tr.target_pos_ned_m)
    res = judge_track(tr2, CAM, hold_s=2.0)
    assert res.formup_s == pytest.approx(5.0)
    # pooled over 3 vehicles: ranges errors {≈ 2.6, 0, 0} (3 m horizontally at 30° depression ≈ 2.6 m)
    assert res.range_err_median_m < 1e-6
    assert res.range_err_p95_m == pytest.approx(math.hypot(86.6025 + 3, 50) - 100, abs=0.05)
    e_x1 = (
        CAM.fx_px * math.tan(0.03) * math.cos(math.radians(30)) / CAM.cu_px
    )  # yaw about down, camera 30° down
    assert res.centring_worst_p95 == pytest.approx(e_x1, rel=0.01)


def test_mounts_agree_for_a_levelled_camera_and_differ_when_tilted():
    tr = ring_track(T=200)
    fixed = judge_track(tr, CAM, CameraMount("fixed"), lap_s=10)
    body = judge_track(tr, CAM, CameraMount("body"), lap_s=10)  # roll = pitch = 0: the same camera
    assert body.centring_p95 == pytest.approx(fixed.centring_p95, abs=1e-9)
    # a gimbal reporting earth-frame (ψ, −30°), and one reporting body-relative yaw 0 and −30°
    T, n = tr.yaw_rad.shape
    q_earth = quat_wxyz_from_rot(rot_ned_from_body(tr.yaw_rad, np.full((T, n), math.radians(-30))))
    q_body = quat_wxyz_from_rot(rot_ned_from_body(np.zeros((T, n)), np.full((T, n), math.radians(-30))))
    for q, earth in ((q_earth, True), (q_body, False)):
        g = Track(
            tr.t_s,
            tr.pos_ned_m,
            tr.yaw_rad,
            tr.pitch_rad,
            tr.roll_rad,
            tr.target_pos_ned_m,
            gimbal_q_wxyz=q,
            gimbal_earth_yaw=np.full(n, earth),
        )
        assert judge_track(g, CAM, CameraMount("gimbal"), lap_s=10).centring_p95 < 1e-9
    # body mount with the vehicle pitched 5° nose down: the target moves up in the image by ≈ f tan 5°
    tilted = Track(
        tr.t_s, tr.pos_ned_m, tr.yaw_rad, np.full((T, n), math.radians(-5)), tr.roll_rad, tr.target_pos_ned_m
    )
    e_y = judge_track(tilted, CAM, CameraMount("body"), lap_s=10).centring_median
    assert e_y == pytest.approx(CAM.fy_px * math.tan(math.radians(5)) / CAM.cv_px, rel=0.02)
    with pytest.raises(JudgeError, match="GIMBAL_DEVICE_ATTITUDE_STATUS"):
        judge_track(tr, CAM, CameraMount("gimbal"))
    with pytest.raises(JudgeError):
        CameraMount("turret")


def test_a_target_behind_the_camera_counts_as_lost():
    c = centring_error(
        np.array([[320.5, 240.5], [np.nan, np.nan], [400.0, 240.5]]), np.array([True, True, False]), CAM
    )
    assert c.tolist() == [0.0, BEHIND, BEHIND]
    tr = ring_track(T=200)
    away = Track(tr.t_s, tr.pos_ned_m, tr.yaw_rad + math.pi, tr.pitch_rad, tr.roll_rad, tr.target_pos_ned_m)
    res = judge_track(away, CAM, lap_s=10)
    assert res.centring_median == BEHIND and res.formup_s is None and res.in_view_fraction == 0.0


def _write(path, rows):
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))


def test_track_from_recording_goes_through_geodetic_coordinates(tmp_path):
    # target at home, one vehicle 86.6 m north 50 m up, heading south; another system's origin is irrelevant
    rows = [{"event": "recorder", "t_s": 0.0, "time_scale": 2.0}]
    lat, lon, alt = ned_to_geodetic(np.array([86.6025, 0.0, -50.0]), *HOME)
    for k in range(41):
        t = 0.5 + 0.05 * k
        rows.append(
            {
                "t_s": t,
                "sys": 200,
                "msg": "GLOBAL_POSITION_INT",
                "lat": round(HOME[0] * 1e7),
                "lon": round(HOME[1] * 1e7),
                "alt": round(HOME[2] * 1e3),
            }
        )
        rows.append(
            {
                "t_s": t,
                "sys": 1,
                "msg": "GLOBAL_POSITION_INT",
                "lat": round(float(lat) * 1e7),
                "lon": round(float(lon) * 1e7),
                "alt": round(float(alt) * 1e3),
            }
        )
        rows.append({"t_s": t, "sys": 1, "msg": "ATTITUDE", "roll": 0.0, "pitch": 0.0, "yaw": math.pi})
        if k == 0:
            rows.append({"t_s": 0.5, "event": "mission_start"})
    _write(tmp_path / "rec.jsonl", rows)
    tr = track_from_recording(tmp_path / "rec.jsonl")
    assert tr.system_ids == (1,)
    assert tr.t_s[0] == pytest.approx(0.0) and tr.t_s[-1] == pytest.approx(4.0, abs=0.06)  # × time_scale 2
    assert np.allclose(tr.pos_ned_m[:, 0], [86.6025, 0.0, -50.0], atol=0.02)
    res = judge_track(tr, CAM, lap_s=2.0, hold_s=0.5)
    assert res.range_err_p95_m < 0.03 and res.centring_p95 < 1e-3
    assert res.coverage_ideal_deg == 80.0 and res.formup_s == 0.0


def test_recording_errors_name_what_is_missing(tmp_path):
    _write(
        tmp_path / "a.jsonl",
        [{"t_s": 0.1, "sys": 1, "msg": "GLOBAL_POSITION_INT", "lat": 0, "lon": 0, "alt": 0}],
    )
    with pytest.raises(JudgeError, match="system 200"):
        track_from_recording(tmp_path / "a.jsonl")
    (tmp_path / "b.jsonl").write_text("{not json}\n{}\n")
    with pytest.raises(JudgeError, match="b.jsonl:1"):
        track_from_recording(tmp_path / "b.jsonl")


def test_median_over_runs_counts_never_formed_as_worst():
    a = judge_track(ring_track(T=700), CAM)
    tr = ring_track(T=700)
    b = judge_track(
        Track(tr.t_s, tr.pos_ned_m, tr.yaw_rad + math.pi, tr.pitch_rad, tr.roll_rad, tr.target_pos_ned_m), CAM
    )
    m = median_result([a, b, b])
    assert m["formup_s"] is None and m["centring_median"] == BEHIND
    assert median_result([a, a, b])["formup_s"] == 0.0


def test_time_in_formation_and_the_closest_pair_over_the_lap():
    tr = ring_track()
    res = judge_track(tr, CAM)
    assert res.formed_fraction == 1.0
    assert res.min_separation_m == pytest.approx(2 * 86.6025 * math.sin(math.pi / 3), rel=1e-4)
    # vehicle 0 is 15 m out of range for 20 s of the lap, and vehicle 1 dives onto vehicle 2 for one sample
    pos = tr.pos_ned_m.copy()
    out = (tr.t_s >= 20.0) & (tr.t_s < 40.0)
    d = pos[:, 0, :2] - tr.target_pos_ned_m[:, :2]
    pos[out, 0, :2] += 15.0 * d[out] / np.linalg.norm(d[out], axis=1, keepdims=True)
    pos[300, 1] = pos[300, 2] + np.array([0.0, 0.0, 7.0])
    res = judge_track(Track(tr.t_s, pos, tr.yaw_rad, tr.pitch_rad, tr.roll_rad, tr.target_pos_ned_m), CAM,
                      window_start_s=0.0)
    assert res.formed_fraction == pytest.approx(40.0 / 60.0, abs=0.01)
    assert res.min_separation_m == pytest.approx(7.0)
