"""Issue 21: on-board agents as services (`swarm-ctl agent run`), commanded from the ground over the
signed bus (`swarm-ctl ground ...`), end to end against the emulator: real processes, real sockets."""

import asyncio
import json
import os
import signal
import subprocess
import sys
import time

import pytest

from swarm_ctl.agent.control_socket import MissionPaths, request
from swarm_ctl.agent.lifecycle import PHASE_CODES, Phase
from swarm_ctl.config import MissionConfig, load_yaml
from swarm_ctl.ground import GroundStation
from swarm_ctl.ground.view import status_dict
from tests.integration.test_agent_harness import ROOT, emulator, mission_yaml, write_scenario
from tests.ports import free_udp_ports
from tests.support import wait_until

pytestmark = pytest.mark.timeout(120)


def _swarm(*args, timeout=60):
    return subprocess.run([sys.executable, "-m", "swarm_ctl.cli", *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=timeout, env=dict(os.environ))


def _agent(cfg, sysid, rt, log):
    return subprocess.Popen([sys.executable, "-m", "swarm_ctl.cli", "agent", "run", "--config", str(cfg),
                             "--vehicle", str(sysid), "--runtime-dir", str(rt)], cwd=ROOT,
                            stdout=log, stderr=subprocess.STDOUT)


def _status(cfg, *extra):
    r = _swarm("ground", "status", "--config", str(cfg), "--json", *extra)
    return r.returncode, json.loads(r.stdout)


def _wait_status(cfg, pred, timeout_s, what):
    last = [None]

    def poll():
        rc, st = _status(cfg)
        last[0] = st
        return st if pred(st) else None

    got = wait_until(poll, timeout_s)
    assert got is not None, f"timed out waiting for {what}; last status {last[0]}"
    return got


def _wait_local(rt, name, pred, timeout_s, what):
    """The agent's own status through its local control socket (`mission status --name agentN`)."""
    last = [None]

    def poll():
        r = _swarm("mission", "status", "--json", "--name", name, "--runtime-dir", str(rt))
        last[0] = json.loads(r.stdout)
        v = (last[0].get("vehicles") or [None])[0]
        return v if v is not None and pred(v) else None

    got = wait_until(poll, timeout_s)
    assert got is not None, f"timed out waiting for {what}; last status {last[0]}"
    return got


def _stop(procs):
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    for p in procs:
        try:
            p.wait(timeout=20)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def _key(tmp_path):
    key = tmp_path / "mission.key"
    kg = _swarm("keygen", str(key))
    assert kg.returncode == 0, kg.stderr
    return key


def test_agents_as_services_started_watched_landed_and_stopped_from_the_ground(tmp_path):
    """Two `agent run` services (vehicles 1, 2 of a 3-vehicle mission file; 3 has no agent) wait for
    the start; the ground sees them waiting and 3 missing, starts them (3: no acknowledgement), sees
    them tracking with each other as neighbour, keeps silent (ground_lost_s is off: they fly on),
    lands 2 and stops 1 (its end action): both services exit 0 once landed and disarmed."""
    ports = free_udp_ports(3)
    rt = tmp_path / "rt"
    scen = write_scenario(tmp_path / "scen.yaml", n=2, start_state="ground", altitude_m=6.0)
    key = _key(tmp_path)
    cfg = mission_yaml(tmp_path / "m.yaml", ports, log_dir=tmp_path / "logs", bus_port=free_udp_ports(1)[0],
                       altitude_m=6.0, extra="takeoff_handover_m: 4.0\n")
    cfg.write_text(cfg.read_text().replace("bus: {", f"bus: {{signing: {{key_file: {key.name}}}, "))
    logs = [open(tmp_path / f"agent{i}.log", "wb") for i in (1, 2)]  # noqa: SIM115 - closed below
    procs = []
    try:
        with emulator(scen, ports[0], 2):
            procs = [_agent(cfg, i, rt, logs[i - 1]) for i in (1, 2)]
            asyncio.run(asyncio.wait_for(_fly_from_the_ground(cfg, rt, procs), 100))
    finally:
        _stop(procs)
        for f in logs:
            f.close()
    out1 = (tmp_path / "agent1.log").read_text()
    out2 = (tmp_path / "agent2.log").read_text()
    assert "waiting for the ground's start" in out1 and "start from the ground" in out1
    assert "ground land from system 255: ACCEPTED" in out2 and "leaving OFFBOARD: land" in out2
    assert "ground stop from system 255: ACCEPTED" in out1
    assert "landed and disarmed" in out1 and "landed and disarmed" in out2
    assert key.read_text().strip() not in out1 + out2


async def _cli(*args) -> tuple[int, str, str]:
    """The CLI in a subprocess, awaited (the test's own ground station keeps listening meanwhile)."""
    pipe = asyncio.subprocess.PIPE
    proc = await asyncio.create_subprocess_exec(sys.executable, "-m", "swarm_ctl.cli", *args, cwd=ROOT,
                                                stdout=pipe, stderr=pipe)
    out, err = await asyncio.wait_for(proc.communicate(), 60)
    return proc.returncode, out.decode(), err.decode()


async def _until(station, pred, timeout_s, what):
    """Wait for the agents' reports (a silent ground station of the test's own) to satisfy ``pred``."""
    deadline = time.monotonic() + timeout_s
    while True:
        st = status_dict(station.reports, [1, 2, 3], time.monotonic(), station.hub.security_report())
        if pred(st["vehicles"]):
            return st
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}; last {st}")
        await asyncio.sleep(0.2)


