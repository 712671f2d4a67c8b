"""The emulator's PX4 contract, driven by a plain pymavlink client over real loopback UDP.

Covers the whole flight with raw MAVLink (discover, arm, takeoff, offboard velocity, land, disarm),
the offboard rules (refused without a stream, loss failsafe after COM_OF_LOSS_T, automatic return),
the parameter protocol, SET_MESSAGE_INTERVAL measured on the wire, command results, bad setpoints.
Simulated time is read from the vehicle's own ``time_boot_ms`` (the rule for clients at ``--speed``).
"""

from __future__ import annotations

import asyncio
import contextlib
import math

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as M

from sim_bridge.autopilot import params as P
from sim_bridge.ports import PortPlan
from sim_bridge.runner import RunnerConfig, SimRunner
from sim_bridge.scenario import Scenario, resolve_scenario, with_vehicle_count
from swarm_ctl.config import validate
from swarm_ctl.errors import ConfigError
from swarm_ctl.wire.udp import MavlinkEndpoint
from tests.ports import free_udp_ports
from tests.support import run_async

SPEED = 5.0
OFFBOARD_MODE = mavutil.px4_map["OFFBOARD"]
HOLD_MODE = mavutil.px4_map["LOITER"]
VEL_YAWRATE = 0x05C7



def main_mode(hb) -> int:
    return (hb.custom_mode >> 16) & 0xFF


def sub_mode(hb) -> int:
    return (hb.custom_mode >> 24) & 0xFF


def is_mode(hb, px4_map_entry) -> bool:
    return main_mode(hb) == px4_map_entry[1] and sub_mode(hb) == px4_map_entry[2]


class Client:
    """A minimal GCS/offboard client: pymavlink codec over :class:`MavlinkEndpoint`, waits with deadlines."""

    def __init__(self) -> None:
        self.ep: MavlinkEndpoint | None = None
        self.latest: dict[str, object] = {}
        self.received: list = []
        self._waiters: list[tuple] = []
        self.record = False
        self._stream: asyncio.Task | None = None

    async def open(self, port: int) -> Client:
        self.ep = await MavlinkEndpoint.open(("127.0.0.1", port), on_message=self._on)
        return self

    def _on(self, msg, addr) -> None:
        comp = msg.get_srcComponent()
        self.latest[msg.get_type() if comp == 1 else f"{msg.get_type()}@{comp}"] = msg
        if self.record:
            self.received.append(msg)
        for w in list(self._waiters):
            pred, fut = w
            if not fut.done() and pred(msg):
                fut.set_result(msg)

    async def wait(self, pred, timeout_s: float = 5.0):
        fut = asyncio.get_running_loop().create_future()
        w = (pred, fut)
        self._waiters.append(w)
        try:
            async with asyncio.timeout(timeout_s):
                return await fut
        finally:
            self._waiters.remove(w)

    async def wait_type(self, mtype: str, pred=lambda m: True, timeout_s: float = 5.0, comp: int = 1):
        """Next ``mtype`` from component ``comp`` (1 = autopilot) satisfying ``pred``."""
        return await self.wait(
            lambda m: m.get_type() == mtype and m.get_srcComponent() == comp and pred(m), timeout_s
        )

    def send(self, msg) -> None:
        self.ep.send(msg, 255, 190)

    def cmd(self, command: int, *params: float, comp: int = 1) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.send(M.MAVLink_command_long_message(1, comp, command, 0, *p))

    async def command(self, command: int, *params: float, comp: int = 1, n_acks: int = 1) -> list[int]:
        """Send, and return the results of the first ``n_acks`` COMMAND_ACKs for it."""
        results: list[int] = []
        done = asyncio.get_running_loop().create_future()

        def pred(m):
            if m.get_type() == "COMMAND_ACK" and m.command == command:
                results.append(m.result)
                return len(results) >= n_acks
            return False

        fut_task = asyncio.ensure_future(self.wait(pred, 5.0))
        await asyncio.sleep(0)
        self.cmd(command, *params, comp=comp)
        await fut_task
        done.cancel()
        return results

    async def set_mode(self, entry) -> list[int]:
        return await self.command(M.MAV_CMD_DO_SET_MODE, entry[0], entry[1], entry[2], n_acks=2)

    def setpoint(
        self, vx=0.0, vy=0.0, vz=0.0, yaw_rate=0.0, mask=VEL_YAWRATE, frame=M.MAV_FRAME_LOCAL_NED, **kw
    ):
        f = dict(x=0.0, y=0.0, z=0.0, yaw=0.0)
        f.update(kw)
        self.send(
            M.MAVLink_set_position_target_local_ned_message(
                0, 1, 1, frame, mask, f["x"], f["y"], f["z"], vx, vy, vz, 0.0, 0.0, 0.0, f["yaw"], yaw_rate
            )
        )

    def start_stream(self, rate_hz: float = 20.0, **sp) -> None:
        """Stream setpoints at ``rate_hz`` of simulated time (like MAVSDK's 20 Hz resend)."""
        self.stop_stream()

        async def loop():
            while True:
                self.setpoint(**sp)
                await asyncio.sleep(1.0 / (rate_hz * SPEED))

        self._stream = asyncio.ensure_future(loop())

    def stop_stream(self) -> None:
        if self._stream is not None:
            self._stream.cancel()
            self._stream = None

    async def param_set(self, name: str, value: float, ptype: int):
        self.send(M.MAVLink_param_set_message(1, 1, name.encode(), P.encode_bytewise(value, ptype), ptype))
        return await self.wait_type("PARAM_VALUE", lambda m: m.param_id == name)

    def close(self) -> None:
        self.stop_stream()
        if self.ep is not None:
            self.ep.close()


