"""Camera mounts against the emulator over real loopback MAVLink: ``auto`` resolves to ``fixed`` on a
vehicle without a gimbal (PX4 SITL's default: no GIMBAL_* messages) and to ``gimbal`` on one with;
a fixed camera tracks with velocity + yaw rate only and never sends a gimbal setpoint."""

import asyncio
import math

import numpy as np
import pytest

from swarm_ctl.agent.mission import Mission
from swarm_ctl.agent.safety import Mode
from swarm_ctl.agent.steplog import read_steps
from swarm_ctl.config import MissionConfig, load_yaml
from tests.integration.test_agent_harness import (
    Tap,
    emulator,
    mission_yaml,
    wait_until,
    write_scenario,
)
from tests.ports import free_udp_ports

pytestmark = pytest.mark.timeout(90)


@pytest.mark.parametrize("has_gimbal", [False, True])
def test_auto_mount_resolves_from_the_vehicle_and_tracks(tmp_path, has_gimbal):
    agent_port, tap_port = free_udp_ports(2)
    scen = write_scenario(tmp_path / "scen.yaml", n=1, start_state="airborne_hold", gimbal=has_gimbal)
    bus_port = free_udp_ports(1)[0]
    path = mission_yaml(tmp_path / "m.yaml", [agent_port], log_dir=tmp_path / "logs", bus_port=bus_port,
                        end_action="hold", extra="camera: {mount: auto, pitch_deg: -30.0}")
    mission = Mission(load_yaml(path, MissionConfig), name="t", runtime=str(tmp_path / "rt"),
                      handle_signals=False)
    agent = mission.agents[0]

    async def main():
        tap = await Tap(tap_port, agent_port).open()
        task = asyncio.create_task(mission.run())
        try:
            await wait_until(lambda: agent.mount.kind is not None, 20, "mount resolved")
            assert agent.mount.kind == ("gimbal" if has_gimbal else "fixed")
            assert agent.status()["camera_mount"] == agent.mount.kind
            await wait_until(lambda: agent.decision.mode is Mode.TRACK and agent.stats.detections > 20
                             and agent.last_errors["e_a"] is not None, 40, "tracking with detections")
            n0 = agent.stats.setpoints
            await wait_until(lambda: agent.stats.setpoints > n0 + 30, 20, "30 more setpoints")
            mission.request_stop("test")
            assert await asyncio.wait_for(task, 30) == 0
        finally:
            if not task.done():
                task.cancel()
            tap.close()
        return tap

    with emulator(scen, tap_port, 1, speed=3.0):
        tap = asyncio.run(main())
    steps = [s for s in read_steps(tmp_path / "logs" / "vehicle1.jsonl") if s["mode"] == "track"]
    assert len(steps) > 30
    pitch = np.array([s["gimbal_pitch_rad"] for s in steps])
    if has_gimbal:
        assert tap.gimbal > 0  # GIMBAL_MANAGER_SET_ATTITUDE to the gimbal manager
    else:
        assert tap.gimbal == 0  # no gimbal: nothing commanded, the pose is the heading + the fixed pitch
        assert np.allclose(pitch, math.radians(-30.0))
    # the target stays in view and near the centre once tracking (the camera's measured pose)
    e_a = np.array([s["e_a"] for s in steps[-20:] if s["e_a"] is not None])
    assert e_a.size > 10 and np.median(e_a) < 0.05


def test_target_lost_with_a_moving_estimate_no_fly_away_then_end_action(tmp_path):
    """Regression (issue 8, the fly-away): the target's detections stop while the estimate has 8 m/s.
    The vehicle must not chase the constant-velocity extrapolation: from the emulator's ground truth it
    stays within 2·d_q of the last confirmed target position and inside the geofence, and after
    ``target_lost_end_s`` it runs the end action (land)."""
    agent_port, tap_port = free_udp_ports(2)
    scen = write_scenario(tmp_path / "scen.yaml", n=1, start_state="airborne_hold", target_speed_m_s=8.0)
    bus_port = free_udp_ports(1)[0]
    d_q, fence_r = 35.0, 400.0
    path = mission_yaml(tmp_path / "m.yaml", [agent_port], log_dir=tmp_path / "logs", bus_port=bus_port,
                        end_action="land",
                        extra="failsafe: {target_lost_s: 2.0, target_coast_s: 0.5, target_lost_end_s: 15.0, "
                              "target_lost_action: orbit}")
    path.write_text(path.read_text().replace("geofence: {", f"geofence: {{radius_m: {fence_r}, "))
    cfg = load_yaml(path, MissionConfig)
    assert cfg.control.desired_distance_m == d_q and cfg.geofence.radius_m == fence_r
    mission = Mission(cfg, name="t", runtime=str(tmp_path / "rt"), handle_signals=False)
    agent = mission.agents[0]

    async def main():
        tap = await Tap(tap_port, agent_port).open()
        task = asyncio.create_task(mission.run())
        try:
            def steady() -> bool:  # tracking the moving target from about d_q
                ukf, pos = agent.perception.ukf, agent.link.state.pos_ned_m
                return (agent.decision.mode is Mode.TRACK and agent.stats.detections > 30
                        and np.linalg.norm(ukf.vel_ned_m_s) > 6.0
                        and np.linalg.norm(ukf.pos_ned_m - pos) < 1.3 * d_q)

            await wait_until(steady, 60, "tracking the 8 m/s target from about d_q")
            tap.truth = []
            tap.drop_ids = {275}  # CAMERA_TRACKING_IMAGE_STATUS: the target disappears
            await wait_until(lambda: agent.perception.frozen, 10, "estimate frozen")
            confirmed = agent.perception.confirmed_pos_ned_m.copy()
            await wait_until(lambda: agent.decision.mode is Mode.TARGET_LOST_ORBIT, 10,
                             "target lost -> orbit")
            rc = await asyncio.wait_for(task, 60)  # target_lost_end_s -> land -> landed: the mission ends
        finally:
            if not task.done():
                task.cancel()
            tap.close()
        return rc, tap, confirmed

    with emulator(scen, tap_port, 1, speed=3.0):
        rc, tap, confirmed = asyncio.run(main())
    assert rc == 0 and agent.end_result == "landed"
    assert any("target lost for" in e and "-> land" in e for e in agent.failsafe.history)
    # never confirmed again, and the estimate stayed where it was last confirmed
    assert np.allclose(agent.perception.confirmed_pos_ned_m, confirmed)
    truth = np.array([p for _, _, p in tap.truth])
    assert truth.shape[0] > 100
    dist = np.linalg.norm(truth - confirmed, axis=1)
    assert dist.max() < 2.0 * d_q, f"flew {dist.max():.0f} m from the last confirmed position"
    assert np.hypot(truth[:, 0], truth[:, 1]).max() < fence_r
    assert (-truth[:, 2]).max() < cfg.geofence.max_altitude_m
    span = (tap.truth[-1][1] - tap.truth[0][1]) / 1000.0
    assert span > 15.0  # vehicle seconds covered: the whole loss until landed
