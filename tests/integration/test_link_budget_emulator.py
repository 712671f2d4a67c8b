"""A link that cannot carry what the agent needs, said in ``mission status``; a budget that fits it.

The emulator's API link runs at a telemetry radio's data rate (``sim-bridge run --data-rate``, PX4's
``mavlink -r``: every stream scaled down to fit). Without a budget the agent's 50 Hz request is
re-spread by the vehicle and LOCAL_POSITION_NED arrives far below it: the status says so. With
``vehicles[].link_budget_bytes_s`` the agent stops what it does not read and asks for what fits.
"""

import asyncio

import pytest

from swarm_ctl.agent.cli_mission import _fmt_wire
from swarm_ctl.agent.lifecycle import Phase
from swarm_ctl.agent.mission import Mission
from swarm_ctl.agent.status import wire_summary
from swarm_ctl.config import MissionConfig, load_yaml
from tests.integration.test_agent_harness import emulator, mission_yaml, wait_until, write_scenario
from tests.ports import free_udp_ports

pytestmark = pytest.mark.timeout(90)


def _fly(tmp_path, data_rate: int, budget: float | None):
    agent_port, bus_port = free_udp_ports(2)
    scen = write_scenario(tmp_path / "scen.yaml", n=1, start_state="airborne_hold", target_speed_m_s=0.0)
    path = mission_yaml(tmp_path / "m.yaml", [agent_port], log_dir=tmp_path / "logs", bus_port=bus_port,
                        end_action="hold")
    if budget is not None:
        text = path.read_text().replace("system_id: 1}", f"system_id: 1, link_budget_bytes_s: {budget}}}")
        path.write_text(text)
    cfg = load_yaml(path, MissionConfig)
    out: dict = {}

    async def main():
        mission = Mission(cfg, name="budget", runtime=str(tmp_path / "rt"), handle_signals=False)
        agent = mission.agents[0]
        task = asyncio.create_task(mission.run())
        try:
            await wait_until(lambda: agent.phase is Phase.TRACKING, 40, "tracking")
            await asyncio.sleep(4.0)  # the health window (2 s) fills after the stream requests landed
            out["wire"] = wire_summary(agent.link, agent.streams)
            mission.request_stop("test")
            assert await asyncio.wait_for(task, 30) == 0
        finally:
            if not task.done():
                task.cancel()

    with emulator(scen, agent_port, 1, speed=1.0, extra_args=("--data-rate", str(data_rate))):
        asyncio.run(main())
    return out["wire"]


def test_a_radio_rate_link_without_a_budget_is_reported_as_starved(tmp_path):
    wire = _fly(tmp_path, 2500, None)
    assert "LOCAL_POSITION_NED" in wire["starved"], wire
    got, want = wire["starved"]["LOCAL_POSITION_NED"]
    assert want == 50.0 and got < 25.0
    assert 1000 < wire["bytes_in_s"] < 2500 * 1.3  # the vehicle keeps to its data rate
    assert "THE LINK CANNOT CARRY WHAT THE AGENT NEEDS" in _fmt_wire(wire)


def test_a_budget_asks_for_what_fits_and_gets_it(tmp_path):
    wire = _fly(tmp_path, 5760, 5760.0)
    assert wire["budget"]["fits"] and wire["starved"] == {}, wire
    assert wire["streams_hz"]["LOCAL_POSITION_NED"] > 35.0 and wire["streams_hz"]["ATTITUDE"] > 35.0
    assert wire["bytes_in_s"] < 5760
    assert "CANNOT CARRY" not in _fmt_wire(wire)