@contextlib.asynccontextmanager
async def emulator(scenario: Scenario, n_clients: int = 1, speed: float = SPEED, **cfg):
    """Clients bound first (udpin), then the emulator on their ports; both torn down afterwards."""
    base = free_udp_ports(scenario.vehicles.n)[0]
    clients = [await Client().open(base + k) for k in range(n_clients)]
    rc = RunnerConfig(
        scenario=scenario,
        speed=speed,
        ports=PortPlan(base_port=base, gcs_port=0, local_port_base=0, gcs_local_port_base=0),
        **cfg,
    )
    try:
        async with SimRunner(rc) as sim:
            await clients[0].wait_type("HEARTBEAT", timeout_s=5.0)
            yield sim, clients
    finally:
        for c in clients:
            c.close()


def ground(n: int = 1) -> Scenario:
    return with_vehicle_count(resolve_scenario("ground_start"), n)


def airborne(n: int = 1) -> Scenario:
    return with_vehicle_count(resolve_scenario("paper"), n)


async def sim_elapsed(c: Client, seconds: float) -> None:
    """Wait until ``seconds`` of the vehicle's own time (time_boot_ms) have passed."""
    t0 = (await c.wait_type("LOCAL_POSITION_NED")).time_boot_ms
    await c.wait_type("LOCAL_POSITION_NED", lambda m: m.time_boot_ms >= t0 + seconds * 1000, timeout_s=10.0)


async def ready_to_arm(c: Client) -> None:
    await c.wait_type(
        "SYS_STATUS",
        lambda m: m.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK,
        timeout_s=5.0,
    )


async def enter_offboard(c: Client) -> list[int]:
    """Stream, request OFFBOARD until the HEARTBEAT confirms it (the robust recipe); returns last ACKs."""
    for _ in range(10):
        acks = await c.set_mode(OFFBOARD_MODE)
        with contextlib.suppress(TimeoutError):
            await c.wait_type("HEARTBEAT", lambda m: is_mode(m, OFFBOARD_MODE), timeout_s=0.3)
            return acks
    raise AssertionError("OFFBOARD never confirmed")


