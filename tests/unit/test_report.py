"""swarm_ctl.report: run records, results directory, figures, sweeps (real sim, real process pool)."""

from __future__ import annotations

import csv
import json
import math
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pytest

from swarm_ctl.geometry.camera import PinholeCamera
from swarm_ctl.report import plots
from swarm_ctl.report.converters import from_sim_result, from_step_logs, project_target
from swarm_ctl.report.record import RunRecord, RunRecordError
from swarm_ctl.report.results_dir import CSV_COLUMNS, new_run_dir, write_run
from swarm_ctl.report.summary import compute_metrics, first_iteration_holding, summarize
from swarm_ctl.report.sweep import Runner, RunSpec, SimRunner, grid, run_one, run_sweep
from swarm_ctl.report.sweep_cli import load_runner, parse_int_list, parse_options
from swarm_ctl.report.sweep_table import aggregate, markdown_table, write_sweep
from swarm_ctl.report.terminal import demo_summary_table, demo_summary_text, live_table
from swarm_ctl.report.truth import TruthLogger

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
CAM = PinholeCamera()


def _strict_json(path: Path):
    def bad(const):
        raise AssertionError(f"non-strict JSON constant {const}")

    return json.loads(path.read_text(), parse_constant=bad)


def synthetic_record(T: int = 40, N: int = 3, dt: float = 0.1, centred_from: int | None = 20,
                     unseen_until: int = 3) -> RunRecord:
    """Target moving at (2, 1, 0) m/s; UAVs evenly spaced on a 87 m circle around it, 50 m up.

    Pixels: offset (100, 80) px from the centre (e_a = 100/320.5 · 80/240.5 ≈ 0.10) until
    ``centred_from``, exactly centred afterwards; NaN (unseen) before ``unseen_until``.
    """
    t = np.arange(T) * dt
    vq = np.array([2.0, 1.0, 0.0])
    tgt = t[:, None] * vq
    ang = 2 * np.pi * np.arange(N) / N
    pos = np.zeros((T, N, 3))
    pos[..., 0] = tgt[:, None, 0] + 87.0 * np.cos(ang)
    pos[..., 1] = tgt[:, None, 1] + 87.0 * np.sin(ang)
    pos[..., 2] = -50.0
    vel = np.broadcast_to(vq, (T, N, 3)).copy()
    yaw = np.broadcast_to(ang - np.pi, (T, N)).copy()
    uv = np.empty((T, N, 2))
    uv[...] = [CAM.cu_px + 100.0, CAM.cv_px + 80.0]
    if centred_from is not None:
        uv[centred_from:] = [CAM.cu_px, CAM.cv_px]
    uv[:unseen_until] = np.nan
    return RunRecord(t, pos, vel, yaw, tgt, np.broadcast_to(vq, (T, 3)), uv, dt, camera=CAM,
                     info={"source": "synthetic"})


# --- record and metrics --------------------------------------------------------------------------
def test_record_rejects_bad_shapes_and_values():
    rec = synthetic_record(T=5, N=2)
    with pytest.raises(RunRecordError, match="uav_vel_ned_m_s"):
        RunRecord(rec.t_s, rec.uav_pos_ned_m, rec.uav_vel_ned_m_s[:, :1], rec.uav_yaw_rad,
                  rec.target_pos_ned_m, rec.target_vel_ned_m_s, rec.uv_px, rec.dt_s)
    bad = rec.uav_pos_ned_m.copy()
    bad[2, 1, 0] = np.nan
    with pytest.raises(RunRecordError, match="uav_pos_ned_m must be finite"):
        RunRecord(rec.t_s, bad, rec.uav_vel_ned_m_s, rec.uav_yaw_rad, rec.target_pos_ned_m,
                  rec.target_vel_ned_m_s, rec.uv_px, rec.dt_s)
    with pytest.raises(RunRecordError, match="t_s must be strictly increasing"):
        RunRecord(rec.t_s[::-1], rec.uav_pos_ned_m, rec.uav_vel_ned_m_s, rec.uav_yaw_rad,
                  rec.target_pos_ned_m, rec.target_vel_ned_m_s, rec.uv_px, rec.dt_s)
    with pytest.raises(RunRecordError, match="dt_s"):
        RunRecord(rec.t_s, rec.uav_pos_ned_m, rec.uav_vel_ned_m_s, rec.uav_yaw_rad, rec.target_pos_ned_m,
                  rec.target_vel_ned_m_s, rec.uv_px, -0.1)


