"""Client flows run unchanged against real PX4 SITL and the emulator (test_px4_flows.py).

Each flow takes a :class:`Vehicle` (where its bound API port is, its system id, and ``speed``: simulated
seconds per wall second, 1 for PX4) and returns plain observations; the tests assert the same
outcome for both. MAVSDK connects with ``udpout://127.0.0.1:<bound port>``: PX4 answers whoever
sends to it first (it latches that sender for the rest of its boot), so no fixed port is bound.
Every wait has a deadline; durations are in vehicle time (divided by ``speed`` for the wall clock).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
from dataclasses import dataclass

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import (
    OffboardAsync,
    PositionNedYaw,
    VelocityBodyYawspeed,
    VelocityNedYaw,
)
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync


@dataclass(frozen=True)
class Vehicle:
    kind: str  # "px4" | "emulator"
    port: int  # the autopilot's bound API port on 127.0.0.1
    sysid: int = 1
    speed: float = 1.0

    def wall(self, sim_s: float) -> float:
        return sim_s / self.speed


async def first(gen, pred=lambda x: True, timeout_s: float = 10.0):
    """First item of an async generator satisfying ``pred`` within ``timeout_s`` (wall)."""
    async with asyncio.timeout(timeout_s):
        async for item in gen:
            if pred(item):
                return item
    raise AssertionError("unreachable")


@contextlib.asynccontextmanager
async def mavsdk_system(v: Vehicle):
    async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as mav:
        await mav.add_any_connection(f"udpout://127.0.0.1:{v.port}")
        system = await mav.first_autopilot(timeout_s=15.0)
        assert system is not None, f"no autopilot discovered on {v.kind} port {v.port}"
        yield system


def _int(enum_value) -> int:
    return int(getattr(enum_value, "value", enum_value))


async def _elapsed(v: Vehicle, sim_s: float) -> None:
    await asyncio.sleep(v.wall(sim_s))  # a measurement window of vehicle time, not a condition wait


async def takeoff(v: Vehicle, tel: TelemetryAsync, action: ActionAsync) -> dict:
    obs: dict = {}
    await first(
        tel.subscribe_health(),
        lambda h: h.is_armable and h.is_global_position_ok and h.is_home_position_ok,
        timeout_s=v.wall(30.0),
    )
    obs["mode0"] = await first(tel.subscribe_flight_mode())
    obs["armed0"] = await first(tel.subscribe_armed())
    await action.arm()
    await first(tel.subscribe_armed(), bool, timeout_s=v.wall(5.0))
    await action.takeoff()
    await first(tel.subscribe_in_air(), bool, timeout_s=v.wall(10.0))
    # the mode is HOLD before and after TAKEOFF: wait for the altitude, then for HOLD
    await first(tel.subscribe_position(), lambda p: p.relative_altitude_m > 2.0, timeout_s=v.wall(20.0))
    await first(tel.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD, timeout_s=v.wall(20.0))
    obs["takeoff_alt_m"] = (await first(tel.subscribe_position())).relative_altitude_m
    return obs


async def land_and_disarm(v: Vehicle, tel: TelemetryAsync, action: ActionAsync) -> dict:
    await action.land()
    await first(tel.subscribe_in_air(), lambda a: not a, timeout_s=v.wall(40.0))
    await first(tel.subscribe_armed(), lambda a: not a, timeout_s=v.wall(10.0))
    return {"landed_mode": await first(tel.subscribe_flight_mode())}


async def mavsdk_offboard_flow(v: Vehicle) -> dict:
    """Issue 9's script: take off, ``set_velocity_ned(0, 0, 0, yaw)`` + ``offboard.start()`` once (no
    retry), 2 m/s north for 5 s, body velocity, a position setpoint, ``offboard.stop()``, land."""
    async with mavsdk_system(v) as system:
        tel, action, off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
        obs = await takeoff(v, tel, action)
        yaw_deg = (await first(tel.subscribe_heading())).heading_deg
        await off.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, yaw_deg))
        t0 = asyncio.get_running_loop().time()
        await off.start()
        await first(tel.subscribe_flight_mode(), lambda m: m == FlightMode.OFFBOARD, timeout_s=v.wall(3.0))
        obs["offboard_entry_s"] = (asyncio.get_running_loop().time() - t0) * v.speed

        start = await first(tel.subscribe_position_velocity_ned())
        await off.set_velocity_ned(VelocityNedYaw(2.0, 0.0, 0.0, yaw_deg))
        await _elapsed(v, 5.0)
        pv = await first(tel.subscribe_position_velocity_ned())
        obs["north_5s_m"] = pv.position.north_m - start.position.north_m
        obs["east_drift_5s_m"] = abs(pv.position.east_m - start.position.east_m)
        obs["north_speed_5s_m_s"] = pv.velocity.north_m_s
        obs["east_speed_5s_m_s"] = pv.velocity.east_m_s

        # body frame: forward along the heading
        await off.set_velocity_body(VelocityBodyYawspeed(0.0, 1.5, 0.0, 0.0))  # right = east at yaw 0
        await _elapsed(v, 3.0)
        pv2 = await first(tel.subscribe_position_velocity_ned())
        obs["body_right_3s_m"] = pv2.position.east_m - pv.position.east_m

        # position NED: 5 m north-east of here, same altitude
        goal = (pv2.position.north_m + 3.0, pv2.position.east_m + 3.0, pv2.position.down_m)
        await off.set_position_ned(PositionNedYaw(*goal, yaw_deg))
        reached = await first(
            tel.subscribe_position_velocity_ned(),
            lambda p: math.dist((p.position.north_m, p.position.east_m, p.position.down_m), goal) < 0.5,
            timeout_s=v.wall(20.0),
        )
        obs["position_reached"] = reached is not None

        await off.stop()
        obs["mode_after_stop"] = await first(
            tel.subscribe_flight_mode(), lambda m: m != FlightMode.OFFBOARD, timeout_s=v.wall(5.0)
        )
        obs.update(await land_and_disarm(v, tel, action))
    return obs


async def _download_mission(mission, obs: dict, tries: int = 3) -> list:
    """``download_mission()`` retried on TIMEOUT as a ground station does (real PX4 SITL under a full
    `make test` on 2 cores once timed out a download; MAVSDK's own item retries had run out). The
    retries are counted in ``obs["download_timeouts"]``; any other error, or a third timeout, raises."""
    from mavsdk.asyncio.plugins.mission_raw import MissionRawError, MissionRawResult

    for attempt in range(tries):
        try:
            return await mission.download_mission()
        except MissionRawError as exc:
            if exc.result != MissionRawResult.TIMEOUT or attempt == tries - 1:
                raise
            obs["download_timeouts"] = obs.get("download_timeouts", 0) + 1
    raise AssertionError("unreachable")


async def mavsdk_mission_param_telemetry_flow(v: Vehicle) -> dict:
    """MAVSDK telemetry subscriptions, param get/set, mission_raw upload/download (3 items, then
    empty), and RTL after a take-off."""
    from mavsdk.asyncio.plugins.mission_raw import MissionItem, MissionRawAsync, MissionRawError
    from mavsdk.asyncio.plugins.param import ParamAsync

    obs: dict = {}
    async with mavsdk_system(v) as system:
        tel, action = TelemetryAsync(system), ActionAsync(system)
        param, mission = ParamAsync(system), MissionRawAsync(system)
        pos = await first(tel.subscribe_position(), timeout_s=v.wall(10.0))
        obs["lat_lon_ok"] = abs(pos.latitude_deg) > 1.0 and abs(pos.longitude_deg) > 1.0
        home = await first(tel.subscribe_home(), timeout_s=v.wall(10.0))
        obs["home_near_position_m"] = math.hypot(
            (home.latitude_deg - pos.latitude_deg) * 111_000.0,
            (home.longitude_deg - pos.longitude_deg) * 111_000.0 * math.cos(math.radians(pos.latitude_deg)),
        )
        att = await first(tel.subscribe_attitude_euler(), timeout_s=v.wall(5.0))
        obs["attitude_finite"] = all(math.isfinite(x) for x in (att.roll_deg, att.pitch_deg, att.yaw_deg))
        obs["battery_seen"] = (await first(tel.subscribe_battery(), timeout_s=v.wall(10.0))) is not None
        gps = await first(tel.subscribe_gps_info(), lambda g: _int(g.fix_type) >= 3, timeout_s=v.wall(30.0))
        obs["gps_fix"] = _int(gps.fix_type)
        obs["landed_state"] = _int(await first(tel.subscribe_landed_state(), timeout_s=v.wall(5.0)))
        # parameters
        obs["MPC_XY_VEL_MAX"] = await param.get_param_float("MPC_XY_VEL_MAX")
        await param.set_param_float("MPC_XY_CRUISE", 6.0)
        obs["MPC_XY_CRUISE_after_set"] = await param.get_param_float("MPC_XY_CRUISE")
        obs["COM_OBL_RC_ACT"] = await param.get_param_int("COM_OBL_RC_ACT")
        await param.set_param_int("COM_OBL_RC_ACT", 5)
        obs["COM_OBL_RC_ACT_after_set"] = await param.get_param_int("COM_OBL_RC_ACT")
        # mission: 3 items up, down, cleared, an empty one up
        lat, lon = int(pos.latitude_deg * 1e7), int(pos.longitude_deg * 1e7)
        items = [
            MissionItem(seq, 6, cmd, int(seq == 0), 1, 0.0, 0.0, 0.0, math.nan, lat + 100 * seq, lon, alt, 0)
            for seq, (cmd, alt) in enumerate(((22, 10.0), (16, 15.0), (21, 0.0)))
        ]
        await mission.upload_mission(items)
        down = await _download_mission(mission, obs)
        obs["mission_down"] = [(it.seq, it.command, it.x, it.y) for it in down]
        obs["mission_up"] = [(it.seq, it.command, it.x, it.y) for it in items]
        await mission.clear_mission()
        # real PX4 under `make test` load once still returned the 3 items on the first download after an
        # acknowledged clear: the clear must show within a few downloads (each a MAVLink round trip)
        for _ in range(5):
            obs["mission_after_clear"] = len(await _download_mission(mission, obs))
            if obs["mission_after_clear"] == 0:
                break
        try:  # MAVSDK refuses an empty upload itself (NO_MISSION_AVAILABLE) before sending anything
            await mission.upload_mission([])
            obs["mission_empty_upload"] = "ok"
        except MissionRawError as exc:
            obs["mission_empty_upload"] = getattr(exc.result, "name", str(exc.result))
        obs["mission_empty_down"] = len(await _download_mission(mission, obs))
        # RTL after a take-off: RTL mode, lands, disarms (return altitude 5 m: bounded test time)
        await param.set_param_float("RTL_RETURN_ALT", 5.0)
        obs.update(await takeoff(v, tel, action))
        await action.return_to_launch()
        obs["rtl_mode"] = await first(
            tel.subscribe_flight_mode(), lambda m: m == FlightMode.RETURN_TO_LAUNCH, timeout_s=v.wall(5.0)
        )
        await first(tel.subscribe_in_air(), lambda a: not a, timeout_s=v.wall(90.0))
        await first(tel.subscribe_armed(), lambda a: not a, timeout_s=v.wall(10.0))
        obs["disarmed_after_rtl"] = True
    return obs


def mavutil_flow(v: Vehicle) -> dict:
    """pymavlink's mavutil as scripts use it: heartbeat, streams, a parameter, a mode, arm/disarm."""
    from pymavlink import mavutil

    obs: dict = {}
    m = mavutil.mavlink_connection(f"udpout:127.0.0.1:{v.port}", source_system=245, source_component=190)
    try:
        m.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        hb = m.wait_heartbeat(timeout=v.wall(10.0))
        obs["heartbeat"] = hb is not None and hb.autopilot == mavutil.mavlink.MAV_AUTOPILOT_PX4
        obs["target_system"] = m.target_system
        gp = m.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=v.wall(5.0))
        obs["global_position"] = gp is not None and gp.lat != 0
        m.param_fetch_one("MIS_TAKEOFF_ALT")
        pv = m.recv_match(
            type="PARAM_VALUE",
            blocking=True,
            timeout=v.wall(5.0),
            condition="PARAM_VALUE.param_id=='MIS_TAKEOFF_ALT'",
        )
        obs["MIS_TAKEOFF_ALT"] = None if pv is None else round(pv.param_value, 2)
        m.wait_heartbeat(timeout=v.wall(3.0))
        obs["flightmode0"] = m.flightmode
        # wait until armable, then arm and disarm with mavutil's helpers
        deadline_msgs = 400
        for _ in range(deadline_msgs):
            st = m.recv_match(type="SYS_STATUS", blocking=True, timeout=v.wall(2.0))
            if (
                st is not None
                and st.onboard_control_sensors_health & mavutil.mavlink.MAV_SYS_STATUS_PREARM_CHECK
            ):
                break
        m.arducopter_arm()
        ack = m.recv_match(
            type="COMMAND_ACK", blocking=True, timeout=v.wall(3.0), condition="COMMAND_ACK.command==400"
        )
        obs["arm_ack"] = None if ack is None else ack.result
        m.motors_armed_wait() if ack is not None and ack.result == 0 else None
        obs["armed"] = bool(m.motors_armed())
        m.arducopter_disarm()
        ack = m.recv_match(
            type="COMMAND_ACK", blocking=True, timeout=v.wall(3.0), condition="COMMAND_ACK.command==400"
        )
        obs["disarm_ack"] = None if ack is None else ack.result
    finally:
        m.close()
    return obs
