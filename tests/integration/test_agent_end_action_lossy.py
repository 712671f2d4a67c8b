"""Commands through a lossy uplink. ``mission stop`` must leave the vehicle landed even when the
NAV_LAND command or its COMMAND_ACK is lost (on a radio at 20 % loss each way, 4 attempts in 5 s all
failed for 1 vehicle of 3, measured with ``tools/radio_table.py``).

A tap between the emulator and the agent swallows the agent's first NAV_LAND commands (more than
one attempt's resends) — the agent sends the land again until it is confirmed; or it drops every
COMMAND_ACK — the HEARTBEAT showing LAND is the answer. Judged from the vehicle's own HEARTBEAT.
"""

import asyncio

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from swarm_ctl.agent.lifecycle import Phase
from swarm_ctl.agent.mission import Mission
from swarm_ctl.config import MissionConfig, load_yaml
from tests.integration.test_agent_harness import Tap, emulator, mission_yaml, wait_until, write_scenario
from tests.ports import free_udp_ports

pytestmark = pytest.mark.timeout(90)


def _fly_and_stop(tmp_path, lossy, start_state: str = "airborne_hold", lossy_from_start: bool = False
                  ) -> tuple[Tap, Mission, int]:
    agent_port, tap_port, bus_port = free_udp_ports(3)
    scen = write_scenario(tmp_path / "scen.yaml", n=1, start_state=start_state, target_speed_m_s=0.0)
    path = mission_yaml(tmp_path / "m.yaml", [agent_port], log_dir=tmp_path / "logs", bus_port=bus_port)
    cfg = load_yaml(path, MissionConfig)
    out = {}

    async def main():
        tap = await Tap(tap_port, agent_port).open()
        if lossy_from_start:
            lossy(tap)
        mission = Mission(cfg, name="lossy", runtime=str(tmp_path / "rt"), handle_signals=False)
        agent = mission.agents[0]
        task = asyncio.create_task(mission.run())
        try:
            await wait_until(lambda: agent.phase is Phase.TRACKING, 40, "tracking")
            if not lossy_from_start:
                lossy(tap)
            mission.request_stop("test")
            out["rc"] = await asyncio.wait_for(task, 60)
            out["mission"] = mission
            out["tap"] = tap
        finally:
            if not task.done():
                task.cancel()
            tap.close()

    with emulator(scen, tap_port, 1):
        asyncio.run(main())
    return out["tap"], out["mission"], out["rc"]


def test_a_lost_land_command_is_sent_again_until_the_vehicle_lands(tmp_path):
    def lose_lands(tap):
        tap.drop_commands[mavlink2.MAV_CMD_NAV_LAND] = 6  # one attempt sends it 5 times

    tap, mission, rc = _fly_and_stop(tmp_path, lose_lands)
    agent = mission.agents[0]
    assert rc == 0, agent.error
    assert agent.phase is Phase.LANDED and agent.end_result == "landed"
    assert agent.link.state.armed is False
    assert sum(1 for _, c in tap.commands if c == mavlink2.MAV_CMD_NAV_LAND) > 6


def test_a_land_whose_ack_is_lost_counts_once_the_heartbeat_shows_land(tmp_path):
    def lose_acks(tap):
        tap.drop_ids.add(mavlink2.MAVLINK_MSG_ID_COMMAND_ACK)

    tap, mission, rc = _fly_and_stop(tmp_path, lose_acks)
    agent = mission.agents[0]
    assert rc == 0, agent.error
    assert agent.phase is Phase.LANDED and agent.link.state.armed is False


def test_arming_survives_losing_every_send_of_one_command(tmp_path):
    """From the ground: the first 7 ARM commands are lost (one command's 6 sends and one more): the
    agent sends the arming again inside its deadline and the mission flies."""
    def lose_arms(tap):
        tap.drop_commands[mavlink2.MAV_CMD_COMPONENT_ARM_DISARM] = 7

    tap, mission, rc = _fly_and_stop(tmp_path, lose_arms, start_state="ground", lossy_from_start=True)
    agent = mission.agents[0]
    assert rc == 0, agent.error
    assert agent.phase is Phase.LANDED and agent.link.state.armed is False
    assert sum(1 for _, c in tap.commands if c == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM) >= 8