def test_metrics_on_hand_made_record():
    rec = synthetic_record(T=40, N=3, centred_from=20, unseen_until=3)
    m = compute_metrics(rec)
    assert np.all(np.isnan(m.e_a[:3]))
    assert m.e_x[5, 0] == pytest.approx(100.0 / CAM.cu_px)
    assert m.e_y[5, 0] == pytest.approx(80.0 / CAM.cv_px)
    assert m.e_a[5, 0] == pytest.approx(100.0 / CAM.cu_px * 80.0 / CAM.cv_px)
    assert np.all(m.e_a[20:] == 0.0)
    assert m.converged_iteration == 20
    # range 87 m horizontally, 50 m up: e_z = |√(87² + 50²) − 100| / 100
    assert m.e_z[0, 0] == pytest.approx(abs(math.hypot(87.0, 50.0) - 100.0) / 100.0)
    # 3 cameras 120° apart with 80° each: no overlap -> 240°; unseen cameras count for nothing
    assert m.coverage_effective_deg[-1] == pytest.approx(240.0, abs=1e-6)
    assert m.coverage_total_deg[-1] == pytest.approx(240.0, abs=1e-6)
    assert m.coverage_total_deg[0] == 0.0
    assert m.min_separation_m[0] == pytest.approx(87.0 * math.sqrt(3.0))
    assert np.allclose(m.speed_ratio, 1.0) and m.speed_matched_iteration == 0


def test_first_iteration_holding():
    assert first_iteration_holding(np.array([False, True, False, True, True])) == 3
    assert first_iteration_holding(np.array([True, True])) == 0
    assert first_iteration_holding(np.array([True, False])) is None


def test_never_converged_is_null_in_summary(tmp_path):
    rec = synthetic_record(T=15, N=2, centred_from=None)
    paths, summary = write_run(rec, run_dir=tmp_path / "run", plots=False)
    data = _strict_json(paths.summary_json)
    assert data["converged_iteration"] is None and summary["converged_iteration"] is None
    assert "never" in demo_summary_text(data)


# --- results directory ---------------------------------------------------------------------------
def test_write_run_directory_contents(tmp_path):
    rec = synthetic_record(T=30, N=3)
    fixed = datetime(2026, 12, 14, 20, 0, 0, tzinfo=UTC)
    paths, summary = write_run(rec, out_dir=tmp_path, now=lambda: fixed)
    assert paths.run_dir == tmp_path / "20261214T200000Z"
    assert new_run_dir(tmp_path, now=lambda: fixed).name == "20261214T200000Z-1"  # never overwrites

    with paths.metrics_csv.open() as fh:
        rows = list(csv.DictReader(fh))
    assert tuple(rows[0].keys()) == CSV_COLUMNS
    assert len(rows) == 30 * 3
    assert rows[0]["e_a"] == "" and rows[0]["u_px"] == ""  # unseen at iteration 0
    last = rows[-1]
    assert (int(last["iteration"]), int(last["vehicle"])) == (29, 2)
    assert float(last["target_speed_m_s"]) == pytest.approx(math.sqrt(5.0))
    assert float(last["e_a"]) == 0.0

    data = _strict_json(paths.summary_json)
    for key in ("n_vehicles", "dt_s", "steps", "converged_iteration", "vehicles", "coverage_total_deg",
                "coverage_effective_deg", "min_separation_m"):
        assert key in data
    assert (data["n_vehicles"], data["steps"], data["dt_s"]) == (3, 30, 0.1)
    assert data["converged_iteration"] == 20
    assert len(data["vehicles"]) == 3
    for v in data["vehicles"]:
        assert set(v) >= {"e_x", "e_y", "e_z", "e_a", "speed_ratio"}
        assert v["speed_ratio"] == pytest.approx(1.0)
    assert data == summary

    assert set(paths.plots) == {"top_view", "camera_views", "error_area", "speeds"}
    for p in paths.plots.values():
        assert p.parent == paths.run_dir and p.read_bytes()[:8] == PNG_MAGIC and p.stat().st_size > 5000
    assert data["e_a_median_second_half"] == 0.0
    text = demo_summary_text(summary, paths)
    assert "iteration 20" in text and str(paths.run_dir) in text
    from rich.console import Console

    console = Console(width=100, record=True)
    console.print(demo_summary_table(summary))
    assert "converged @ 20" in console.export_text()


