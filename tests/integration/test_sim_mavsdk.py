"""MAVSDK (native v4, ``mavsdk.asyncio``) flies the emulator: discovery, telemetry, arm, takeoff,
offboard velocity control, land, disarm — for vehicle 0 alone and for 3 vehicles at once.

The emulator runs in-process (an asyncio task) at ``SPEED``× real time on ports picked per test.
Waits are on telemetry with deadlines (no sleeps); offboard start follows the robust-client recipe
measured on PX4 (docs/PX4.md): stream setpoints, request OFFBOARD, confirm from the flight mode, retry.
"""

from __future__ import annotations

import asyncio

import pytest
from mavsdk.asyncio import Autopilot, ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync

from sim_bridge.ports import PortPlan
from sim_bridge.runner import RunnerConfig, SimRunner
from sim_bridge.scenario import resolve_scenario, with_vehicle_count
from tests.ports import free_udp_ports
from tests.support import run_async

SPEED = 4.0


def ground_scenario(n: int):
    sc = resolve_scenario("ground_start")
    return sc if n == sc.vehicles.n else with_vehicle_count(sc, n)


async def first(gen, pred=lambda x: True, timeout_s: float = 10.0):
    """First item of an async generator satisfying ``pred`` within ``timeout_s`` (wall)."""
    async with asyncio.timeout(timeout_s):
        async for item in gen:
            if pred(item):
                return item
    raise AssertionError("unreachable")


async def fly_one(port: int) -> dict:
    """The whole MAVSDK flow against the vehicle listening on udpin 127.0.0.1:port; returns observations."""
    obs: dict = {}
    async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as mav:
        await mav.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await mav.first_autopilot(timeout_s=10.0)
        assert system is not None, "no autopilot discovered"
        obs["autopilot"] = await system.autopilot_type()
        tel, action, off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)

        pos0 = await first(tel.subscribe_position())
        obs["start_position"] = pos0
        obs["armed0"] = await first(tel.subscribe_armed())
        obs["mode0"] = await first(tel.subscribe_flight_mode())
        await first(
            tel.subscribe_health(),
            lambda h: h.is_armable and h.is_global_position_ok and h.is_home_position_ok,
            timeout_s=15.0,
        )

        await action.arm()
        await first(tel.subscribe_armed(), bool)
        await action.takeoff()
        await first(tel.subscribe_in_air(), bool, timeout_s=10.0)
        await first(tel.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD, timeout_s=15.0)
        obs["takeoff_alt_m"] = (await first(tel.subscribe_position())).relative_altitude_m

        # offboard: stream, request, confirm from HEARTBEAT (flight mode), retry
        await off.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
        for _attempt in range(8):
            await off.start()
            try:
                await first(tel.subscribe_flight_mode(), lambda m: m == FlightMode.OFFBOARD, timeout_s=0.6)
                break
            except TimeoutError:
                continue
        else:
            raise AssertionError("OFFBOARD never confirmed")
        obs["offboard_attempts"] = _attempt + 1

        start = await first(tel.subscribe_position_velocity_ned())
        await off.set_velocity_ned(VelocityNedYaw(2.0, 0.0, 0.0, 0.0))
        moved = await first(
            tel.subscribe_position_velocity_ned(),
            lambda pv: pv.position.north_m - start.position.north_m > 4.0,
            timeout_s=10.0,
        )
        obs["north_speed_m_s"] = moved.velocity.north_m_s
        obs["east_drift_m"] = abs(moved.position.east_m - start.position.east_m)

        await off.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
        await off.stop()
        await first(tel.subscribe_flight_mode(), lambda m: m != FlightMode.OFFBOARD, timeout_s=5.0)
        await action.land()
        await first(tel.subscribe_in_air(), lambda a: not a, timeout_s=20.0)
        # PX4 disarms by itself COM_DISARM_LAND (2 s) after landing
        await first(tel.subscribe_armed(), lambda a: not a, timeout_s=10.0)
        obs["landed_mode"] = await first(tel.subscribe_flight_mode())
    return obs


def _check(obs: dict) -> None:
    assert obs["autopilot"] == Autopilot.PX4
    assert obs["armed0"] is False
    assert obs["mode0"] == FlightMode.HOLD
    assert obs["offboard_attempts"] >= 1
    assert abs(obs["start_position"].relative_altitude_m) < 0.5
    assert 1.6 < obs["takeoff_alt_m"] < 3.0  # HOLD within NAV_MC_ALT_RAD (0.8 m) of 2.5 m, as PX4
    assert obs["north_speed_m_s"] > 0.5
    assert obs["east_drift_m"] < 1.0


@pytest.mark.timeout(60)
@run_async(50.0)
async def test_mavsdk_flies_vehicle_0():
    base = free_udp_ports(3)[0]
    cfg = RunnerConfig(
        scenario=ground_scenario(3),
        speed=SPEED,
        ports=PortPlan(base_port=base, gcs_port=0, local_port_base=0, gcs_local_port_base=0),
    )
    async with SimRunner(cfg) as sim:
        obs = await fly_one(base)
        assert sim.vehicles[0].autopilot.armed is False
        assert not sim.vehicles[1].autopilot.armed  # the others were left alone
    _check(obs)
    assert obs["landed_mode"] == FlightMode.HOLD  # PX4: the mode before LAND, once disarmed


@pytest.mark.timeout(90)
@run_async(80.0)
async def test_mavsdk_flies_three_vehicles_at_once():
    base = free_udp_ports(3)[0]
    gcs = free_udp_ports(1)[0]
    cfg = RunnerConfig(
        scenario=ground_scenario(3),
        speed=SPEED,
        ports=PortPlan(base_port=base, gcs_port=gcs, local_port_base=0, gcs_local_port_base=0),
    )
    async with SimRunner(cfg) as sim:
        results = await asyncio.gather(*(fly_one(base + i) for i in range(3)))
        assert not any(v.autopilot.armed for v in sim.vehicles)
    for obs in results:
        _check(obs)