# ----------------------------------------------------------------------------------------------
@pytest.mark.timeout(60)
@run_async(50.0)
async def test_pymavlink_full_flight():
    async with emulator(ground(1)) as (sim, (c,)):
        hb = c.latest["HEARTBEAT"]
        assert hb.type == M.MAV_TYPE_QUADROTOR and hb.autopilot == M.MAV_AUTOPILOT_PX4
        assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
        # REQUEST_MESSAGE: the message first, then the ACK
        c.record = True
        assert await c.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == [
            M.MAV_RESULT_ACCEPTED
        ]
        kinds = [m.get_type() for m in c.received if m.get_type() in ("AUTOPILOT_VERSION", "COMMAND_ACK")]
        assert kinds[:2] == ["AUTOPILOT_VERSION", "COMMAND_ACK"]
        assert c.latest["AUTOPILOT_VERSION"].capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        c.record = False
        lpn = await c.wait_type("LOCAL_POSITION_NED")
        assert abs(lpn.z) < 0.1

        await ready_to_arm(c)
        assert await c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == [M.MAV_RESULT_ACCEPTED]
        await c.wait_type("HEARTBEAT", lambda m: m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
        assert await c.command(M.MAV_CMD_NAV_TAKEOFF, *([math.nan] * 7)) == [M.MAV_RESULT_ACCEPTED]
        await c.wait_type("HEARTBEAT", lambda m: is_mode(m, mavutil.px4_map["TAKEOFF"]))
        await c.wait_type("HEARTBEAT", lambda m: is_mode(m, HOLD_MODE), timeout_s=10.0)
        # PX4 (measured): HOLD within NAV_MC_ALT_RAD (0.8 m) of MIS_TAKEOFF_ALT (2.5 m), then it settles
        assert 1.6 < -c.latest["LOCAL_POSITION_NED"].z < 2.8
        await sim_elapsed(c, 2.0)
        alt = -c.latest["LOCAL_POSITION_NED"].z
        assert 2.3 < alt < 2.7, alt

        c.start_stream(vx=2.0)
        acks = await enter_offboard(c)
        assert acks == [M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_ACCEPTED]  # PX4's double ACK
        x0 = c.latest["LOCAL_POSITION_NED"].x
        moving = await c.wait_type("LOCAL_POSITION_NED", lambda m: m.x - x0 > 3.0, timeout_s=5.0)
        assert moving.vx > 0.5 and abs(moving.y) < 0.5

        assert (await c.set_mode(HOLD_MODE))[-1] == M.MAV_RESULT_ACCEPTED
        c.stop_stream()
        assert await c.command(M.MAV_CMD_NAV_LAND) == [M.MAV_RESULT_ACCEPTED]
        await c.wait_type(
            "EXTENDED_SYS_STATE", lambda m: m.landed_state == M.MAV_LANDED_STATE_ON_GROUND, timeout_s=10.0
        )
        await c.wait_type("STATUSTEXT", lambda m: "Disarmed by landing" in str(m.text), timeout_s=5.0)
        hb = await c.wait_type("HEARTBEAT")
        # PX4 (measured): after the disarm, the last requested mode that allows arming (HOLD here)
        assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED and is_mode(hb, HOLD_MODE)
        # arming in LAND is refused; HOLD first
        assert (await c.set_mode(mavutil.px4_map["LAND"]))[-1] == M.MAV_RESULT_ACCEPTED
        assert await c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == [M.MAV_RESULT_TEMPORARILY_REJECTED]
        assert (await c.set_mode(HOLD_MODE))[-1] == M.MAV_RESULT_ACCEPTED
        assert await c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == [M.MAV_RESULT_ACCEPTED]
        assert await c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == [M.MAV_RESULT_ACCEPTED]


@pytest.mark.timeout(30)
@run_async(25.0)
async def test_offboard_refused_without_setpoint_stream():
    async with emulator(airborne(1)) as (sim, (c,)):
        await c.wait_type("HEARTBEAT", lambda m: m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
        assert await c.set_mode(OFFBOARD_MODE) == [M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_TEMPORARILY_REJECTED]
        # PX4 (measured): a setpoint is current for COM_OF_LOSS_T (1 s); one older than that: refused
        c.setpoint()
        await sim_elapsed(c, 1.3)
        assert (await c.set_mode(OFFBOARD_MODE))[-1] == M.MAV_RESULT_TEMPORARILY_REJECTED
        assert is_mode(c.latest["HEARTBEAT"], HOLD_MODE)
        # bad setpoints do not count as a stream: inf, acceleration alone, unsupported frame
        # (PX4, measured: NaN in *one* axis is accepted and keeps OFFBOARD)
        c.stop_stream()
        c.start_stream(vx=math.inf)
        await sim_elapsed(c, 1.5)
        c.start_stream(mask=0x0C3F)  # acceleration only (not modelled: refused)
        c.setpoint(frame=M.MAV_FRAME_GLOBAL_INT)
        await sim_elapsed(c, 1.5)
        assert (await c.set_mode(OFFBOARD_MODE))[-1] == M.MAV_RESULT_TEMPORARILY_REJECTED
        faults = sim.vehicles[0].faults.counts
        assert faults["non-finite setpoint"] > 0 and faults["unsupported setpoint type_mask"] > 0
        assert faults["unsupported setpoint frame"] == 1
        # one current setpoint is enough (MAVSDK's set_velocity_ned + start()): accepted at once
        c.setpoint()
        assert await c.set_mode(OFFBOARD_MODE) == [M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_ACCEPTED]
        c.start_stream()
        await c.wait_type("HEARTBEAT", lambda m: is_mode(m, OFFBOARD_MODE))


@pytest.mark.timeout(30)
@run_async(25.0)
async def test_disarmed_offboard_accepted_then_arming_refused():
    async with emulator(ground(1)) as (sim, (c,)):
        await ready_to_arm(c)
        assert await c.set_mode(OFFBOARD_MODE) == [M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_ACCEPTED]
        await c.wait_type("HEARTBEAT", lambda m: is_mode(m, OFFBOARD_MODE))
        assert await c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == [M.MAV_RESULT_TEMPORARILY_REJECTED]
        # forced arming bypasses the checks (param2 = 21196)
        assert await c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196) == [M.MAV_RESULT_ACCEPTED]


@pytest.mark.timeout(40)
@run_async(35.0)
async def test_offboard_loss_failsafe_after_com_of_loss_t_and_return():
    async with emulator(airborne(1)) as (sim, (c,)):
        v = await c.param_set("COM_OF_LOSS_T", 1.5, P.REAL32)
        assert v.param_value == pytest.approx(1.5)
        v = await c.param_set("COM_OBL_RC_ACT", 5, P.INT32)  # Hold
        assert P.decode_bytewise(v.param_value, v.param_type) == 5
        c.start_stream()
        await enter_offboard(c)
        c.stop_stream()
        c.record = True
        hb = await c.wait_type("HEARTBEAT", lambda m: not is_mode(m, OFFBOARD_MODE), timeout_s=5.0)
        assert is_mode(hb, HOLD_MODE)
        # in the vehicle's own time: COM_OF_LOSS_T, then 0.1 s to the mode change (+ one physics step)
        ap = sim.vehicles[0].autopilot
        assert 1.5 + 0.1 <= ap.mode_t - ap.last_setpoint_t <= 1.5 + 0.1 + 0.05
        texts = [m.text for m in c.received if m.get_type() == "STATUSTEXT"]
        assert any("Failsafe activated" in str(t) for t in texts)
        # the stream resumes: PX4 goes back to OFFBOARD by itself
        c.start_stream()
        await c.wait_type("HEARTBEAT", lambda m: is_mode(m, OFFBOARD_MODE), timeout_s=5.0)


@pytest.mark.timeout(30)
@run_async(25.0)
async def test_default_failsafe_is_position_mode_descending():
    async with emulator(airborne(1)) as (sim, (c,)):
        c.start_stream()
        await enter_offboard(c)
        c.stop_stream()
        await c.wait_type(
            "HEARTBEAT", lambda m: main_mode(m) == mavutil.PX4_CUSTOM_MAIN_MODE_POSCTL, timeout_s=5.0
        )
        lpn = await c.wait_type("LOCAL_POSITION_NED", lambda m: m.vz > 0.5, timeout_s=5.0)
        assert lpn.vz < 0.8  # no RC: descends at ~0.65 m/s


@pytest.mark.timeout(30)
@run_async(25.0)
async def test_parameters_round_trip():
    async with emulator(airborne(1)) as (sim, (c,)):
        c.record = True
        c.send(M.MAVLink_param_request_list_message(1, 1))
        n = len(P.ParamStore())  # every parameter PX4 SITL lists (~900), honoured or not
        await c.wait(
            lambda m: (
                m.get_type() == "PARAM_VALUE"
                and len({x.param_index for x in c.received if x.get_type() == "PARAM_VALUE"}) == n
            )
        )
        values = {m.param_id: m for m in c.received if m.get_type() == "PARAM_VALUE"}
        assert all(m.param_count == n for m in values.values())
        assert values["MPC_XY_VEL_MAX"].param_value == pytest.approx(12.0)
        assert P.decode_bytewise(values["MAV_SYS_ID"].param_value, P.INT32) == 1
        # set / read back by name and by index
        assert (await c.param_set("MPC_XY_VEL_MAX", 4.0, P.REAL32)).param_value == pytest.approx(4.0)
        c.send(M.MAVLink_param_request_read_message(1, 1, b"MPC_XY_VEL_MAX", -1))
        assert (await c.wait_type("PARAM_VALUE", lambda m: m.param_id == "MPC_XY_VEL_MAX")).param_value == 4.0
        idx = values["MIS_TAKEOFF_ALT"].param_index
        c.send(M.MAVLink_param_request_read_message(1, 1, b"", idx))
        assert (
            await c.wait_type("PARAM_VALUE", lambda m: m.param_index == idx)
        ).param_id == "MIS_TAKEOFF_ALT"
        assert sim.fleet.max_speed_xy_m_s[0] == 4.0  # the parameter is honoured by the dynamics
        # PX4 (measured): out of range is applied and echoed; the dynamics use it clamped to the range
        assert (await c.param_set("MPC_XY_VEL_MAX", 500.0, P.REAL32)).param_value == pytest.approx(500.0)
        assert sim.fleet.max_speed_xy_m_s[0] == 20.0
        # PX4 (measured): a set with the wrong MAV_PARAM_TYPE is not answered and not applied
        c.send(M.MAVLink_param_set_message(1, 1, b"MIS_TAKEOFF_ALT", P.encode_bytewise(7, P.INT32), P.INT32))
        c.send(M.MAVLink_param_request_read_message(1, 1, b"MIS_TAKEOFF_ALT", -1))
        m = await c.wait_type("PARAM_VALUE", lambda m: m.param_id == "MIS_TAKEOFF_ALT")
        assert m.param_value == pytest.approx(2.5)


@pytest.mark.timeout(30)
@run_async(25.0)
async def test_set_message_interval_changes_rate_on_the_wire():
    async def rate(c: Client, mtype: str, window_ms: int = 1500) -> float:
        first = await c.wait_type(mtype)
        stamps = [first.time_boot_ms]
        await c.wait_type(
            mtype,
            lambda m: stamps.append(m.time_boot_ms) or m.time_boot_ms >= stamps[0] + window_ms,
            timeout_s=5.0,
        )
        return (len(stamps) - 1) / ((stamps[-1] - stamps[0]) / 1000.0)

    # slower clock than the other tests: a loaded machine must not drop slots of the measured streams
    async with emulator(airborne(1), speed=2.0) as (sim, (c,)):
        assert rate_near(await rate(c, "LOCAL_POSITION_NED"), 30.0)
        assert await c.command(
            M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 100_000
        ) == [M.MAV_RESULT_ACCEPTED]
        assert rate_near(await rate(c, "LOCAL_POSITION_NED"), 10.0)
        assert await c.command(
            M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, 50_000
        ) == [M.MAV_RESULT_ACCEPTED]
        assert rate_near(await rate(c, "ATTITUDE_QUATERNION"), 20.0)
        # HEARTBEAT cannot be changed on PX4
        assert await c.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_HEARTBEAT, 100_000) == [
            M.MAV_RESULT_FAILED
        ]
        await c.command(M.MAV_CMD_GET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
        assert c.latest["MESSAGE_INTERVAL"].interval_us == 100_000
        # -1 disables, 0 restores the default
        await c.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 0)
        assert rate_near(await rate(c, "LOCAL_POSITION_NED"), 30.0)


