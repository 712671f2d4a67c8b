"""The judge's recorder on the emulator's real GCS link (loopback UDP, pymavlink encoding), and its CLI."""

from __future__ import annotations

import asyncio
import subprocess
import sys

import numpy as np
import pytest

from sim_bridge.ports import PortPlan
from sim_bridge.runner import RunnerConfig, SimRunner
from sim_bridge.scenario import resolve_scenario
from swarm_ctl.geometry.camera import PinholeCamera
from swarm_ctl.geometry.frames import ned_to_camera, rot_ned_from_camera
from swarm_ctl.report.judge import CameraMount, centring_error, judge_track
from swarm_ctl.report.judge_recording import track_from_recording
from swarm_ctl.report.recorder import GcsRecorder
from tests.ports import free_udp_ports
from tests.support import run_async


async def _until(pred, timeout_s: float) -> bool:
    deadline = asyncio.get_running_loop().time() + timeout_s
    while not pred():
        if asyncio.get_running_loop().time() > deadline:
            return False
        await asyncio.sleep(0.05)
    return True


@pytest.mark.timeout(40)
@run_async(35.0)
async def test_recorded_truth_matches_the_emulator_and_scores_its_cameras(tmp_path):
    sc = resolve_scenario("paper")  # 3 vehicles airborne in HOLD, gimbals at −30°, target resting at home
    rec = GcsRecorder(tmp_path / "rec.jsonl", time_scale=4.0)
    rec.start()
    ports = PortPlan(
        base_port=free_udp_ports(3)[0], gcs_port=rec.port, local_port_base=0, gcs_local_port_base=0
    )
    try:
        async with SimRunner(RunnerConfig(scenario=sc, speed=4.0, ports=ports)) as sim:

            def enough() -> bool:
                c = rec.counts
                return (
                    all(
                        c.get((s, m), 0) >= 100
                        for s in (1, 2, 3)
                        for m in ("GLOBAL_POSITION_INT", "ATTITUDE")
                    )
                    and c.get((200, "GLOBAL_POSITION_INT"), 0) >= 10
                )

            rec.mark("mission_start")
            assert await _until(enough, 20.0), rec.counts
            assert await _until(
                lambda: all(rec.counts.get((s, "GIMBAL_DEVICE_ATTITUDE_STATUS"), 0) >= 2 for s in (1, 2, 3)),
                20.0,
            ), rec.counts
            pos = sim.fleet.reported_pos_ned_m().copy()
            gyaw, gpitch = sim.fleet.gimbal_yaw_rad.copy(), sim.fleet.gimbal_pitch_rad.copy()
            target = sim.target.update(sim.sim_now()).pos_ned_m.copy()
    finally:
        rec.stop()
    tr = track_from_recording(tmp_path / "rec.jsonl", dt_s=0.1)
    assert tr.system_ids == (1, 2, 3)
    # geodetic round trip (1e-7° ≈ 1 cm, mm altitude) about the target's fix; vehicles hover
    assert np.allclose(tr.pos_ned_m[-1] - tr.target_pos_ned_m[-1], pos - target, atol=0.05)
    assert tr.t_s[-1] > 1.5  # ≥ 100 samples at 50 Hz of simulated time (recorded seconds × the time scale)
    # the gimbal mount reproduces the emulator's own camera pose
    cam = PinholeCamera()
    R = rot_ned_from_camera(gyaw, gpitch)
    uv, ok = cam.project_many(ned_to_camera(target[None, :], pos, R))
    expected = centring_error(uv, ok, cam)
    res = judge_track(tr, cam, CameraMount("gimbal"), lap_s=1.0, window_start_s=float(tr.t_s[-1]) - 1.0)
    got = res.centring_median  # pooled median over 3 vehicles ~ the middle vehicle's value
    assert got == pytest.approx(float(np.median(expected)), abs=2e-3)
    # a levelled fixed −30° camera at the heading differs from the gimbal only by the gimbal's yaw offset
    fixed = judge_track(tr, cam, CameraMount("fixed"), lap_s=1.0, window_start_s=float(tr.t_s[-1]) - 1.0)
    assert np.isfinite(fixed.centring_median)

    # the CLI scores the same file, and names a broken one
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "swarm_ctl.cli",
            "judge",
            "score",
            str(tmp_path / "rec.jsonl"),
            "--mount",
            "gimbal",
            "--lap-s",
            "1",
            "--window-start",
            str(float(tr.t_s[-1]) - 1.0),
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0, out.stderr
    assert "Follow-Me" in out.stdout and "3 vehicles [1, 2, 3], mount gimbal" in out.stdout
    (tmp_path / "bad.jsonl").write_text('{"t_s": 0, "sys": 1, "msg": "ATTITUDE"}\n')
    bad = subprocess.run(
        [sys.executable, "-m", "swarm_ctl.cli", "judge", "score", str(tmp_path / "bad.jsonl")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert bad.returncode == 2 and "system 200" in bad.stdout
