"""The MAVSDK backend (``--link mavsdk``) against the scripted PX4 peer over real loopback UDP.

Same API, same behaviours as the pymavlink backend; MAVSDK needs a concrete port, so the test
reserves one (bind port 0, read it, release it) just before MAVSDK binds it.
"""

from __future__ import annotations

import asyncio
import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from swarm_ctl.errors import CommandError, LinkError
from swarm_ctl.link import VehicleLink, open_vehicle_link
from swarm_ctl.link.codec import VELOCITY_YAW_RATE_TYPE_MASK
from swarm_ctl.link.mavsdk_backend import (
    MavsdkVehicleLink,
    from_mavsdk_message,
    to_mavsdk_fields,
)
from swarm_ctl.wire.px4_modes import FlightMode
from tests.integration.test_link_scripted import FAST, SYSID, ScriptedPX4, _stream, _until, run_async
from tests.ports import free_udp_ports

pytest.importorskip("mavsdk.asyncio")




def test_json_round_trip_keeps_nan_and_ids():
    msg = mavlink.MAVLink_gimbal_manager_set_pitchyaw_message(7, 1, 16, 0, -0.5, math.nan, math.nan, 0.25)
    back = from_mavsdk_message("GIMBAL_MANAGER_SET_PITCHYAW", to_mavsdk_fields(msg), 9, 191)
    assert back.get_srcSystem() == 9 and back.get_srcComponent() == 191
    assert back.pitch == -0.5 and math.isnan(back.yaw) and back.yaw_rate == 0.25
    assert from_mavsdk_message("NO_SUCH_MESSAGE", "{}", 1, 1) is None
    assert isinstance(open_vehicle_link("udpin://127.0.0.1:14999", 1), VehicleLink)
    with pytest.raises(ValueError):
        open_vehicle_link("udpin://127.0.0.1:14999", 1, backend="grpc")


@run_async(20.0)
async def test_mavsdk_backend_flies_the_scripted_peer():
    port = free_udp_ports(1)[0]
    link = await MavsdkVehicleLink(f"udpin://127.0.0.1:{port}", SYSID, config=FAST).start()
    peer = await ScriptedPX4(mode=FlightMode.LAND).start(("127.0.0.1", port))
    stream = None
    try:
        st = await link.wait_ready(timeout_s=8.0)
        assert st.home is not None and st.mode is FlightMode.LAND
        await link.wait_for(lambda s: bool(peer.received_heartbeats), 3.0, "MAVSDK heartbeat at the peer")
        hb = peer.received_heartbeats[0]
        assert (hb.get_srcSystem(), hb.get_srcComponent()) == (SYSID, 191)
        assert hb.type == mavlink.MAV_TYPE_ONBOARD_CONTROLLER
        await link.arm()  # LAND on the ground -> HOLD first
        assert link.state.armed and link.state.mode is FlightMode.HOLD
        with pytest.raises(CommandError):
            await link.set_message_interval("HEARTBEAT", 1.0)
        stream = asyncio.create_task(_stream(link, vel=(0.5, 0.0, 0.0)))
        await _until(link.setpoint_stream_ok, 3.0)
        await link.start_offboard()
        assert link.state.mode is FlightMode.OFFBOARD
        sp = peer.setpoints[-1]
        assert sp.type_mask == VELOCITY_YAW_RATE_TYPE_MASK and sp.vx == pytest.approx(0.5)
        link.send_gimbal_pitch_yaw(-0.6, math.nan)
        await link.wait_for(lambda s: bool(peer.gimbal), 2.0, "gimbal command at the peer")
        assert peer.gimbal[0].pitch == pytest.approx(-0.6) and math.isnan(peer.gimbal[0].yaw)
        with pytest.raises(ValueError):
            link.send_velocity_ned(np.array([math.nan, 0.0, 0.0]), 0.0)
    finally:
        if stream is not None:
            stream.cancel()
        peer.stop()
        await link.close()


@run_async()
async def test_mavsdk_backend_refuses_port_zero():
    with pytest.raises(LinkError):
        await MavsdkVehicleLink("udpin://127.0.0.1:0", SYSID).start()


@run_async(30.0)
async def test_mavsdk_backend_flies_the_emulator():
    runner_mod = pytest.importorskip("sim_bridge.runner", reason="SIM's emulator runner not available")
    from sim_bridge.ports import PortPlan
    from sim_bridge.scenario import Scenario, VehiclesConfig, VehicleSpec

    port = free_udp_ports(1)[0]
    scenario = Scenario(vehicles=VehiclesConfig(items=(VehicleSpec(system_id=1, start_state="ground"),)))
    # 8x real time: the lean stream set (PX4's full set would be ~6400 msg/s here, a rate no real-time
    # PX4 sends; at it the MAVSDK backend's Python callbacks fell behind and a COMMAND_ACK came late)
    cfg = runner_mod.RunnerConfig(scenario=scenario, speed=8.0, streams="lean", ports=PortPlan(
        base_port=port, gcs_port=0, local_port_base=0, gcs_local_port_base=0))
    cmd_vel = [np.zeros(3)]

    async def stream() -> None:
        while True:
            link.send_velocity_ned(cmd_vel[0], 0.0)
            await asyncio.sleep(0.025)

    async with MavsdkVehicleLink(f"udpin://127.0.0.1:{port}", 1) as link:
        async with runner_mod.SimRunner(cfg):
            await link.wait_ready(timeout_s=10.0)
            # parameters over MAVSDK's mavlink_direct too (the agent's failsafe check at start)
            assert await link.read_params(["COM_OF_LOSS_T", "COM_OBL_RC_ACT"]) == {
                "COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 0}
            await link.arm()
            await link.takeoff(5.0)
            await link.wait_for(lambda s: (s.altitude_above_home_m or 0.0) > 4.5, 20.0, "5 m above home")
            task = asyncio.create_task(stream())
            try:
                await _until(link.setpoint_stream_ok, 3.0)
                await link.start_offboard()
                north0 = float(link.state.pos_ned_m[0])
                cmd_vel[0] = np.array([2.0, 0.0, 0.0])
                await link.wait_for(lambda s: s.pos_ned_m[0] - north0 > 2.0, 10.0, "2 m north")
                await link.land()
            finally:
                task.cancel()
            await link.wait_for(lambda s: s.on_ground and s.armed is False, 30.0, "landed and disarmed")