def rate_near(measured: float, expected: float) -> bool:
    return abs(measured - expected) <= 0.2 * expected


@pytest.mark.timeout(30)
@run_async(25.0)
async def test_commands_answers_timesync_gimbal_camera():
    async with emulator(airborne(1)) as (sim, (c,)):
        assert await c.command(31337) == [M.MAV_RESULT_UNSUPPORTED]
        c.send(M.MAVLink_timesync_message(0, 123456789))
        ts = await c.wait_type("TIMESYNC", lambda m: m.ts1 == 123456789)
        assert ts.tc1 > 0
        assert await c.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION) == [
            M.MAV_RESULT_ACCEPTED
        ]
        assert "HOME_POSITION" in c.latest
        assert await c.command(M.MAV_CMD_REQUEST_MESSAGE, 9999) == [M.MAV_RESULT_DENIED]
        acks = await c.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_GIMBAL_MANAGER_INFORMATION)
        assert acks == [M.MAV_RESULT_ACCEPTED]
        info = c.latest["GIMBAL_MANAGER_INFORMATION"]
        assert info.cap_flags & M.GIMBAL_MANAGER_CAP_FLAGS_HAS_PITCH_AXIS and info.gimbal_device_id == 1
        await c.wait_type("GIMBAL_MANAGER_STATUS")
        # camera component 100
        acks = await c.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_CAMERA_INFORMATION, comp=100)
        assert acks == [M.MAV_RESULT_ACCEPTED] and c.latest["CAMERA_INFORMATION@100"].resolution_h == 640
        assert not c.latest["CAMERA_INFORMATION@100"].flags & M.CAMERA_CAP_FLAGS_HAS_VIDEO_STREAM
        # no standard video stream here, a NaN or an unknown message id: DENIED, never an error
        for wanted in (M.MAVLINK_MSG_ID_VIDEO_STREAM_INFORMATION, math.nan, 9999):
            assert await c.command(M.MAV_CMD_REQUEST_MESSAGE, wanted, comp=100) == [M.MAV_RESULT_DENIED]
        assert await c.command(M.MAV_CMD_CAMERA_STOP_TRACKING, comp=100) == [M.MAV_RESULT_ACCEPTED]
        assert sim.vehicles[0].camera_tracking is False
        assert await c.command(M.MAV_CMD_CAMERA_TRACK_RECTANGLE, 0.4, 0.4, 0.6, 0.6, comp=100) == [
            M.MAV_RESULT_ACCEPTED
        ]
        # gimbal: command (degrees) and message (radians), earth-frame quaternion reported
        assert await c.command(M.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, -60.0, math.nan, math.nan, math.nan) == [
            M.MAV_RESULT_ACCEPTED
        ]
        st = await c.wait_type(
            "GIMBAL_DEVICE_ATTITUDE_STATUS", lambda m: _quat_pitch(m.q) < math.radians(-59), timeout_s=5.0
        )
        assert st.flags & M.GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME
        c.send(
            M.MAVLink_gimbal_manager_set_pitchyaw_message(
                1, 1, M.GIMBAL_MANAGER_FLAGS_YAW_LOCK, 0, math.radians(-80), 0.5, math.nan, math.nan
            )
        )
        st = await c.wait_type(
            "GIMBAL_DEVICE_ATTITUDE_STATUS",
            lambda m: _quat_pitch(m.q) < math.radians(-79) and abs(_quat_yaw(m.q) - 0.5) < 0.02,
            timeout_s=5.0,
        )