def test_live_table_from_agent_rows():
    from rich.console import Console

    rows = {"uav1": {"phase": "tracking", "e_a": 1e-4, "pos_ned_m": [100, 0, -50],
                     "meas_vel_ned_m_s": [3, 4, 0], "target_pos_ned_m": [0, 0, 0], "detected": True},
            "uav2": {"phase": "tracking", "e_a": None, "pos_ned_m": [-100, 0, -50],
                     "meas_vel_ned_m_s": [0, 0, 0], "target_pos_ned_m": [0, 0, 0], "detected": False}}
    console = Console(width=100, record=True)
    console.print(live_table(rows))
    text = console.export_text()
    assert "uav1" in text and "5.0" in text and "112" in text
    assert "effective coverage 80° of 160°" in text  # only the UAV that sees the target counts


def test_sweep_figures_are_png(tmp_path):
    rows = [{"n_vehicles": n, "e_x_mean": 0.01, "e_x_std": 0.0, "e_y_mean": 0.02 / n, "e_y_std": 0.001,
             "e_z_mean": 0.1 * n, "e_z_std": 0.01, "coverage_total_deg_mean": 80.0 * n,
             "coverage_effective_deg_mean": min(360.0, 75.0 * n), "coverage_effective_deg_std": 2.0}
            for n in range(1, 8)]
    for p in (plots.plot_sweep_errors(rows, tmp_path / "e.png"),
              plots.plot_sweep_errors(rows, tmp_path / "e_lin.png", log_y=False),
              plots.plot_sweep_coverage(rows, tmp_path / "c.png")):
        assert p.read_bytes()[:8] == PNG_MAGIC and p.stat().st_size > 5000


# --- converters ----------------------------------------------------------------------------------
def test_from_sim_result_keeps_the_arrays():
    from swarm_ctl.sim import Scenario, paper_core_config, simulate

    cfg = paper_core_config()
    res = simulate(cfg, Scenario(steps=15))
    rec = from_sim_result(res, info={"seed": 0})
    assert (rec.steps, rec.n_vehicles) == (15, 3)
    np.testing.assert_array_equal(rec.uav_pos_ned_m, res.pos_ned_m)
    np.testing.assert_array_equal(rec.uv_px, res.uv_px)
    assert rec.dt_s == cfg.control.dt_s and rec.desired_distance_m == cfg.control.desired_distance_m
    assert rec.info["source"] == "sim" and rec.info["seed"] == 0
    m = compute_metrics(rec)
    np.testing.assert_allclose(m.e_a, res.e_a, rtol=1e-12, equal_nan=True)


def _write_jsonl(path: Path, rows):
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))
    return path