async def _local(rt, name):
    """The agent's own status through its local control socket (as `mission status --name agentN`)."""
    return (await request(MissionPaths(rt, name).sock, {"cmd": "status"}, 5.0))["vehicles"][0]


async def _fly_from_the_ground(cfg, rt, procs):
    mission = load_yaml(cfg, MissionConfig)
    bus = mission.bus.model_copy(update={"signing": mission.bus.signing.model_copy(
        update={"key_file": str(cfg.parent / mission.bus.signing.key_file)})})
    async with _Silent(bus) as station:
        st = await _until(station, lambda v: all(v[k].get("phase") == "waiting" and v[k]["link"] == "ok"
                                                 for k in "12"), 40, "both waiting, their vehicles heard")
        assert not st["vehicles"]["1"]["armed"] and st["vehicles"]["1"]["flight_mode"] != "OFFBOARD"
        rc, out, _ = await _cli("ground", "status", "--config", str(cfg))
        assert rc == 1 and "vehicle 3   NOT HEARD" in out, out  # vehicle 3 has no agent
        assert out.count("waiting for start") == 2 and "ground bus signed (key id" in out
        assert "armed no" in out and "rejected bus 0 ground 0" in out

        rc, out, _ = await _cli("ground", "start", "--config", str(cfg), "--timeout-s", "2", "--json")
        res = json.loads(out)
        assert rc == 1, out
        assert [res["vehicles"][k]["result"] for k in "12"] == ["ACCEPTED", "ACCEPTED"]
        assert res["vehicles"]["3"]["result"] is None and res["vehicles"]["3"]["attempts"] > 1
        assert "no acknowledgement from vehicle 3 within 2 s" in res["vehicles"]["3"]["error"]

        st = await _until(station, lambda v: all(v[k].get("phase") == "tracking" and v[k]["target_lock"]
                                                 for k in "12"), 60, "both tracking, target locked")
        v1 = st["vehicles"]["1"]
        assert v1["flight_mode"] == "OFFBOARD" and v1["armed"] and v1["link"] == "ok"
        assert v1["control_mode"] == "track" and v1["neighbours"] == 1 and v1["position_lla"] is not None
        assert v1["rejected"] == {"bus": 0, "ground_commands": 0, "unsigned": 0, "bad_signature": 0,
                                  "replay": 0}
        # the ground is silent from here on: with ground_lost_s off (the default) they fly on
        while (local := await _local(rt, "agent1"))["ground"]["heard_s_ago"] < 4.0:
            await asyncio.sleep(0.2)
        assert local["phase"] == "tracking" and local["ground"]["lost"] is False
        assert local["ground"]["commands"] == {"start ACCEPTED": 1}

        rc, out, err = await _cli("ground", "land", "--config", str(cfg), "--vehicle", "2")
        assert rc == 0 and "vehicle 2: ACCEPTED" in out, out + err
        await _until(station, lambda v: v["2"].get("flight_mode") == "LAND", 10, "vehicle 2 landing")
        rc, out, _ = await _cli("ground", "stop", "--config", str(cfg), "--vehicle", "1")
        assert rc == 0 and "vehicle 1: ACCEPTED" in out, out
        for p in procs:  # a service ends once its vehicle landed and disarmed
            while p.poll() is None:
                await asyncio.sleep(0.2)
            assert p.returncode == 0
        assert station.reports[1].phase_code == PHASE_CODES[Phase.LANDED] and not station.reports[1].armed