def _quat_pitch(q) -> float:
    w, x, y, z = q
    return math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))


def _quat_yaw(q) -> float:
    w, x, y, z = q
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


@pytest.mark.timeout(30)
@run_async(25.0)
async def test_auto_disarm_when_armed_without_takeoff():
    async with emulator(ground(1)) as (sim, (c,)):
        await ready_to_arm(c)
        assert await c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == [M.MAV_RESULT_ACCEPTED]
        await c.wait_type(
            "HEARTBEAT", lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, timeout_s=5.0
        )
        ap = sim.vehicles[0].autopilot
        assert 10.0 <= ap.disarmed_t - ap.armed_t <= 10.05  # COM_DISARM_PRFLT = 10 s (vehicle time)
        # NAV_TAKEOFF while disarmed: ACCEPTED, nothing flies
        assert await c.command(M.MAV_CMD_NAV_TAKEOFF, *([math.nan] * 7)) == [M.MAV_RESULT_ACCEPTED]
        assert sim.fleet.on_ground[0]


def test_duplicate_system_ids_refused():
    data = resolve_scenario("paper").model_dump()
    data["vehicles"]["items"][1]["system_id"] = 1
    with pytest.raises(ConfigError, match="duplicate system id"):
        validate(Scenario, data)


def test_bad_runner_config_named():
    with pytest.raises(ConfigError, match="speed"):
        SimRunner(RunnerConfig(scenario=airborne(1), speed=0.0))
    with pytest.raises(ConfigError, match="ports.base_port"):
        SimRunner(RunnerConfig(scenario=airborne(1), ports=PortPlan(base_port=0)))
    assert airborne(2).vehicles.n == 2 and ground(3).vehicles.n == 3


