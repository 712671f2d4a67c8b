"""Bridge mode: synthetic camera + target attached to external autopilots over real loopback UDP.

* a minimal scripted pymavlink autopilot (pose, attitude, gimbal in both yaw frames, OFFBOARD);
* SIM's :class:`sim_bridge.runner.SimRunner` in-process with ``camera.enabled: false`` — its GCS link
  feeds the bridge, the agent side listens on the vehicles' offboard ports;
* a second ``sim-bridge run`` *process* with the camera disabled (the issue's CI case).

Agent-side endpoints check CAMERA_TRACKING_IMAGE_STATUS against the pinhole model.
"""

from __future__ import annotations

import asyncio
import math

import numpy as np
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from sim_bridge.bridge.camera_bridge import CameraBridge
from sim_bridge.scenario import Scenario
from swarm_ctl.config import validate
from swarm_ctl.errors import LinkTimeout
from swarm_ctl.geometry.box import project_box
from swarm_ctl.geometry.frames import (
    look_at_yaw_pitch,
    ned_to_global_position_int,
    quat_wxyz_from_rot,
    rot_ned_from_body,
)
from swarm_ctl.wire.px4_modes import encode_custom_mode
from swarm_ctl.wire.udp import MavlinkEndpoint

TARGET_NED = np.array([12.0, -7.0, 0.0])
VEHICLES = {1: np.array([-90.0, 10.0, -50.0]), 2: np.array([40.0, 80.0, -45.0])}
OFFSETS = {1: (0.08, -0.05), 2: (-0.1, 0.04)}  # camera yaw / pitch offsets from looking at the target


def _scenario() -> Scenario:
    sc = validate(
        Scenario,
        {
            "vehicles": {"items": [{"system_id": 1}, {"system_id": 2}]},
            "camera": {"rate_hz": 20.0},
            "target": {
                "motion": {"kind": "line", "start_ned_m": TARGET_NED.tolist(), "speed_m_s": 0.0},
                "start": "on_first_offboard",
            },
        },
    )
    assert isinstance(sc, Scenario)
    return sc


def _camera_pose(sid: int) -> tuple[float, float]:
    yaw, pitch = look_at_yaw_pitch(VEHICLES[sid], TARGET_NED)
    return float(yaw) + OFFSETS[sid][0], float(pitch) + OFFSETS[sid][1]


async def _scripted_autopilot(
    sc: Scenario, addr, stop: asyncio.Event, earth_frame_gimbal: dict[int, bool]
) -> None:
    """Two autopilots (sysid 1, 2) streaming HEARTBEAT (OFFBOARD), GLOBAL_POSITION_INT, ATTITUDE, gimbal."""
    ep = await MavlinkEndpoint.open(("127.0.0.1", 0), remote=addr)
    h = sc.home
    home = (round(h.lat_deg * 1e7), round(h.lon_deg * 1e7), round(h.alt_m * 1000))
    offboard = encode_custom_mode(mavutil.PX4_CUSTOM_MAIN_MODE_OFFBOARD)
    vehicle_yaw = {1: 0.3, 2: -2.0}
    try:
        k = 0
        while not stop.is_set() and k < 2000:
            for sid, pos in VEHICLES.items():
                if k % 10 == 0:
                    ep.send(
                        mavlink.MAVLink_heartbeat_message(
                            mavlink.MAV_TYPE_QUADROTOR,
                            mavlink.MAV_AUTOPILOT_PX4,
                            mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED,
                            offboard,
                            mavlink.MAV_STATE_ACTIVE,
                            3,
                        ),
                        sid,
                        1,
                    )
                lat, lon, alt = ned_to_global_position_int(pos, *home)
                ep.send(
                    mavlink.MAVLink_global_position_int_message(
                        k * 20, lat, lon, alt, round(-pos[2] * 1000), 0, 0, 0, 0
                    ),
                    sid,
                    1,
                )
                ep.send(
                    mavlink.MAVLink_attitude_message(k * 20, 0.0, 0.0, vehicle_yaw[sid], 0.0, 0.0, 0.0),
                    sid,
                    1,
                )
                yaw, pitch = _camera_pose(sid)
                flags = 0
                if earth_frame_gimbal[sid]:
                    flags = mavlink.GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME
                else:
                    yaw -= vehicle_yaw[sid]  # relative to the vehicle heading
                q = quat_wxyz_from_rot(rot_ned_from_body(yaw, pitch, 0.0))
                ep.send(
                    mavlink.MAVLink_gimbal_device_attitude_status_message(
                        sid, 154, k * 20, flags, [float(x) for x in q], math.nan, math.nan, math.nan, 0
                    ),
                    sid,
                    154,
                )
            k += 1
            await asyncio.sleep(0.02)
    finally:
        ep.close()


