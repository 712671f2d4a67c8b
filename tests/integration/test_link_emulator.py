"""VehicleLink against SIM's PX4 emulator (sim_bridge.runner) over real loopback UDP.

The link binds ``udpin://127.0.0.1:0`` first; the emulator then sends vehicle i's offboard link
to that port (``PortPlan(base_port=...)``) from an ephemeral local port, GCS links off. The
emulator runs at ``SPEED`` × real time, so its 1 Hz HEARTBEAT, 10 s auto-disarm etc. are
compressed accordingly; the link's deadlines are host time (conservative).
"""

from __future__ import annotations

import asyncio
import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

pytest.importorskip("sim_bridge.runner", reason="SIM's emulator runner not available")

from sim_bridge.ports import PortPlan  # noqa: E402
from sim_bridge.runner import RunnerConfig, SimRunner  # noqa: E402
from sim_bridge.scenario import Scenario, VehiclesConfig, VehicleSpec  # noqa: E402
from swarm_ctl.errors import CommandError, LinkTimeout
from swarm_ctl.link import LinkConfig, VehicleLink
from swarm_ctl.link.command import CommandTimeout
from swarm_ctl.link.core import DuplicateSystemId
from swarm_ctl.link.offboard import SetpointStreamError
from swarm_ctl.wire.px4_modes import FlightMode
from tests.integration.test_link_scripted import _until, run_async

SPEED = 4.0
SYSID = 1


def _scenario(sysid: int = SYSID, start_state: str = "ground") -> Scenario:
    return Scenario(vehicles=VehiclesConfig(items=(VehicleSpec(system_id=sysid, start_state=start_state),)))


def _runner(link: VehicleLink, scenario: Scenario | None = None, speed: float = SPEED) -> SimRunner:
    port = link.endpoint.local_address[1]
    return SimRunner(RunnerConfig(scenario=scenario or _scenario(), speed=speed,
                                  ports=PortPlan(base_port=port, gcs_port=0, local_port_base=0,
                                                 gcs_local_port_base=0)))


async def _stream(link: VehicleLink, vel_ned_m_s, rate_hz: float = 20.0) -> None:
    loop = asyncio.get_running_loop()
    next_t = loop.time()
    while True:
        link.send_velocity_ned(np.asarray(vel_ned_m_s(), float), 0.0)
        next_t += 1.0 / rate_hz
        await asyncio.sleep(max(0.0, next_t - loop.time()))


@run_async(40.0)
async def test_full_flight_against_emulator():
    """connect → wait_ready → arm → takeoff → HOLD → stream + OFFBOARD → velocity moves it → land → disarm."""
    cmd_vel = [np.zeros(3)]
    async with VehicleLink("udpin://127.0.0.1:0", SYSID) as link:
        async with _runner(link, speed=2 * SPEED):
            st = await link.wait_ready(timeout_s=10.0)
            assert st.home is not None and st.on_ground and st.armed is False
            assert link.link_alive and st.time_boot_ms is not None
            await link.set_message_interval("LOCAL_POSITION_NED", 50.0)

            await link.arm()
            assert link.state.armed
            await link.takeoff(6.0)
            await link.wait_for(lambda s: (s.altitude_above_home_m or 0.0) > 5.5, 20.0, "6 m above home")
            await link.wait_for(lambda s: s.mode is FlightMode.HOLD, 10.0, "HOLD after takeoff")
            # no RC: PX4 ACKs POSCTL ACCEPTED (MAVLink layer), then the commander refuses it
            with pytest.raises(CommandError) as exc:
                await link.set_mode(FlightMode.POSITION)
            assert exc.value.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
            await link.hold()

            with pytest.raises(SetpointStreamError):
                await link.start_offboard()
            stream = asyncio.create_task(_stream(link, lambda: cmd_vel[0], rate_hz=40.0))
            try:
                await _until(link.setpoint_stream_ok, 3.0)
                await link.start_offboard()
                assert link.state.mode is FlightMode.OFFBOARD
                north0 = float(link.state.pos_ned_m[0])
                cmd_vel[0] = np.array([2.0, 0.0, 0.0])
                await link.wait_for(lambda s: s.pos_ned_m[0] - north0 > 3.0, 10.0, "3 m north under offboard")
                assert link.state.vel_ned_m_s[0] > 0.5
                link.send_gimbal_pitch_yaw(-0.6, math.nan)
                await link.wait_for(lambda s: s.gimbal_pitch_rad is not None
                                    and abs(s.gimbal_pitch_rad + 0.6) < 0.05, 5.0, "gimbal at -0.6 rad")
                cmd_vel[0] = np.zeros(3)
                await link.land()
            finally:
                stream.cancel()
            await link.wait_for(lambda s: s.on_ground and s.armed is False, 30.0, "landed and disarmed")
            assert link.state.time_scale > 1.5  # the emulator runs at SPEED x real time