@pytest.mark.timeout(30)
@run_async(25.0)
async def test_takeoff_in_offboard_spools_then_ramps_flying_horizontally_slowly():
    """PX4 SITL, armed in OFFBOARD with a 10 m/s north + 3 m/s up setpoint: on the ground for ≈ 1 s,
    then a climb-rate ramp in which the horizontal setpoint is flown but slowly (0.4 m/s after 1 s,
    2.2 m/s after 2.5 s), full speed after it (5 m/s after 4 s)."""
    async with emulator(ground(1)) as (sim, (c,)):
        await ready_to_arm(c)
        c.start_stream(vx=10.0, vz=-3.0)
        await sim_elapsed(c, 1.5)  # ≥ 1 s of 20 Hz setpoints: OFFBOARD available
        await enter_offboard(c)
        assert await c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == [M.MAV_RESULT_ACCEPTED]
        t_arm = (await c.wait_type("LOCAL_POSITION_NED")).time_boot_ms
        # spool-up (1 s): still on the ground
        early = await c.wait_type("LOCAL_POSITION_NED", lambda m: m.time_boot_ms >= t_arm + 800)
        assert early.z > -0.05 and abs(early.vx) < 0.1
        # the ramp: climbing, flying north slowly
        mid = await c.wait_type("LOCAL_POSITION_NED", lambda m: m.time_boot_ms >= t_arm + 2500, timeout_s=5.0)
        assert mid.z < -0.5 and 0.1 < mid.vx < 2.5 and mid.x - early.x < 2.0
        late = await c.wait_type("LOCAL_POSITION_NED", lambda m: m.time_boot_ms >= t_arm + 4500,
                                 timeout_s=5.0)
        assert late.vx > 4.0 and late.vz < -2.5