def test_bridge_with_scripted_autopilot():
    async def main():
        sc = _scenario()
        agents = {sid: await MavlinkEndpoint.open(("127.0.0.1", 0)) for sid in VEHICLES}
        gcs = await MavlinkEndpoint.open(("127.0.0.1", 0))
        bridge = CameraBridge(
            sc,
            telemetry_urls=["udpin://127.0.0.1:0"],
            agent_ports={sid: ep.local_address[1] for sid, ep in agents.items()},
            target_url=f"udpout://127.0.0.1:{gcs.local_address[1]}",
        )
        await bridge.start()
        stop = asyncio.Event()
        tasks = [
            asyncio.create_task(bridge.run(duration_s=30.0, stop=stop)),
            asyncio.create_task(
                _scripted_autopilot(sc, bridge.telemetry_addresses[0], stop, {1: True, 2: False})
            ),
        ]
        try:
            cam = sc.camera.intrinsics.model()
            for sid, ep in agents.items():
                msg = await ep.recv_match(
                    lambda m: m.get_type() == "CAMERA_TRACKING_IMAGE_STATUS", timeout_s=10.0
                )
                assert msg.get_srcSystem() == sid and msg.get_srcComponent() == 100
                assert msg.tracking_status == mavlink.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE
                assert msg.tracking_mode == mavlink.CAMERA_TRACKING_MODE_RECTANGLE
                yaw, pitch = _camera_pose(sid)
                proj = project_box(
                    cam,
                    VEHICLES[sid][None],
                    [yaw],
                    [pitch],
                    TARGET_NED,
                    0.0,
                    (sc.camera.box.length_m, sc.camera.box.width_m, sc.camera.box.height_m),
                )
                assert proj.valid[0]
                top = cam.from_unit([msg.rec_top_x, msg.rec_top_y])
                bottom = cam.from_unit([msg.rec_bottom_x, msg.rec_bottom_y])
                # GLOBAL_POSITION_INT quantisation (1e-7 deg ~ 1 cm, 1 mm) moves the box by < 0.1 px
                np.testing.assert_allclose(cam.box_centre(top, bottom), proj.centre_px[0], atol=0.1)
                np.testing.assert_allclose(top, proj.top_left_px[0], atol=0.1)
            # the target system is on the GCS port, where the scenario says it is
            pos = await gcs.recv_match(
                lambda m: m.get_type() == "LOCAL_POSITION_NED" and m.get_srcSystem() == 200, timeout_s=5.0
            )
            np.testing.assert_allclose([pos.x, pos.y, pos.z], TARGET_NED, atol=1e-4)
            assert bridge.target.started  # started by the first OFFBOARD heartbeat
        finally:
            stop.set()
            await asyncio.gather(*tasks)
            for ep in [*agents.values(), gcs]:
                ep.close()

    asyncio.run(main())