def test_from_step_logs_with_truth_matches_the_source(tmp_path):
    from swarm_ctl.agent.steplog import StepLogger

    rec = synthetic_record(T=20, N=2)
    pitch = np.full((rec.steps, 2), -math.atan2(50.0, 87.0))
    logs = []
    for i in range(2):
        lg = StepLogger(tmp_path / f"uav{i}.jsonl")
        for k in range(rec.steps):
            lg.write({"t_s": 5.0 + rec.t_s[k], "mode": "OFFBOARD", "pos_ned_m": rec.uav_pos_ned_m[k, i],
                      "meas_vel_ned_m_s": rec.uav_vel_ned_m_s[k, i],
                      "cmd_vel_ned_m_s": rec.uav_vel_ned_m_s[k, i],
                      "target_pos_ned_m": rec.target_pos_ned_m[k] + 1.0, "e_a": None})
        lg.close()
        logs.append(lg.path)
    # truth at twice the control rate, starting earlier and ending later than the logs
    tt = 5.0 + np.arange(-2, 2 * rec.steps + 2) * rec.dt_s / 2
    with TruthLogger(tmp_path / "truth.jsonl") as truth:
        for t in tt:
            k = np.clip((t - 5.0) / rec.dt_s, 0, rec.steps - 1)
            lo = int(np.floor(k))
            hi = min(lo + 1, rec.steps - 1)
            f = k - lo

            def lerp(a, lo=lo, hi=hi, f=f):
                return (1 - f) * a[lo] + f * a[hi]

            truth.write(t, lerp(rec.target_pos_ned_m), lerp(rec.target_vel_ned_m_s), lerp(rec.uav_pos_ned_m),
                        lerp(rec.uav_vel_ned_m_s), rec.uav_yaw_rad[0], rec.uav_yaw_rad[0], pitch[0])
    out = from_step_logs(logs, truth_path=truth.path)
    assert (out.steps, out.n_vehicles) == (rec.steps, 2)
    assert out.dt_s == pytest.approx(rec.dt_s)
    np.testing.assert_allclose(out.t_s, rec.t_s, atol=1e-9)
    np.testing.assert_allclose(out.uav_pos_ned_m, rec.uav_pos_ned_m, atol=1e-6)
    np.testing.assert_allclose(out.target_pos_ned_m, rec.target_pos_ned_m, atol=1e-6)
    np.testing.assert_allclose(out.target_est_pos_ned_m[:, 0], rec.target_pos_ned_m + 1.0, atol=1e-5)
    # the UAVs look straight at the target (yaw towards it, pitch down the line of sight): centred
    np.testing.assert_allclose(out.uv_px, np.broadcast_to([CAM.cu_px, CAM.cv_px], out.uv_px.shape), atol=1e-3)
    np.testing.assert_allclose(out.uv_px, project_target(CAM, rec.uav_pos_ned_m, rec.uav_yaw_rad, pitch,
                                                         rec.target_pos_ned_m), atol=1e-3)
    assert out.info["target"] == "truth"
    assert compute_metrics(out).converged_iteration == 0


