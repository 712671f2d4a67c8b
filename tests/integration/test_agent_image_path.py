"""The image-detector path: rendered frames over UDP -> FrameHub -> ColourDetector -> UKF -> tracking.

The emulator's own CAMERA_TRACKING_IMAGE_STATUS is dropped on the wire by the tap, so every
detection the agent uses comes from frames: the test renders each frame with
``sim_bridge.sensors.render.render_frame`` from the vehicle's reported pose (a static target at 35 m north,
as in the scenario) and sends it with the renderer's ``FrameSender`` (the documented wire format).
"""

import asyncio

import numpy as np
import pytest

from sim_bridge.scenario import load_scenario, with_vehicle_count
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


def test_the_image_path_flies_from_the_emulators_standard_video_stream(tmp_path):
    """The emulator publishes its rendered frames as H.264 in MPEG-TS over UDP and announces the stream
    with the MAVLink camera protocol; the agent reads it through FFmpeg (``vehicles[0].video_url``) and
    tracks on those frames alone (the emulator's CAMERA_TRACKING_IMAGE_STATUS is dropped on the wire)."""
    from pymavlink.dialects.v20 import common as mavlink2

    agent_port, tap_port, video_port, bus_port = free_udp_ports(4)
    scen = write_scenario(tmp_path / "scen.yaml", n=1, start_state="airborne_hold", target_speed_m_s=0.0)
    scen.write_text(scen.read_text().replace(
        "camera:\n", f"camera:\n  render: true\n  render_rate_hz: 10\n  video_base_port: {video_port}\n"))
    path = mission_yaml(tmp_path / "m.yaml", [agent_port], log_dir=tmp_path / "logs", bus_port=bus_port,
                        end_action="hold", extra="detection: {source: image, detector: colour}")
    video = f"udp://127.0.0.1:{video_port}"
    text = path.read_text().replace("system_id: 1}", f"system_id: 1, video_url: '{video}'}}")
    path.write_text(text)
    cfg = load_yaml(path, MissionConfig)
    assert cfg.vehicles[0].video_url == f"udp://127.0.0.1:{video_port}"
    # the agent works in its vehicle's local frame: the target relative to where the emulator spawns it
    start = with_vehicle_count(load_scenario(scen), 1).vehicle_starts()[0]
    target_local_ned_m = TARGET_NED - np.array([*start.pos_ned_m[:2], 0.0])

    async def main():
        tap = await Tap(tap_port, agent_port, drop_ids={275}).open()
        mission = Mission(cfg, name="video", runtime=str(tmp_path / "rt"), handle_signals=False)
        agent = mission.agents[0]
        task = asyncio.create_task(mission.run())
        try:
            await wait_until(lambda: agent.phase is Phase.TRACKING and agent.stats.detections > 10
                             and agent.decision.mode is Mode.TRACK, 45, "tracking on video detections")
            assert agent.perception.last_detection.source == "image"
            ukf = agent.perception.ukf
            await wait_until(lambda: ukf.initialised
                             and np.linalg.norm(ukf.pos_ned_m[:2] - target_local_ned_m[:2]) < 3.0, 20,
                             "estimate within 3 m of the target in the video")
            # the camera announces its stream as camera managers do
            with agent.link.subscribe("VIDEO_STREAM_INFORMATION", component=100) as sub:
                await agent.link.command_long(mavlink2.MAV_CMD_REQUEST_MESSAGE,
                                              (mavlink2.MAVLINK_MSG_ID_VIDEO_STREAM_INFORMATION,),
                                              component=100)
                info = await sub.get(timeout_s=5)
            assert info.uri.rstrip("\0") == f"udp://127.0.0.1:{video_port}"
            assert info.type == mavlink2.VIDEO_STREAM_TYPE_MPEG_TS
            assert info.encoding == mavlink2.VIDEO_STREAM_ENCODING_H264
            assert agent.perception._video.stats.frames > 10
            # a frame reaches the filter after the tick has predicted past the time it was taken:
            # it is applied at that time (the filter's re-filtering), not at the tick's
            assert agent.stats.late_updates > 0 and agent.status()["target"]["rewound_ms_max"] > 0.0
            mission.request_stop("test")
            assert await asyncio.wait_for(task, 30) == 0
        finally:
            if not task.done():
                task.cancel()
            tap.close()

    with emulator(scen, tap_port, 1, speed=2.0):
        asyncio.run(main())