def test_bridge_sends_nothing_when_target_out_of_view():
    async def main():
        sc = _scenario()
        agent = await MavlinkEndpoint.open(("127.0.0.1", 0))
        bridge = CameraBridge(
            sc,
            telemetry_urls=["udpin://127.0.0.1:0"],
            agent_ports={1: agent.local_address[1]},
            target_url=None,
        )
        await bridge.start()
        tm = await MavlinkEndpoint.open(("127.0.0.1", 0), remote=bridge.telemetry_addresses[0])
        try:
            # vehicle 1 looks straight away from the target (fixed-mount camera, no gimbal status)
            h = sc.home
            home = (round(h.lat_deg * 1e7), round(h.lon_deg * 1e7), round(h.alt_m * 1000))
            lat, lon, alt = ned_to_global_position_int(VEHICLES[1], *home)
            heard = 0
            for k in range(20):
                tm.send(
                    mavlink.MAVLink_global_position_int_message(k, lat, lon, alt, 50000, 0, 0, 0, 0), 1, 1
                )
                tm.send(mavlink.MAVLink_attitude_message(k, 0.0, 0.0, math.pi, 0.0, 0.0, 0.0), 1, 1)
                await asyncio.sleep(0.01)
                heard += bridge.step(bridge.now())
            assert 1 in bridge.vehicles and bridge.vehicles[1].pos_ned_m is not None
            assert heard == 0
            # and the camera answers CAMERA_INFORMATION requests addressed to component 100
            tm.send(
                mavlink.MAVLink_command_long_message(
                    1,
                    100,
                    mavlink.MAV_CMD_REQUEST_MESSAGE,
                    0,
                    mavlink.MAVLINK_MSG_ID_CAMERA_INFORMATION,
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                ),
                255,
                190,
            )
            info = await tm.recv_match(lambda m: m.get_type() == "CAMERA_INFORMATION", timeout_s=5.0)
            assert info.resolution_h == 640 and info.get_srcComponent() == 100
        finally:
            bridge.close()
            tm.close()
            agent.close()

    asyncio.run(main())