def test_from_step_logs_measures_the_box_centre_like_the_emulated_camera(tmp_path):
    from swarm_ctl.agent.steplog import StepLogger
    from swarm_ctl.geometry.box import project_box
    from swarm_ctl.report.converters import heading_from_velocity, project_target_box

    rec = synthetic_record(T=8, N=2)
    pitch = np.full((rec.steps, 2), -math.atan2(50.0, 87.0))
    logs = []
    for i in range(2):
        lg = StepLogger(tmp_path / f"uav{i}.jsonl")
        for k in range(rec.steps):
            lg.write({"t_s": float(rec.t_s[k]), "pos_ned_m": rec.uav_pos_ned_m[k, i],
                      "cmd_vel_ned_m_s": rec.uav_vel_ned_m_s[k, i],
                      "target_pos_ned_m": rec.target_pos_ned_m[k]})
        lg.close()
        logs.append(lg.path)
    car, heading = (4.5, 1.8, 1.5), 0.3
    plain, boxed = tmp_path / "truth.jsonl", tmp_path / "truth_box.jsonl"
    with TruthLogger(plain) as a, TruthLogger(boxed) as b:
        for k in range(rec.steps):
            args = (rec.t_s[k], rec.target_pos_ned_m[k], rec.target_vel_ned_m_s[k], rec.uav_pos_ned_m[k],
                    rec.uav_vel_ned_m_s[k], rec.uav_yaw_rad[k], rec.uav_yaw_rad[k], pitch[k])
            a.write(*args)
            b.write(*args, target_heading_rad=heading, target_box_lwh_m=car)
    point = from_step_logs(logs, truth_path=plain)
    assert point.info["uv"] == "ground_point"
    # the box given by the caller, its heading along the target's velocity (2, 1, 0) m/s
    hdg = heading_from_velocity(rec.target_vel_ned_m_s)
    np.testing.assert_allclose(hdg, math.atan2(1.0, 2.0))
    out = from_step_logs(logs, truth_path=plain, target_box_lwh_m=car)  # (truth rounded to 1e-6)
    assert out.info["uv"] == "box_centre" and out.info["target_heading"] == "velocity"
    k = 5
    proj = project_box(CAM, rec.uav_pos_ned_m[k], rec.uav_yaw_rad[k], pitch[k], rec.target_pos_ned_m[k],
                       math.atan2(1.0, 2.0), car)
    np.testing.assert_allclose(out.uv_px[k], proj.centre_px, atol=1e-3)
    np.testing.assert_allclose(out.uv_px, project_target_box(CAM, rec.uav_pos_ned_m, rec.uav_yaw_rad, pitch,
                                                             rec.target_pos_ned_m, hdg, car), atol=1e-3)
    # the box centre stands 0.75 m above the ground point: it sits higher in the image (smaller v)
    assert np.all(out.uv_px[..., 1] < point.uv_px[..., 1] - 1.0)
    # box and heading from the truth lines
    out = from_step_logs(logs, truth_path=boxed)
    assert out.info["target_heading"] == "truth" and out.info["target_box_lwh_m"] == list(car)
    proj = project_box(CAM, rec.uav_pos_ned_m[k], rec.uav_yaw_rad[k], pitch[k], rec.target_pos_ned_m[k],
                       heading, car)
    np.testing.assert_allclose(out.uv_px[k], proj.centre_px, atol=1e-3)
    # a point-size box is the ground point
    zero = from_step_logs(logs, truth_path=plain, target_box_lwh_m=(0.0, 0.0, 0.0))
    np.testing.assert_allclose(zero.uv_px, point.uv_px)
    with pytest.raises(RunRecordError, match="target_box_lwh_m"):
        from_step_logs(logs, truth_path=plain, target_box_lwh_m=(4.5, -1.0, 1.5))