@pytest.mark.timeout(30)
@run_async(25.0)
async def test_body_ned_velocity_is_rotated_by_heading_and_rtl_returns_home():
    async with emulator(airborne(1)) as (sim, (c,)):
        yaw = float(sim.fleet.yaw_rad[0])
        c.start_stream(vx=3.0, frame=M.MAV_FRAME_BODY_NED, mask=0x0DC7)  # velocity, yaw and rate ignored
        await enter_offboard(c)
        p0 = c.latest["LOCAL_POSITION_NED"]
        p1 = await c.wait_type(
            "LOCAL_POSITION_NED", lambda m: math.hypot(m.x - p0.x, m.y - p0.y) > 4.0, timeout_s=5.0
        )
        heading = math.atan2(p1.y - p0.y, p1.x - p0.x)
        assert abs((heading - yaw + math.pi) % (2 * math.pi) - math.pi) < 0.1
        c.stop_stream()
        # climbs to RTL_RETURN_ALT first (from 50 m: 60 m set here; PX4's default is 30 m), then heads home
        assert (await c.param_set("RTL_RETURN_ALT", 60.0, P.REAL32)).param_value == pytest.approx(60.0)
        assert await c.command(M.MAV_CMD_NAV_RETURN_TO_LAUNCH) == [M.MAV_RESULT_ACCEPTED]
        await c.wait_type("HEARTBEAT", lambda m: is_mode(m, mavutil.px4_map["RTL"]))
        await c.wait_type("LOCAL_POSITION_NED", lambda m: m.z < -59.0, timeout_s=10.0)


def test_sigterm_stops_the_cli_cleanly():
    import os
    import signal
    import subprocess
    import sys

    base = free_udp_ports(3)[0]
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "sim_bridge.cli",
            "run",
            "--base-port",
            str(base),
            "--gcs-port",
            "0",
            "--local-port-base",
            "0",
            "--gcs-local-port-base",
            "0",
            "--no-status",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        # wait (bounded) for the vehicles to be up: the first HEARTBEAT reaches base_port
        import socket

        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", base))
        s.settimeout(15.0)
        s.recvfrom(2048)
        s.close()
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
    assert proc.returncode == 0, err
    assert "simulated" in out