class _Silent:
    """The test's own ground station, listening only (no heartbeat: the ground stays silent)."""

    def __init__(self, bus) -> None:
        self.station = GroundStation(bus, system_id=250)

    async def __aenter__(self) -> GroundStation:
        return await self.station.open(heartbeat=False)

    async def __aexit__(self, *exc) -> None:
        await self.station.close()


def test_agent_service_sigterm_while_waiting_ends_cleanly_and_refuses_bad_input(tmp_path):
    """`ground watch` (status lines, its heartbeat heard by the agent); SIGTERM (systemctl stop) on a
    waiting service: exit 0, nothing flown. A system id the mission does not list, an unsigned bus
    off loopback: exit 2 naming the field."""
    ports = free_udp_ports(1)
    rt = tmp_path / "rt"
    scen = write_scenario(tmp_path / "scen.yaml", n=1, start_state="ground", altitude_m=6.0)
    cfg = mission_yaml(tmp_path / "m.yaml", ports, log_dir=tmp_path / "logs", bus_port=free_udp_ports(1)[0],
                       altitude_m=6.0)
    bad = _swarm("agent", "run", "--config", str(cfg), "--vehicle", "9", "--runtime-dir", str(rt))
    assert bad.returncode == 2 and "--vehicle: system id 9 is not one of" in bad.stderr
    lan = _swarm("agent", "run", "--config", str(cfg), "--vehicle", "1", "--bus-interface", "10.11.12.13",
                 "--runtime-dir", str(rt))
    assert lan.returncode == 2 and "bus.allow_unsigned" in lan.stderr and "not loopback" in lan.stderr
    g = _swarm("ground", "status", "--config", str(cfg), "--bus-interface", "10.11.12.13")
    assert g.returncode == 2 and "bus.allow_unsigned" in g.stderr
    with open(tmp_path / "agent.log", "wb") as log, emulator(scen, ports[0], 1):
        proc = _agent(cfg, 1, rt, log)
        try:
            _wait_status(cfg, lambda s: s["vehicles"]["1"].get("phase") == "waiting", 40, "waiting")
            # `ground watch`: the status every period, and its heartbeat reaches the agent
            w = _swarm("ground", "watch", "--config", str(cfg), "--period-s", "1", "--duration-s", "2.5",
                       "--json")
            lines = [json.loads(x) for x in w.stdout.splitlines()]
            assert w.returncode == 0 and len(lines) >= 2, w.stdout + w.stderr
            assert lines[-1]["vehicles"]["1"]["phase"] == "waiting"
            local = json.loads(_swarm("mission", "status", "--json", "--name", "agent1", "--runtime-dir",
                                      str(rt)).stdout)["vehicles"][0]["ground"]
            assert local["heard_s_ago"] is not None and local["heard_s_ago"] < 10 and not local["lost"]
            proc.send_signal(signal.SIGTERM)
            assert proc.wait(timeout=30) == 0
        finally:
            _stop([proc])
    out = (tmp_path / "agent.log").read_text()
    assert "signal SIGTERM" in out and "not armed: nothing to do" in out