def test_camera_subcommand_parses_and_runs_in_process():
    import argparse

    from sim_bridge.cli import add_camera_subcommand

    parser = argparse.ArgumentParser(prog="sim-bridge")
    add_camera_subcommand(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(
        [
            "camera",
            "--scenario",
            "figure_eight",
            "--telemetry",
            "udpin://127.0.0.1:0",
            "--target-out",
            "",
            "--duration",
            "0.3",
            "--seed",
            "5",
        ]
    )
    assert args.command == "camera" and args.duration == 0.3
    assert args.func(args) == 0  # runs 0.3 s of bridge time with nobody talking, then stops


# --- against the real emulator: sim-bridge runner with its camera disabled --------------------
def _nocam_scenario() -> Scenario:
    d = math.degrees
    sc = validate(
        Scenario,
        {
            "vehicles": {
                "items": [
                    # 1 and 2 look at the target (slightly off-centre); 3 looks away from it
                    {"system_id": 1, "north_m": -100.0, "east_m": 0.0, "heading_deg": 4.0},
                    {"system_id": 2, "north_m": 0.0, "east_m": 80.0, "heading_deg": -95.0},
                    {"system_id": 3, "north_m": 0.0, "east_m": -90.0, "heading_deg": -90.0},
                ],
                "altitude_m": 50.0,
                "gimbal_pitch_deg": -d(math.atan2(50.0, 95.0)),
            },
            "camera": {"enabled": False},
            "target": {"motion": {"kind": "line", "start_ned_m": [3.0, -2.0, 0.0], "speed_m_s": 0.0}},
        },
    )
    assert isinstance(sc, Scenario)
    return sc


def test_bridge_against_sim_runner_with_camera_disabled():
    from sim_bridge.ports import PortPlan
    from sim_bridge.runner import RunnerConfig, SimRunner
    from tests.ports import free_udp_ports

    async def main():
        sc = _nocam_scenario()
        base = free_udp_ports(3)[0]
        agents = {sid: await MavlinkEndpoint.open(("127.0.0.1", base + sid - 1)) for sid in (1, 2, 3)}
        bridge = CameraBridge(
            sc, telemetry_urls=["udpin://127.0.0.1:0"], agent_base_port=base, target_url=None
        )
        await bridge.start()
        ports = PortPlan(
            base_port=base,
            gcs_port=bridge.telemetry_addresses[0][1],
            local_port_base=0,
            gcs_local_port_base=0,
        )
        stop = asyncio.Event()
        bridge_task = asyncio.create_task(bridge.run(duration_s=60.0, stop=stop))
        try:
            async with SimRunner(RunnerConfig(scenario=sc, ports=ports, duration_s=60.0)) as sim:
                assert sim.camera is None  # the emulator's own camera is off
                cam = sc.camera.intrinsics.model()
                box = (sc.camera.box.length_m, sc.camera.box.width_m, sc.camera.box.height_m)
                for sid in (1, 2):
                    for _ in range(3):  # a few frames each, every one consistent with the pinhole model
                        msg = await agents[sid].recv_match(
                            lambda m: m.get_type() == "CAMERA_TRACKING_IMAGE_STATUS", timeout_s=10.0
                        )
                        assert msg.get_srcSystem() == sid and msg.get_srcComponent() == 100
                        i = sim.system_ids.index(sid)
                        f = sim.fleet
                        proj = project_box(
                            cam,
                            f.pos_ned_m[i : i + 1],
                            f.gimbal_yaw_rad[i : i + 1],
                            f.gimbal_pitch_rad[i : i + 1],
                            np.array([3.0, -2.0, 0.0]),
                            0.0,
                            box,
                        )
                        assert proj.valid[0]
                        top = cam.from_unit([msg.rec_top_x, msg.rec_top_y])
                        bottom = cam.from_unit([msg.rec_bottom_x, msg.rec_bottom_y])
                        # the bridge saw the pose through GLOBAL_POSITION_INT and the gimbal quaternion
                        np.testing.assert_allclose(cam.box_centre(top, bottom), proj.centre_px[0], atol=0.5)
                # vehicle 3 looks away: its agent hears its telemetry but never a tracking message
                seen = []
                while True:
                    try:
                        m, _ = await agents[3].recv(timeout_s=0.0 if seen else 5.0)
                    except LinkTimeout:  # the queue is drained
                        break
                    seen.append(m.get_type())
                assert "HEARTBEAT" in seen or "ATTITUDE" in seen
                assert "CAMERA_TRACKING_IMAGE_STATUS" not in seen
                assert bridge.vehicles[3].pos_from_global and bridge.vehicles[3].sent == 0
        finally:
            stop.set()
            await bridge_task
            for ep in agents.values():
                ep.close()

    asyncio.run(main())


def test_bridge_against_a_second_sim_bridge_process(tmp_path):
    """`sim-bridge run` in its own process with camera.enabled false; the bridge serves its camera."""
    import os
    import subprocess
    import sys

    import yaml

    from tests.ports import free_udp_ports

    sc = _nocam_scenario()
    path = tmp_path / "nocam.yaml"
    path.write_text(yaml.safe_dump(sc.model_dump(mode="json")))

    async def main():
        base = free_udp_ports(3)[0]
        agent = await MavlinkEndpoint.open(("127.0.0.1", base))
        bridge = CameraBridge(
            sc, telemetry_urls=["udpin://127.0.0.1:0"], agent_base_port=base, target_url=None
        )
        await bridge.start()
        gcs = bridge.telemetry_addresses[0][1]
        cmd = [
            sys.executable,
            "-m",
            "sim_bridge.cli",
            "run",
            "--scenario",
            str(path),
            "--base-port",
            str(base),
            "--gcs-port",
            str(gcs),
            "--local-port-base",
            "0",
            "--gcs-local-port-base",
            "0",
            "--duration",
            "30",
            "--no-status",
        ]
        proc = subprocess.Popen(
            cmd,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        stop = asyncio.Event()
        task = asyncio.create_task(bridge.run(duration_s=40.0, stop=stop))
        try:
            msg = await agent.recv_match(
                lambda m: m.get_type() == "CAMERA_TRACKING_IMAGE_STATUS", timeout_s=20.0
            )
            assert msg.get_srcSystem() == 1 and msg.get_srcComponent() == 100
            assert (
                0.0 < msg.rec_top_x < msg.rec_bottom_x < 1.0 and 0.0 < msg.rec_top_y < msg.rec_bottom_y < 1.0
            )
            assert bridge.vehicles[1].pos_from_global
        finally:
            proc.terminate()
            try:
                _, err = proc.communicate(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                _, err = proc.communicate()
            stop.set()
            await task
            agent.close()
        assert proc.returncode in (0, -15), err.decode()[-2000:]

    asyncio.run(main())


def test_bridge_renders_frames_for_external_autopilots():
    from sim_bridge.sensors.render import detect_red_target
    from swarm_ctl.wire.frames import FrameReceiver

    rx = FrameReceiver(0)

    async def main():
        data = _scenario().model_dump(mode="json")
        data["camera"].update(render=True, render_rate_hz=10.0, render_port=rx.port)
        sc = validate(Scenario, data)
        agent = await MavlinkEndpoint.open(("127.0.0.1", 0))
        bridge = CameraBridge(
            sc,
            telemetry_urls=["udpin://127.0.0.1:0"],
            agent_ports={1: agent.local_address[1]},
            target_url=None,
        )
        await bridge.start()
        stop = asyncio.Event()
        tasks = [
            asyncio.create_task(bridge.run(duration_s=30.0, stop=stop)),
            asyncio.create_task(
                _scripted_autopilot(sc, bridge.telemetry_addresses[0], stop, {1: True, 2: True})
            ),
        ]
        try:
            loop = asyncio.get_running_loop()
            frame = await loop.run_in_executor(None, rx.recv, 10.0)
            yaw, pitch = _camera_pose(frame.sysid)
            proj = project_box(
                sc.camera.intrinsics.model(), VEHICLES[frame.sysid][None], [yaw], [pitch], TARGET_NED, 0.0
            )
            bb = detect_red_target(frame.image)
            assert bb is not None
            np.testing.assert_allclose((bb[0] + bb[1]) / 2, proj.centre_px[0], atol=1.5)
        finally:
            stop.set()
            await asyncio.gather(*tasks)
            agent.close()

    try:
        asyncio.run(main())
    finally:
        rx.close()


def test_the_gimbal_device_gets_its_own_link_or_the_combination_is_refused():
    """``--gimbal-device`` beside ``--telemetry-base-port`` is refused with the reason (the device on PX4's
    4 kB/s payload link starved the swarm's centring ≈ 10×); with ``--gimbal-base-port`` the device
    talks on its own link: its HEARTBEAT (MAV_TYPE_GIMBAL) arrives there, as component 154 of vehicle 1
    (before the vehicle's telemetry arrives it has no attitude to report)."""
    import subprocess
    import sys
    import time

    from tests.ports import free_udp_ports

    tel_port, gimbal_port = free_udp_ports(2)
    cmd = [sys.executable, "-m", "sim_bridge.cli", "camera", "--vehicles", "1",
           "--telemetry-base-port", str(tel_port), "--target-out", ""]
    refused = subprocess.run([*cmd, "--gimbal-device", "--duration", "1"], capture_output=True, text=True,
                             timeout=60)
    assert refused.returncode == 2
    assert "--gimbal-base-port" in refused.stderr and "own link" in refused.stderr, refused.stderr
    alone = subprocess.run([*cmd, "--gimbal-base-port", str(gimbal_port), "--duration", "1"],
                           capture_output=True, text=True, timeout=60)
    assert alone.returncode == 2 and "needs --gimbal-device" in alone.stderr, alone.stderr

    gimbal = mavutil.mavlink_connection(f"udpin:127.0.0.1:{gimbal_port}", source_system=1, source_component=1)
    proc = subprocess.Popen([*cmd, "--gimbal-device", "--gimbal-base-port", str(gimbal_port),
                             "--duration", "30"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        hb = None
        t_end = time.monotonic() + 20
        while time.monotonic() < t_end and hb is None:
            msg = gimbal.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
            if msg is not None and msg.get_srcSystem() == 1 and msg.get_srcComponent() == 154:
                hb = msg
        assert hb is not None and hb.type == mavlink.MAV_TYPE_GIMBAL, "no gimbal device on its own link"
    finally:
        proc.terminate()
        proc.wait(10)
        gimbal.close()
