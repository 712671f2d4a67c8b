"""The image-detector path: rendered frames over UDP -> FrameHub -> ColourDetector -> UKF -> tracking.

The emulator's own CAMERA_TRACKING_IMAGE_STATUS is dropped on the wire by the tap, so every
detection the agent uses comes from frames: the test renders each frame with
``sim_bridge.sensors.render.render_frame`` from the vehicle's reported pose (a static target at 35 m north,
as in the scenario) and sends it with the renderer's ``FrameSender`` (the documented wire format).
"""

import asyncio

import numpy as np
import pytest

from sim_bridge.sensors.render import render_frame
from swarm_ctl.agent.lifecycle import Phase
from swarm_ctl.agent.mission import Mission
from swarm_ctl.agent.safety import Mode
from swarm_ctl.config import MissionConfig, load_yaml
from swarm_ctl.geometry.camera import PinholeCamera
from swarm_ctl.wire.frames import FrameSender
from tests.integration.test_agent_harness import (
    Tap,
    emulator,
    mission_yaml,
    wait_until,
    write_scenario,
)
from tests.ports import free_udp_ports

pytestmark = pytest.mark.timeout(60)
TARGET_NED = np.array([35.0, 0.0, 0.0])


def test_image_detector_path_tracks(tmp_path):
    agent_port, tap_port, frame_port, bus_port = free_udp_ports(4)
    scen = write_scenario(tmp_path / "scen.yaml", n=1, start_state="airborne_hold", target_speed_m_s=0.0)
    extra = f"detection: {{source: image, frame_url: 'udp://127.0.0.1:{frame_port}', detector: colour}}"
    path = mission_yaml(tmp_path / "m.yaml", [agent_port], log_dir=tmp_path / "logs", bus_port=bus_port,
                        end_action="hold", extra=extra)
    cfg = load_yaml(path, MissionConfig)

    async def render_loop(agent, sender, stop: asyncio.Event):
        cam = PinholeCamera()
        while not stop.is_set():
            st = agent.link.state
            if st.pos_ned_m is not None and st.yaw_rad is not None and st.gimbal_pitch_rad is not None:
                yaw = st.gimbal_yaw_rad if st.gimbal_yaw_rad is not None else st.yaw_rad
                img = render_frame(cam, st.pos_ned_m, yaw, st.gimbal_pitch_rad, TARGET_NED)
                sender.send(1, int(agent.clock.now() * 1e6), img)
            await asyncio.sleep(0.05)

    async def main():
        tap = await Tap(tap_port, agent_port, drop_ids={275}).open()
        sender = FrameSender(frame_port)
        mission = Mission(cfg, name="img", runtime=str(tmp_path / "rt"), handle_signals=False)
        agent = mission.agents[0]
        stop = asyncio.Event()
        task = asyncio.create_task(mission.run())
        renderer = asyncio.create_task(render_loop(agent, sender, stop))
        try:
            await wait_until(lambda: agent.phase is Phase.TRACKING and agent.stats.detections > 10
                             and agent.decision.mode is Mode.TRACK, 40, "tracking on image detections")
            assert agent.perception.last_detection.source == "image"
            ukf = agent.perception.ukf
            await wait_until(lambda: ukf.initialised
                             and np.linalg.norm(ukf.pos_ned_m[:2] - TARGET_NED[:2]) < 3.0, 20,
                             "estimate within 3 m of the rendered target")
            mission.request_stop("test")
            assert await asyncio.wait_for(task, 30) == 0
        finally:
            stop.set()
            await renderer
            if not task.done():
                task.cancel()
            tap.close()
            sender.close()

    with emulator(scen, tap_port, 1, speed=3.0):
        asyncio.run(main())
