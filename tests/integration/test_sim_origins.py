"""Each emulated vehicle has its own EKF origin, as PX4 instances do (issue 8): LOCAL_POSITION_NED
starts near 0 for every vehicle although they stand 10 m apart, and GPS_GLOBAL_ORIGIN + local
position = GLOBAL_POSITION_INT, HOME_POSITION's geodetic point = its local x/y/z from that origin."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as M

from sim_bridge.conformance.probe_client import ProbeClient
from sim_bridge.ports import PortPlan
from sim_bridge.runner import RunnerConfig, SimRunner
from sim_bridge.scenario import resolve_scenario
from swarm_ctl.geometry.frames import geodetic_to_ned
from tests.ports import free_udp_ports
from tests.support import run_async


async def _state(sim: SimRunner, i: int) -> dict:
    c = await ProbeClient.open(sim.endpoint_addresses()[i]["offboard"], sim.system_ids[i])
    try:
        lp = await c.wait_type("LOCAL_POSITION_NED", 5.0)
        gp = await c.wait_type("GLOBAL_POSITION_INT", 5.0)
        c.send(
            M.MAVLink_command_long_message(
                sim.system_ids[i],
                1,
                M.MAV_CMD_REQUEST_MESSAGE,
                0,
                M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN,
                0,
                0,
                0,
                0,
                0,
                0,
            )
        )
        origin = await c.wait_type("GPS_GLOBAL_ORIGIN", 5.0)
        c.send(
            M.MAVLink_command_long_message(
                sim.system_ids[i],
                1,
                M.MAV_CMD_REQUEST_MESSAGE,
                0,
                M.MAVLINK_MSG_ID_HOME_POSITION,
                0,
                0,
                0,
                0,
                0,
                0,
            )
        )
        home = await c.wait_type("HOME_POSITION", 5.0)
        return {"lp": lp, "gp": gp, "origin": origin, "home": home}
    finally:
        c.close()


@pytest.mark.timeout(30)
@run_async(25.0)
async def test_each_vehicle_reports_about_its_own_origin():
    base = free_udp_ports(3)[0]
    cfg = RunnerConfig(
        scenario=resolve_scenario("px4_sitl"),
        speed=2.0,
        ports=PortPlan(base_port=base, gcs_port=0, local_port_base=0, gcs_local_port_base=0),
    )
    async with SimRunner(cfg) as sim:
        states = await asyncio.gather(*(_state(sim, i) for i in range(3)))
        world = sim.fleet.pos_ned_m.copy()
    assert np.ptp(world[:, 1]) > 15.0  # the vehicles really stand apart (px4_sitl: 10 m along east)
    for s in states:
        lp, gp, o, h = s["lp"], s["gp"], s["origin"], s["home"]
        assert abs(lp.x) < 0.1 and abs(lp.y) < 0.1 and abs(lp.z) < 0.1  # own origin: its spawn point
        # GPS_GLOBAL_ORIGIN + LOCAL_POSITION_NED = GLOBAL_POSITION_INT
        ned = geodetic_to_ned(
            gp.lat * 1e-7,
            gp.lon * 1e-7,
            gp.alt * 1e-3,
            o.latitude * 1e-7,
            o.longitude * 1e-7,
            o.altitude * 1e-3,
        )
        assert np.allclose(ned, [lp.x, lp.y, lp.z], atol=0.05)
        # HOME_POSITION: geodetic point and local x/y/z agree through the same origin
        hn = geodetic_to_ned(
            h.latitude * 1e-7,
            h.longitude * 1e-7,
            h.altitude * 1e-3,
            o.latitude * 1e-7,
            o.longitude * 1e-7,
            o.altitude * 1e-3,
        )
        assert np.allclose(hn, [h.x, h.y, h.z], atol=0.05)
    # two vehicles' origins differ by their spawn offset (a shared-local-frame client would be wrong)
    o0, o1 = states[0]["origin"], states[1]["origin"]
    d = geodetic_to_ned(
        o1.latitude * 1e-7,
        o1.longitude * 1e-7,
        o1.altitude * 1e-3,
        o0.latitude * 1e-7,
        o0.longitude * 1e-7,
        o0.altitude * 1e-3,
    )
    assert np.allclose(d[:2], world[1, :2] - world[0, :2], atol=0.05)