def test_from_step_logs_without_truth(tmp_path):
    rec = synthetic_record(T=12, N=2)
    logs = []
    for i in range(2):
        rows = [{"t_s": float(rec.t_s[k]), "pos_ned_m": rec.uav_pos_ned_m[k, i].tolist(),
                 "meas_vel_ned_m_s": rec.uav_vel_ned_m_s[k, i].tolist(),
                 "yaw_rad": float(rec.uav_yaw_rad[k, i]),
                 "uv_px": None if np.isnan(rec.uv_px[k, i, 0]) else rec.uv_px[k, i].tolist(),
                 "target_pos_ned_m": rec.target_pos_ned_m[k].tolist(),
                 "target_vel_ned_m_s": rec.target_vel_ned_m_s[k].tolist()} for k in range(rec.steps)]
        logs.append(_write_jsonl(tmp_path / f"v{i}.jsonl", rows))
    # a leading take-off tick without a target estimate is dropped
    first = json.loads(logs[0].read_text().splitlines()[0])
    logs[0].write_text(json.dumps({**first, "t_s": -0.1, "phase": "takeoff", "target_pos_ned_m": None}) + "\n"
                       + logs[0].read_text())
    out = from_step_logs(logs)
    assert out.steps == rec.steps
    np.testing.assert_allclose(out.uv_px, rec.uv_px, equal_nan=True)
    np.testing.assert_allclose(out.uav_yaw_rad, rec.uav_yaw_rad)
    assert out.info["target"] == "estimate"
    assert summarize(out)["n_vehicles"] == 2
    # target-only truth: the target from the truth file, the vehicles from the logs
    shifted_target = [{"t_s": float(t), "target_pos_ned_m": (p + [0.0, 3.0, 0.0]).tolist(),
                       "target_vel_ned_m_s": v.tolist()}
                      for t, p, v in zip(rec.t_s, rec.target_pos_ned_m, rec.target_vel_ned_m_s, strict=True)]
    tonly = from_step_logs(logs, truth_path=_write_jsonl(tmp_path / "target_truth.jsonl", shifted_target))
    assert tonly.info["target"] == "truth" and tonly.info["vehicles"] == "logs"
    np.testing.assert_allclose(tonly.target_pos_ned_m - out.target_pos_ned_m,
                               np.broadcast_to([0.0, 3.0, 0.0], out.target_pos_ned_m.shape))
    np.testing.assert_allclose(tonly.uv_px, out.uv_px, equal_nan=True)
    # irregular agent ticks: a repeated tick time keeps its last line; resampling gives a uniform grid
    burst = [json.loads(x) for x in logs[1].read_text().splitlines()]
    dup = _write_jsonl(tmp_path / "dup.jsonl", burst[:5] + [dict(burst[4], yaw_rad=1.0)] + burst[5:])
    assert from_step_logs([logs[0], dup]).steps == rec.steps
    assert from_step_logs([dup]).uav_yaw_rad[4, 0] == 1.0
    res = from_step_logs(logs, resample_dt_s=0.05)
    assert res.dt_s == 0.05 and res.steps == 2 * (rec.steps - 1) + 1
    np.testing.assert_allclose(np.diff(res.t_s), 0.05)
    # per-vehicle homes: logged NED + home offset = world NED
    shifted = from_step_logs(logs, origin_offsets_ned_m=[[10.0, 0.0, 0.0], [0.0, -5.0, 0.0]])
    d_uav = shifted.uav_pos_ned_m[:, 1] - out.uav_pos_ned_m[:, 1]
    np.testing.assert_allclose(d_uav, np.broadcast_to([0.0, -5.0, 0.0], d_uav.shape))
    d_tgt = shifted.target_pos_ned_m - out.target_pos_ned_m
    np.testing.assert_allclose(d_tgt, np.broadcast_to([10.0, 0.0, 0.0], d_tgt.shape))
    (tmp_path / "broken.jsonl").write_text('{"t_s": 0.0}\n{not json\n')
    with pytest.raises(RunRecordError, match="broken.jsonl:2"):
        from_step_logs([tmp_path / "broken.jsonl"])
    thin = [{"t_s": 0.0, "target_pos_ned_m": [0, 0, 0]}, {"t_s": 0.1, "target_pos_ned_m": [0, 0, 0]}]
    with pytest.raises(RunRecordError, match="lack pos_ned_m"):
        from_step_logs([_write_jsonl(tmp_path / "thin.jsonl", thin)])
    with pytest.raises(RunRecordError, match="no step in the wanted phases"):
        from_step_logs(logs, phases={"tracking"})


# --- sweep ---------------------------------------------------------------------------------------
def test_emulated_runner_helpers():
    from sim_bridge.ports import consecutive_free_udp_ports
    from swarm_ctl.report.emulated import DemoRunner, EmulatedRunner, _head

    base = consecutive_free_udp_ports(4)  # the block EmulatedRunner takes its ports from
    assert 20000 <= base <= 60000 - 4
    rec = synthetic_record(T=10, N=2)
    head = _head(rec, 4)
    assert head.steps == 4 and head.n_vehicles == 2 and head.info == rec.info
    assert isinstance(EmulatedRunner(), Runner)
    assert load_runner("emulated-cli", {"speed": 2.0}) == EmulatedRunner(speed=2.0)
    assert load_runner("emulated", {"limits": "px4"}) == DemoRunner(limits="px4")
    assert load_runner("swarm_ctl.report.sweep:SimRunner", {"mode": "paper"}) == SimRunner(mode="paper")
    with pytest.raises(ValueError, match="runner must be"):
        load_runner("nonsense")


def test_parse_int_list_and_grid():
    assert parse_int_list("1-3,6") == [1, 2, 3, 6]
    specs = grid([1, 2], [0, 1], ["paper", "line"], steps=10)
    assert len(specs) == 8 and {s.motion for s in specs} == {"paper", "line"}


