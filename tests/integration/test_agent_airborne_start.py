"""An agent started while its vehicle is armed in the air (a companion computer that rebooted) takes
the vehicle over without arming or taking off — also when the vehicle's landed state
(EXTENDED_SYS_STATE) arrives only after the link is ready: the take-off decision waits for it."""

import asyncio

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from swarm_ctl.agent.lifecycle import Phase
from swarm_ctl.agent.mission import Mission
from swarm_ctl.config import MissionConfig, load_yaml
from tests.integration.test_agent_harness import Tap, emulator, mission_yaml, wait_until, write_scenario
from tests.ports import free_udp_ports

pytestmark = pytest.mark.timeout(90)


def test_a_late_landed_state_does_not_make_an_airborne_vehicle_take_off(tmp_path):
    agent_port, tap_port, bus_port = free_udp_ports(3)
    scen = write_scenario(tmp_path / "scen.yaml", n=1, start_state="airborne_hold", target_speed_m_s=0.0)
    path = mission_yaml(tmp_path / "m.yaml", [agent_port], log_dir=tmp_path / "logs", bus_port=bus_port,
                        end_action="hold")
    cfg = load_yaml(path, MissionConfig)

    async def main():
        # the landed state withheld until 1 s after the link is ready (HEARTBEAT, position, home)
        tap = await Tap(tap_port, agent_port, drop_ids={mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE}).open()
        mission = Mission(cfg, name="airborne", runtime=str(tmp_path / "rt"), handle_signals=False)
        agent = mission.agents[0]
        phases: set = set()
        task = asyncio.create_task(mission.run())

        async def watch():
            while not task.done():
                phases.add(agent.phase)
                await asyncio.sleep(0.01)

        watcher = asyncio.create_task(watch())
        try:
            st = lambda: agent.link.state  # noqa: E731
            await wait_until(lambda: st().home is not None and st().pos_ned_m is not None
                             and st().armed, 30, "the link ready")
            await asyncio.sleep(1.0)
            tap.drop_ids.clear()
            await wait_until(lambda: agent.phase is Phase.TRACKING, 40, "tracking")
            mission.request_stop("test")
            assert await asyncio.wait_for(task, 30) == 0
        finally:
            if not task.done():
                task.cancel()
            await watcher
            tap.close()
        sent = {c for _, c in tap.commands}
        assert mavlink2.MAV_CMD_COMPONENT_ARM_DISARM not in sent and mavlink2.MAV_CMD_NAV_TAKEOFF not in sent
        assert Phase.ARMING not in phases and Phase.TAKEOFF not in phases, phases

    with emulator(scen, tap_port, 1):
        asyncio.run(main())
