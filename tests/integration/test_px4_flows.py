"""Real client flows with the same outcome on real PX4 SITL and on the emulator (issue 9).

Each flow (:mod:`tests.integration.flows`) runs once against ``sim-bridge``'s PX4 SITL stand-in
(in-process, ``px4_sitl`` scenario, 2× real time) and — when PX4 SITL is on the machine — once
against a freshly booted PX4 instance (PX4 latches its first client per boot). The assertions are
the same for both.
"""

from __future__ import annotations

import asyncio
import contextlib

import pytest
from mavsdk.asyncio.plugins.telemetry import FlightMode

from sim_bridge.ports import PortPlan
from sim_bridge.px4_sitl import Px4Sitl, px4_sitl_missing_reason
from sim_bridge.runner import RunnerConfig, SimRunner
from sim_bridge.scenario import resolve_scenario
from tests.integration import flows
from tests.ports import free_udp_ports

EMU_SPEED = 2.0
NO_PX4 = px4_sitl_missing_reason()
#: real PX4 flies in real time and its drift / step timing bands are measurements: the PX4 cases run in
#: the real-time part of `make test` (in the parallel part: take-off 0.95 m, east drift 1.19 m once)
TARGETS = ["emulator", pytest.param("px4", marks=[pytest.mark.skipif(NO_PX4 is not None, reason=str(NO_PX4)),
                                                  pytest.mark.realtime])]


@contextlib.asynccontextmanager
async def vehicle(kind: str):
    if kind == "px4":
        with Px4Sitl() as sitl:
            p = (await asyncio.to_thread(sitl.start, 1))[0]
            yield flows.Vehicle("px4", p.api_local, p.system_id, 1.0)
        return
    base = free_udp_ports(1)[0]
    cfg = RunnerConfig(
        scenario=resolve_scenario("px4_sitl"),
        speed=EMU_SPEED,
        ports=PortPlan(base_port=base, gcs_port=0, local_port_base=0, gcs_local_port_base=0),
    )
    async with SimRunner(cfg) as sim:
        yield flows.Vehicle("emulator", sim.endpoint_addresses()[0]["offboard"][1], 1, EMU_SPEED)


async def _run(kind: str, flow):
    async with vehicle(kind) as v:
        if asyncio.iscoroutinefunction(flow):
            return await flow(v)
        return await asyncio.to_thread(flow, v)


@pytest.mark.parametrize("kind", TARGETS)
@pytest.mark.timeout(150)
def test_mavsdk_offboard_flow(kind):
    """Issue 9's script: one set_velocity_ned + offboard.start() (no retry) enters OFFBOARD, the
    vehicle flies north, then body velocity, a position setpoint, stop, land, auto-disarm."""
    obs = asyncio.run(asyncio.wait_for(_run(kind, flows.mavsdk_offboard_flow), 140))
    assert obs["armed0"] is False and obs["mode0"] == FlightMode.HOLD
    # MAVSDK's relative altitude is above HOME_POSITION; PX4 SIH's home sits ≈ 1 m off its EKF origin, so
    # 2.5 m of take-off reads 0.9-3.3 m there (measured; 0.95 m once during `make test`)
    assert 0.5 < obs["takeoff_alt_m"] < 4.0
    assert obs["offboard_entry_s"] < 2.0
    # PX4: 6.3-6.5 m (2 m/s step from hover) on an idle machine; 4.8 m measured on real PX4 SITL during
    # a full `make test` on 2 cores (the step starts later when PX4's loop is late)
    assert 4.0 < obs["north_5s_m"] < 8.0
    # "flies north", not sideways: PX4 drifts 0.33-0.69 m east over the 10 m commanded on an idle machine and
    # 1.0-1.19 m during `make test` (measured), so the bound is a track error of 0.2 rad, which a
    # body/NED mix-up (≈ 10 m east) or an ignored setpoint still breaks
    assert obs["east_drift_5s_m"] < 0.2 * 2.0 * 5.0
    assert abs(obs["east_speed_5s_m_s"]) < 0.5
    assert 1.3 < obs["north_speed_5s_m_s"] < 2.1
    assert obs["body_right_3s_m"] > 0.5
    assert obs["position_reached"]
    assert obs["mode_after_stop"] == FlightMode.HOLD
    assert obs["landed_mode"] == FlightMode.HOLD  # PX4: the mode before LAND, once disarmed


@pytest.mark.parametrize("kind", TARGETS)
@pytest.mark.timeout(200)
def test_mavsdk_mission_params_telemetry_rtl(kind):
    obs = asyncio.run(asyncio.wait_for(_run(kind, flows.mavsdk_mission_param_telemetry_flow), 190))
    assert obs["lat_lon_ok"] and obs["attitude_finite"] and obs["battery_seen"]
    assert obs["home_near_position_m"] < 2.0
    assert obs["gps_fix"] >= 3  # 3D fix
    assert obs["landed_state"] == 1  # LandedState.ON_GROUND
    assert obs["MPC_XY_VEL_MAX"] == pytest.approx(12.0)
    assert obs["MPC_XY_CRUISE_after_set"] == pytest.approx(6.0)
    assert obs["COM_OBL_RC_ACT"] == 0 and obs["COM_OBL_RC_ACT_after_set"] == 5
    assert [x[:2] for x in obs["mission_down"]] == [(0, 22), (1, 16), (2, 21)]
    assert [x[2:] for x in obs["mission_down"]] == [x[2:] for x in obs["mission_up"]]
    assert obs["mission_after_clear"] == 0 and obs["mission_empty_down"] == 0
    assert obs["mission_empty_upload"] in ("ok", "NO_MISSION_AVAILABLE")
    assert obs["rtl_mode"] == FlightMode.RETURN_TO_LAUNCH and obs["disarmed_after_rtl"]


@pytest.mark.parametrize("kind", TARGETS)
@pytest.mark.timeout(90)
def test_pymavlink_mavutil_flow(kind):
    obs = asyncio.run(asyncio.wait_for(_run(kind, flows.mavutil_flow), 80))
    assert obs["heartbeat"] and obs["target_system"] == 1 and obs["global_position"]
    assert obs["MIS_TAKEOFF_ALT"] == pytest.approx(2.5)
    assert obs["flightmode0"] in ("LOITER", "HOLD")
    assert obs["arm_ack"] == 0 and obs["armed"]
    assert obs["disarm_ack"] == 0