@run_async(20.0)
async def test_camera_tracking_subscription_and_gimbal_pointing():
    """An airborne vehicle 60 m north of the target at 50 m points its gimbal at it and receives
    CAMERA_TRACKING_IMAGE_STATUS from its camera component 100."""
    scenario = Scenario(vehicles=VehiclesConfig(items=(
        VehicleSpec(system_id=SYSID, north_m=60.0, heading_deg=180.0, start_state="airborne_hold",
                    altitude_m=50.0),)))
    async with VehicleLink("udpin://127.0.0.1:0", SYSID) as link:
        async with _runner(link, scenario):
            st = await link.wait_ready(timeout_s=10.0)
            assert st.armed and st.mode is FlightMode.HOLD and not st.on_ground
            pitch = -math.atan2(50.0, 60.0)
            with link.subscribe("CAMERA_TRACKING_IMAGE_STATUS", component=link.camera_component_id) as sub:
                link.send_gimbal_pitch_yaw(pitch, math.pi)
                msg = await sub.get(timeout_s=5.0)
                assert msg.get_srcComponent() == mavlink.MAV_COMP_ID_CAMERA
                assert msg.tracking_status == mavlink.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE
            await link.wait_for(lambda s: s.gimbal_pitch_rad is not None
                                and abs(s.gimbal_pitch_rad - pitch) < 0.05
                                and abs(abs(s.gimbal_yaw_rad) - math.pi) < 0.05,
                                5.0, "gimbal pointing at target")


@run_async(20.0)
async def test_rearm_after_auto_disarm_on_the_ground():
    async with VehicleLink("udpin://127.0.0.1:0", SYSID) as link:
        async with _runner(link, speed=2 * SPEED):
            await link.wait_ready(timeout_s=10.0)
            await link.arm()
            # PX4 disarms ~10 s (sim) after arming on the ground; takeoff() re-arms first
            await link.wait_for(lambda s: s.armed is False, 10.0, "auto-disarm")
            await link.takeoff(5.0)
            await link.wait_for(lambda s: (s.altitude_above_home_m or 0.0) > 4.0, 20.0, "5 m above home")


@run_async(20.0)
async def test_duplicate_system_id_two_emulators():
    async with VehicleLink("udpin://127.0.0.1:0", SYSID) as link:
        async with _runner(link):
            await link.wait_ready(timeout_s=10.0)
            async with _runner(link):
                with pytest.raises(DuplicateSystemId) as exc:
                    await link.wait_for(lambda s: False, 10.0, "the duplicate to be noticed")
            assert exc.value.system_id == SYSID and exc.value.addresses[0] != exc.value.addresses[1]
            with pytest.raises(DuplicateSystemId):
                await link.arm()


@run_async(10.0)
async def test_unreachable_vehicle_gives_link_timeout_after_deadline():
    cfg = LinkConfig(ack_timeout_s=0.1)
    async with VehicleLink("udpin://127.0.0.1:0", SYSID) as sink:  # a port that never answers
        port = sink.endpoint.local_address[1]
        async with VehicleLink(f"udpout://127.0.0.1:{port}", SYSID, config=cfg) as link:
            t0 = link.now_s()
            with pytest.raises(CommandTimeout):
                await link.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,), timeout_s=1.0)
            assert link.now_s() - t0 >= 1.0 - 1e-3
            with pytest.raises(LinkTimeout) as exc:
                await link.wait_ready(timeout_s=0.5)
            assert "heartbeat" in str(exc.value)


@run_async(20.0)
async def test_read_params_gets_the_failsafe_values_and_nothing_for_an_unknown_name():
    """PARAM_REQUEST_READ by name: REAL32 and byte-wise INT32 values; an unknown name gets no answer
    (as PX4), so it is simply missing from the result after the timeout."""
    async with VehicleLink("udpin://127.0.0.1:0", SYSID) as link:
        async with _runner(link):
            await link.wait_ready(timeout_s=10.0)
            got = await link.read_params(["COM_OF_LOSS_T", "COM_OBL_RC_ACT", "NO_SUCH_PARAM"], timeout_s=2.0)
    assert got == {"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 0}
    assert isinstance(got["COM_OBL_RC_ACT"], int)


@run_async(20.0)
async def test_udpout_with_bind_sends_from_that_port_and_again_after_a_restart():
    """``udpout://…?bind=P``: the link's local port is P, and a second link on the same URL after the
    first closed binds P again (the same peer for an autopilot that latched it)."""
    from tests.ports import free_udp_ports

    remote, bind = free_udp_ports(2)
    for _ in range(2):
        async with VehicleLink(f"udpout://127.0.0.1:{remote}?bind={bind}", SYSID) as link:
            assert link.endpoint.local_address == ("127.0.0.1", bind)
