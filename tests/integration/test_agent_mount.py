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
    free_udp_ports,
    mission_yaml,
    wait_until,
    write_scenario,
)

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
