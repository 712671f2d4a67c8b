"""Issue 21: ground commands over the signed bus against a real agent on the emulator — unsigned,
foreign-key and replayed commands rejected and counted (visible to the ground), a drone with a
foreign key refused and reported, the ground going silent (ground_lost_s → its action), and the
ground's commands changing the end action while it runs (hold, then land)."""

import asyncio
import socket

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from swarm_ctl.agent.lifecycle import PHASE_CODES, Phase
from swarm_ctl.agent.mission import Mission
from swarm_ctl.agent.safety import Mode
from swarm_ctl.bus.ground import GROUND_COMPONENT_ID, command_message
from swarm_ctl.config import MissionConfig, load_yaml
from swarm_ctl.ground import GroundStation
from swarm_ctl.ground.view import bus_line
from swarm_ctl.wire.signing import enable_signing, generate_key, write_key_file
from tests.integration.test_agent_harness import emulator, mission_yaml, wait_until, write_scenario
from tests.ports import free_udp_ports
from tests.support import run_async

pytestmark = pytest.mark.timeout(120)


def _codec(system_id: int, component_id: int, key: bytes | None) -> mavlink2.MAVLink:
    mav = mavlink2.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
    if key is not None:
        enable_signing(mav, key, link_id=system_id)
    return mav


@run_async(110)
async def test_bad_ground_commands_are_counted_then_ground_lost_lands_and_hold_overrides(tmp_path):
    ports = free_udp_ports(1)
    bus_port = free_udp_ports(1)[0]
    key = write_key_file(tmp_path / "mission.key")
    scen = write_scenario(tmp_path / "scen.yaml", n=1, start_state="ground", altitude_m=6.0)
    cfg_path = mission_yaml(tmp_path / "m.yaml", ports, log_dir=tmp_path / "logs", bus_port=bus_port,
                            altitude_m=6.0, extra="start: ground\ntakeoff_handover_m: 4.0\n"
                            "failsafe: {ground_lost_s: 2.0, ground_lost_action: land}\n")
    cfg_path.write_text(cfg_path.read_text().replace(
        "bus: {", f"bus: {{signing: {{key_file: {tmp_path / 'mission.key'}}}, "))
    cfg = load_yaml(cfg_path, MissionConfig)
    dest = (cfg.bus.group, cfg.bus.port)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton("127.0.0.1"))
    with emulator(scen, ports[0], 1):
        mission = Mission(cfg, name="g", runtime=str(tmp_path / "rt"), handle_signals=False,
                          agent_kwargs={"step_log": False})
        run = asyncio.create_task(mission.run())
        agent, hub = mission.agents[0], mission.bus_hub
        station = await GroundStation(cfg.bus).open(heartbeat=False)
        try:
            await wait_until(lambda: agent.phase is Phase.WAITING, 40, "the agent waiting for the start")
            start = command_message("start", 1, cfg.bus.component_id)
            # unsigned, then signed with a foreign key: dropped by the hub, counted, never answered
            tx.sendto(start.pack(_codec(255, GROUND_COMPONENT_ID, None)), dest)
            await wait_until(lambda: hub.rejected_commands["unsigned"] == 1, 5, "the unsigned start counted")
            tx.sendto(start.pack(_codec(255, GROUND_COMPONENT_ID, generate_key())), dest)
            await wait_until(lambda: hub.rejected_commands["bad signature"] == 1, 5, "foreign start counted")
            assert agent.phase is Phase.WAITING and not agent.ground.commands.handled
            assert not station.acks("start")
            # a drone with a foreign key: refused by the agent and by the ground, and reported
            foreign = _codec(7, 191, generate_key())
            gpi = mavlink2.MAVLink_global_position_int_message(0, 473977420, 85455940, 5000, 0, 0, 0, 0, 0)
            tx.sendto(gpi.pack(foreign), dest)
            await wait_until(lambda: "7" in station.hub.security_report()["refused_systems"], 5, "7 refused")
            assert agent.bus.table.get(7) is None
            assert mission.status()["bus"]["refused_systems"]["7"] == {"bad signature": 1}
            assert "REFUSED senders: system 7 (bad signature 1)" in bus_line(station.hub.security_report())
            # the genuine start (signed with the mission key): ACCEPTED, the agent flies
            genuine = start.pack(_codec(255, GROUND_COMPONENT_ID, key))
            tx.sendto(genuine, dest)
            await wait_until(lambda: station.acks("start") == {1: mavlink2.MAV_RESULT_ACCEPTED}, 5, "the ACK")
            # the same bytes again: a replay, counted, not answered
            tx.sendto(genuine, dest)
            await wait_until(lambda: hub.rejected_commands["replay"] == 1, 5, "the replay counted")
            assert dict(agent.ground.commands.handled) == {"start ACCEPTED": 1}
            assert sum(hub.rejected_commands.values()) == 3
            # the ground sees the counts in the agent's report (SYS_STATUS)
            await wait_until(lambda: station.reports.get(1) is not None
                             and station.reports[1].ground_rejected == 3, 5, "the counts reported")
            r = station.reports[1]
            assert (r.unsigned_rejected, r.bad_signature_rejected, r.replay_rejected) == (1, 2, 1)
            # a ground present (its heartbeat): the agent flies the mission
            beat = asyncio.create_task(station.heartbeat_loop())
            await wait_until(lambda: agent.phase is Phase.TRACKING and agent.decision.mode is Mode.TRACK, 40,
                             "tracking")
            tracking_t = asyncio.get_running_loop().time()
            await wait_until(lambda: asyncio.get_running_loop().time() - tracking_t > 3.0, 10, "3 s tracking")
            assert agent.phase is Phase.TRACKING and not agent.ground.lost()
            assert not any("ground lost" in e for e in agent.failsafe.history)
            # the ground goes silent: after ground_lost_s its action (land)
            beat.cancel()
            await wait_until(lambda: any("ground lost" in e for e in agent.failsafe.history), 10, "lost")
            assert agent.decision.end_action == "land"
            await wait_until(lambda: agent.link.state.mode_name == "LAND", 10, "PX4 landing")
            # a ground command during the end action changes it: hold now; the agent stays for the
            # ground's next command, land
            out = await station.command("hold", [1], timeout_s=3.0)
            assert out[1].result == mavlink2.MAV_RESULT_ACCEPTED
            await wait_until(lambda: agent.phase is Phase.HOLDING and agent.link.state.mode_name == "HOLD",
                             10, "PX4 holding")
            await wait_until(lambda: station.reports[1].phase_code == PHASE_CODES[Phase.HOLDING], 5,
                             "the ground sees it holding")
            assert not run.done() and agent.link.state.armed
            out = await station.command("land", [1], timeout_s=3.0)
            assert out[1].result == mavlink2.MAV_RESULT_ACCEPTED
            assert await asyncio.wait_for(run, 30) == 0
            assert agent.end_result == "landed" and agent.link.state.armed is False
        finally:
            tx.close()
            await station.close()
            if not run.done():
                mission.request_stop("test cleanup")
                await asyncio.wait_for(run, 60)