def test_parse_options():
    assert parse_options(["mode=paper", "dropout_prob=0.2", "steps=3", "ukf=true"]) == {
        "mode": "paper", "dropout_prob": 0.2, "steps": 3, "ukf": True}
    with pytest.raises(ValueError, match="KEY=VALUE"):
        parse_options(["oops"])


def test_run_one_can_save_the_full_run(tmp_path):
    spec = RunSpec(3, 0, "paper", "paper", steps=20)
    row = run_one(SimRunner(mode="paper"), spec, save_dir=tmp_path)
    d = tmp_path / "paper_paper_n03_s0"
    assert row["error"] is None
    assert (d / "metrics.csv").exists() and (d / "top_view.png").exists()
    assert _strict_json(d / "summary.json")["info"]["mode"] == "paper"


def test_ring_start_matches_the_emulator_layout():
    from swarm_ctl.report.sweep import ring_start

    pos, yaw = ring_start(4)
    np.testing.assert_allclose(pos[:, :2], [[150, 0], [0, 150], [-150, 0], [0, -150]], atol=1e-9)
    np.testing.assert_allclose(np.cos(yaw), -pos[:, 0] / 150.0, atol=1e-9)  # heading inwards
    rec = SimRunner()(RunSpec(4, 0, "still", "ring", steps=3))
    assert rec.steps == 3 and rec.n_vehicles == 4


def test_sim_runner_config_options():
    assert SimRunner().config(0.1).swarm.spread_gain == 0.0  # paper limits: the paper's formation
    assert SimRunner(spread=True).config(0.1).swarm.spread_gain > 0.0
    assert SimRunner(limits="px4", spread=False).config(0.2).swarm.spread_gain == 0.0
    assert SimRunner(mode="paper").config(0.2).control.mode == "paper"
    assert SimRunner().config(0.2).control.dt_s == 0.2


def test_failing_run_becomes_an_error_row():
    row = run_one(SimRunner(), RunSpec(2, 0, motion="no-such-motion", steps=5))
    assert row["error"].startswith("ValueError") and "no-such-motion" in row["error"]


def test_tiny_sweep_through_the_process_pool(tmp_path):
    specs = grid([1, 2, 3], [0], ["paper"], start="random", steps=25)
    seen = []
    rows = run_sweep(SimRunner(), specs, backend="process", max_workers=2,
                     progress=lambda done, total, row: seen.append((done, total)))
    assert [r["n_vehicles"] for r in rows] == [1, 2, 3]
    assert all(r["error"] is None for r in rows), [r.get("error") for r in rows]
    assert sorted(seen) == [(1, 3), (2, 3), (3, 3)]
    for r in rows:
        assert r["coverage_ideal_deg"] == min(360.0, 80.0 * r["n_vehicles"])
        assert 0.0 <= r["coverage_effective_deg"] <= r["coverage_ideal_deg"] + 1e-9
    # the same specs serially give the same numbers (seeded, deterministic)
    serial = run_sweep(SimRunner(), specs[:1], backend="serial")
    assert serial[0]["e_z"] == rows[0]["e_z"]
    agg = aggregate(rows)
    assert [a["n_vehicles"] for a in agg] == [1, 2, 3] and all(a["runs"] == 1 for a in agg)
    assert "| paper | random | 3 |" in markdown_table(agg)
    out = write_sweep(rows, tmp_path / "sweep", specs=specs, runner=SimRunner())
    assert _strict_json(out.out_dir / "runner.json")["class"] == "swarm_ctl.report.sweep.SimRunner"
    for p in (out.runs_csv, out.table_csv, out.table_md):
        assert p.stat().st_size > 0
    assert len(out.figures) == 2
    for p in out.figures.values():
        assert p.read_bytes()[:8] == PNG_MAGIC
    with out.runs_csv.open() as fh:
        assert len(list(csv.DictReader(fh))) == 3


def test_cluster_backends_need_an_address():
    with pytest.raises(ValueError, match="address"):
        run_sweep(SimRunner(), [RunSpec(1, steps=2)], backend="ray")
    with pytest.raises(ValueError, match="backend"):
        run_sweep(SimRunner(), [RunSpec(1, steps=2)], backend="mpi")