@pytest.mark.timeout(30)
@run_async(25.0)
async def test_do_reposition_command_int_flies_there_in_hold():
    from swarm_ctl.geometry.frames import ned_to_geodetic

    async with emulator(airborne(1)) as (sim, (c,)):
        p0 = sim.fleet.pos_ned_m[0].copy()
        goal = p0 + (20.0, 10.0, -5.0)
        lat, lon, alt = ned_to_geodetic(goal, *sim.geo.home)
        c.send(
            M.MAVLink_command_int_message(
                1,
                1,
                M.MAV_FRAME_GLOBAL,
                M.MAV_CMD_DO_REPOSITION,
                0,
                0,
                -1,
                0,
                0,
                math.nan,
                int(round(float(lat) * 1e7)),
                int(round(float(lon) * 1e7)),
                float(alt),
            )
        )
        ackm = await c.wait_type("COMMAND_ACK", lambda m: m.command == M.MAV_CMD_DO_REPOSITION)
        assert ackm.result == M.MAV_RESULT_ACCEPTED
        goal_local = sim.vehicles[0].to_local(goal)  # LOCAL_POSITION_NED is about the vehicle's own origin
        near = await c.wait_type(
            "LOCAL_POSITION_NED", lambda m: math.dist((m.x, m.y, m.z), goal_local) < 1.0, timeout_s=15.0
        )
        assert near is not None and is_mode(c.latest["HEARTBEAT"], HOLD_MODE)


@pytest.mark.timeout(30)
@run_async(25.0)
async def test_position_and_position_velocity_setpoints():
    async with emulator(airborne(1)) as (sim, (c,)):
        p0 = np.array(sim.vehicles[0].to_local(sim.fleet.pos_ned_m[0]))  # LOCAL_NED: about its own origin
        goal = p0 + (10.0, -5.0, -3.0)
        c.start_stream(
            mask=0x09F8, x=float(goal[0]), y=float(goal[1]), z=float(goal[2]), yaw=1.0
        )  # position + yaw
        await enter_offboard(c)
        await c.wait_type(
            "LOCAL_POSITION_NED",
            lambda m: math.dist((m.x, m.y, m.z), goal) < 0.3 and math.hypot(m.vx, m.vy, m.vz) < 0.1,
            timeout_s=15.0,
        )
        await c.wait_type("ATTITUDE", lambda m: abs(m.yaw - 1.0) < 0.05, timeout_s=5.0)
        # position + velocity feed-forward (0x09C0)
        goal2 = goal + (0.0, 8.0, 0.0)
        c.start_stream(mask=0x09C0, x=float(goal2[0]), y=float(goal2[1]), z=float(goal2[2]), vy=1.0, yaw=1.0)
        m = await c.wait_type("LOCAL_POSITION_NED", lambda m: abs(m.y - goal2[1]) < 1.0, timeout_s=15.0)
        assert abs(m.x - goal2[0]) < 0.5


@pytest.mark.timeout(30)
@run_async(25.0)
async def test_yaw_angle_with_rate_feed_forward():
    """0x01C7 (velocity + yaw + yaw rate, what the agent sends with control.yaw_setpoint 'angle'): PX4
    holds the angle with the rate as feed-forward (ψ̇ = K(ψ_sp − ψ) + ψ̇_ff), so a constant rate ahead
    of a fixed angle settles ψ̇_ff/K past it; the angle alone (0x09C7) settles on it."""
    async with emulator(airborne(1)) as (sim, (c,)):
        sp = float(sim.fleet.yaw_rad[0]) + 0.3
        k = sim.fleet.response.kp_yaw_1_s
        c.start_stream(mask=0x01C7, yaw=sp, yaw_rate=0.4)
        await enter_offboard(c)
        await c.wait_type("POSITION_TARGET_LOCAL_NED",  # the setpoint echoed: both fields in use
                          lambda m: abs(m.yaw - sp) < 1e-4 and abs(m.yaw_rate - 0.4) < 1e-4, timeout_s=5.0)
        await c.wait_type("ATTITUDE", lambda m: abs(m.yaw - (sp + 0.4 / k)) < 0.01, timeout_s=10.0)
        c.start_stream(mask=0x09C7, yaw=sp)
        await c.wait_type("ATTITUDE", lambda m: abs(m.yaw - sp) < 0.01, timeout_s=10.0)