@run_async(60)
async def test_start_ground_takes_an_airborne_vehicle_over_without_waiting(tmp_path):
    """A restarted agent (its vehicle armed and flying) does not wait for the ground's start: it takes
    the vehicle back at once (accept_airborne); the ground sees it tracking."""
    ports = free_udp_ports(1)
    scen = write_scenario(tmp_path / "scen.yaml", n=1, start_state="airborne_hold", altitude_m=6.0)
    cfg_path = mission_yaml(tmp_path / "m.yaml", ports, log_dir=tmp_path / "logs",
                            bus_port=free_udp_ports(1)[0], altitude_m=6.0, extra="start: ground\n")
    cfg = load_yaml(cfg_path, MissionConfig)
    with emulator(scen, ports[0], 1):
        mission = Mission(cfg, name="a", runtime=str(tmp_path / "rt"), handle_signals=False,
                          agent_kwargs={"step_log": False})
        run = asyncio.create_task(mission.run())
        agent = mission.agents[0]
        station = await GroundStation(cfg.bus).open(heartbeat=False)
        try:
            phases = []
            await wait_until(lambda: phases.append(agent.phase) or agent.phase is Phase.TRACKING, 40,
                             "tracking")
            assert Phase.WAITING not in phases and Phase.ARMING not in phases
            await wait_until(lambda: station.reports.get(1) is not None
                             and station.reports[1].phase_code == PHASE_CODES[Phase.TRACKING], 5, "reported")
            assert not station.acks("start") and not agent.ground.commands.handled
        finally:
            await station.close()
            mission.request_stop("test end")
            assert await asyncio.wait_for(run, 40) == 0
