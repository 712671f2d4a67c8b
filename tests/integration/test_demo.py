"""``swarm-ctl demo`` end to end: the emulator and N agents over real loopback MAVLink, in one process.

Each emulated run binds free ports (never 14540/14550), runs at real time (``speed = 1``: the agents
follow the vehicles' clock, but on this 2-core machine one event loop cannot keep 1/Δt at higher
speeds under load — see docs/DEMO.md) and stops itself after ``duration_s`` of tracking. The
metrics are computed on the emulator's ground truth (``truth.jsonl``) by the report package.
"""

from __future__ import annotations

import asyncio
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from swarm_ctl.demo import DemoOptions, run_emulated
from swarm_ctl.errors import ConfigError
from swarm_ctl.report.converters import from_step_logs

ROOT = Path(__file__).resolve().parents[2]
SWARM_CTL = Path(sys.executable).with_name("swarm-ctl")


def _run(tmp_path: Path, **kw) -> tuple[dict, Path]:
    opts = DemoOptions(run_dir=tmp_path / "run", speed=1.0, plots=False, live=False, **kw)
    result = asyncio.run(run_emulated(opts))
    return result.summary, result.run_dir


def _record(run_dir: Path, n: int):
    logs = [run_dir / "logs" / f"uav{i}.jsonl" for i in range(1, n + 1)]
    return from_step_logs(logs, truth_path=run_dir / "truth.jsonl", dt_s=0.1, phases={"tracking"})


@pytest.mark.timeout(90)
def test_paper_case_three_uavs_converge(tmp_path):
    """Paper Sec. V start (3 UAVs at (300, 0), (0, 50), (0, −100) m, v_q = [|t sin t|, |t cos t|, 0]),
    the paper's point target, 200 iterations after OFFBOARD: the error area converges and stays
    below the paper's 1e-3 for every UAV."""
    summary, run_dir = _run(tmp_path, point_target=True, duration_s=20.0)
    assert summary["n_vehicles"] == 3 and summary["steps"] == 200 and summary["dt_s"] == 0.1
    assert summary["info"]["target"] == "truth" and summary["info"]["end_results"] == {
        "uav1": "holding", "uav2": "holding", "uav3": "holding"}
    assert summary["converged_iteration"] is not None, summary
    finals = [v["e_a"] for v in summary["vehicles"]]
    assert all(e is not None and e < 1e-3 for e in finals), finals
    for name in ("metrics.csv", "summary.json", "truth.jsonl"):
        assert (run_dir / name).stat().st_size > 0
    assert json.loads((run_dir / "summary.json").read_text())["converged_iteration"] == \
        summary["converged_iteration"]


def test_cli_pure_writes_the_run(tmp_path):
    """``swarm-ctl demo --pure --out DIR``: the pure simulation through the same report writer."""
    out = tmp_path / "pure"
    exe = [str(SWARM_CTL)] if SWARM_CTL.exists() else [sys.executable, "-m", "swarm_ctl.cli"]
    proc = subprocess.run([*exe, "demo", "--pure", "--out", str(out)], cwd=tmp_path, capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    for name in ("metrics.csv", "summary.json", "top_view.png", "camera_views.png", "error_area.png",
                 "speeds.png"):
        assert (out / name).stat().st_size > 0, name
    summary = json.loads((out / "summary.json").read_text())
    assert summary["n_vehicles"] == 3 and summary["steps"] == 200
    assert summary["info"]["mode"] == "pure"
    assert f"results: {out}" in proc.stdout
    header = (out / "metrics.csv").read_text().splitlines()[0]
    assert header.startswith("iteration,t_s,vehicle,")


def test_options_are_validated():
    with pytest.raises(ConfigError, match="--speed"):
        DemoOptions(speed=0.0)
    with pytest.raises(ConfigError, match="--vehicles"):
        DemoOptions(vehicles=0)
    with pytest.raises(ConfigError, match="--duration"):
        DemoOptions(duration_s=math.nan)


def test_the_paper_reproduction_flies_the_paper_case_estimator_and_px4_limits_the_missions(tmp_path):
    """``--limits paper`` gives the agents the paper case's control, limits and CV target model (its
    target's jerk defeats the missions' CA default); ``--limits px4`` keeps every mission default."""
    from swarm_ctl.demo import load_demo_scenario, mission_config

    for limits, model in (("paper", "cv"), ("px4", "ca")):
        opts = DemoOptions(limits=limits)
        cfg = mission_config(opts, load_demo_scenario(opts), 20000, 20100, tmp_path, tmp_path)
        assert cfg.estimator.motion_model == model, limits
        assert cfg.estimator.detection_height_m == 0.75  # the rest of the section stays the mission's


def test_truth_sampler_writes_the_fleet_and_target(tmp_path):
    """The ground-truth sampler reads the (not yet started) emulator's fleet and resting target."""
    from sim_bridge.ports import PortPlan
    from sim_bridge.runner import RunnerConfig, SimRunner
    from sim_bridge.scenario import resolve_scenario
    from swarm_ctl.demo import TruthSampler

    sc = resolve_scenario("paper")
    ports = PortPlan(base_port=20000, gcs_port=0, local_port_base=0, gcs_local_port_base=0)  # never bound
    runner = SimRunner(RunnerConfig(scenario=sc, ports=ports))
    truth = TruthSampler(runner, tmp_path / "truth.jsonl")
    truth.sample()
    truth.sample()  # same physics time: no second row
    truth.logger.close()
    rows = [json.loads(line) for line in (tmp_path / "truth.jsonl").read_text().splitlines()]
    assert len(rows) == 1 and rows[0]["t_s"] == 0.0
    assert rows[0]["target_pos_ned_m"] == [0.0, 0.0, 0.0] and rows[0]["target_vel_ned_m_s"] == [0.0, 0.0, 0.0]
    pos = [v["pos_ned_m"] for v in rows[0]["vehicles"]]
    assert np.allclose(pos, [s.pos_ned_m for s in sc.vehicle_starts()])


def test_progress_line_reports_each_uav_and_coverage():
    from swarm_ctl.demo import progress_line

    rows = {"uav1": {"phase": "tracking", "e_a": 2e-4, "detected": True, "pos_ned_m": [87.0, 0.0, -50.0],
                     "meas_vel_ned_m_s": [3.0, 4.0, 0.0], "target_pos_ned_m": [0.0, 0.0, 0.0]},
            "uav2": {"phase": "offboard", "e_a": None, "detected": False, "pos_ned_m": [0.0, 87.0, -50.0],
                     "meas_vel_ned_m_s": None, "target_pos_ned_m": [0.0, 0.0, 0.0]}}
    line = progress_line(rows, 12.34)
    assert line.startswith("t=  12.3s")
    assert "uav1 tracking e_a=2.0e-04 v=5.0 d=100" in line and "uav2 offboard e_a=- v=-" in line
    assert line.endswith("coverage 80°")


def test_cli_bad_scenario_is_a_usage_error(tmp_path):
    exe = [str(SWARM_CTL)] if SWARM_CTL.exists() else [sys.executable, "-m", "swarm_ctl.cli"]
    proc = subprocess.run([*exe, "demo", "--scenario", "nope", "--out", str(tmp_path / "r")], cwd=tmp_path,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert "no scenario 'nope'" in proc.stderr and "paper" in proc.stderr
    assert not (tmp_path / "r").exists()
