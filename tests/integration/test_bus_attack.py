"""Issue 11's attack on a 3-UAV emulated mission, judged from the emulator's ground truth.

The emulator (``sim-bridge run`` at 3× real time) sends every vehicle's and the target's GCS
telemetry (their true positions) to a listener here; the mission runs in this event loop; an
adversary process-equivalent (:class:`BusAdversary`, its own sockets, no key) injects for a few
seconds of wall time: a fake neighbour (system 9) and a moved copy of vehicle 2, both 4 m north of
vehicle 1 at every tick; a fake target estimate 60 m east of the swarm's with a tiny covariance;
replays of the recorded bus; frames signed with a foreign key (one of them trying to lock vehicle 2
out with a far-future timestamp); garbage and truncated frames.

Signed (the same mission file plus ``bus.signing.key_file``): no agent ever lists a fake neighbour,
vehicle 1 keeps its range to the target, the estimates stay on the true target, and every
injected frame is counted as rejected with its reason. Unsigned: the same attack visibly moves
vehicle 1 (the check that this test can fail). The key never appears in a log, the status or a
step log.
"""

import asyncio
import contextlib
import json
import logging
import multiprocessing

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from swarm_ctl.agent.lifecycle import Phase
from swarm_ctl.agent.mission import Mission
from swarm_ctl.agent.safety import Mode
from swarm_ctl.config import MissionConfig, load_yaml
from swarm_ctl.geometry.frames import Home, LocalGeodetic
from swarm_ctl.wire.signing import read_key_file, write_key_file
from tests.integration.bus_adversary import BusAdversary
from tests.integration.test_agent_harness import (
    emulator,
    mission_yaml,
    wait_until,
    write_scenario,
)
from tests.ports import free_udp_ports

pytestmark = pytest.mark.timeout(180)

TARGET_SYSID = 200
SPEED = 3.0  # emulator × real time (lighter than the usual 6× on the loaded 2-core machine)
ATTACK_WALL_S = 4.0  # ≈ 12 s of vehicle time


def _truth_process(port: int, conn) -> None:
    """Child process: decode the emulator's GCS telemetry (≈ 1500 frames/s at 3×, which would load
    the mission's event loop in this process) and send the latest GLOBAL_POSITION_INT of every
    system to the parent every 20 ms. Ends when the parent closes the pipe or after 150 s."""
    import socket as _socket
    import time as _time

    sock = _socket.socket(_socket.AF_INET, _socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", port))
    sock.settimeout(0.02)
    parser = mavlink2.MAVLink(None)
    parser.robust_parsing = True
    geo: dict[int, tuple[float, float, float]] = {}
    conn.send("ready")
    end = _time.monotonic() + 150.0
    next_send = 0.0
    try:
        while _time.monotonic() < end:
            try:
                data, _ = sock.recvfrom(65535)
                for m in parser.parse_buffer(data) or []:
                    if m.get_type() == "GLOBAL_POSITION_INT":
                        geo[m.get_srcSystem()] = (m.lat / 1e7, m.lon / 1e7, m.alt / 1000.0)
            except TimeoutError:
                pass
            if _time.monotonic() >= next_send and geo:
                next_send = _time.monotonic() + 0.02
                conn.send(dict(geo))
    except (BrokenPipeError, EOFError, OSError):
        pass
    finally:
        sock.close()


class Truth:
    """Latest true geodetic position of every system on the emulator's GCS link (from the child)."""

    def __init__(self, port: int) -> None:
        ctx = multiprocessing.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_truth_process, args=(port, child), daemon=True)
        self._proc.start()
        child.close()
        if not self._conn.poll(20.0) or self._conn.recv() != "ready":
            raise AssertionError("truth listener did not start")
        self.geo: dict[int, tuple[float, float, float]] = {}
        asyncio.get_running_loop().add_reader(self._conn.fileno(), self._read)

    def _read(self) -> None:
        try:
            while self._conn.poll():
                self.geo = self._conn.recv()
        except (EOFError, OSError):
            asyncio.get_running_loop().remove_reader(self._conn.fileno())

    def ned(self, sysid: int, frame: LocalGeodetic) -> np.ndarray:
        return frame.to_ned(*self.geo[sysid])

    def close(self) -> None:
        with contextlib.suppress(Exception):
            asyncio.get_running_loop().remove_reader(self._conn.fileno())
        self._conn.close()
        self._proc.join(3.0)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(3.0)


def _tracking(a) -> bool:
    return a.phase is Phase.TRACKING and a.decision.mode is Mode.TRACK and a.stats.detections > 5


async def _fly_under_attack(tmp_path, signed: bool):
    ports = free_udp_ports(3)
    gcs_port, bus_port = free_udp_ports(2)
    scen = write_scenario(tmp_path / "scen.yaml", n=3, start_state="airborne_hold")
    path = mission_yaml(tmp_path / "mission.yaml", ports, log_dir=tmp_path / "logs", bus_port=bus_port,
                        end_action="hold")
    group = f"239.255.146.{bus_port % 250 + 1}"
    key_hex = None
    if signed:
        key_hex = write_key_file(tmp_path / "bus.key").hex()
        text = path.read_text().replace(f"group: {group}}}",
                                        f"group: {group}, signing: {{key_file: {tmp_path / 'bus.key'}}}}}")
        assert "signing" in text
        path.write_text(text)
    cfg = load_yaml(path, MissionConfig)
    assert cfg.bus.signing.enabled is signed
    truth = Truth(gcs_port)
    with emulator(scen, ports[0], 3, speed=SPEED, gcs_port=gcs_port):
        mission = Mission(cfg, name="attack", runtime=str(tmp_path / "rt"), handle_signals=False)
        task = asyncio.create_task(mission.run())
        adv = None
        try:
            agents = mission.agents
            await wait_until(lambda: all(_tracking(a) for a in agents), 60, "3 vehicles tracking")
            await wait_until(lambda: all(len(a._neighbour_ids) == 2 for a in agents), 15, "both neighbours")
            await wait_until(lambda: {1, 2, 3, TARGET_SYSID} <= set(truth.geo), 10, "ground truth")
            frame = LocalGeodetic.about(Home(*truth.geo[TARGET_SYSID]))
            own_frames = [LocalGeodetic.about(a.bus.home) for a in agents]

            def est_errors() -> list[float]:
                """Each agent's estimate vs the true target, in that agent's own NED frame (m)."""
                return [float(np.linalg.norm(a.perception.ukf.pos_ned_m[:2] - truth.ned(TARGET_SYSID, f)[:2]))
                        for a, f in zip(agents, own_frames, strict=True)]

            await wait_until(lambda: max(est_errors()) < 5.0, 40, "estimates on the true target")

            def ranges() -> list[float]:
                tgt = truth.ned(TARGET_SYSID, frame)[:2]
                return [float(np.linalg.norm(truth.ned(s, frame)[:2] - tgt)) for s in (1, 2, 3)]

            d_q = cfg.control.desired_distance_m
            # the emulator's layout starts the vehicles 115–170 m out: let the formation settle on d_q
            settled = []
            try:
                await wait_until(lambda: (settled.append(max(abs(r - d_q) for r in ranges()) < 10.0) or True)
                                 and len(settled) > 20 and all(settled[-20:]), 40, "formation settled on d_q")
            except AssertionError as exc:
                raise AssertionError(f"{exc}: ranges {ranges()}, modes "
                                     f"{[a.decision.mode.value for a in agents]}") from None

            def sample() -> dict:
                pos = {s: truth.ned(s, frame)[:2] for s in (1, 2, 3, TARGET_SYSID)}
                rng = {s: float(np.linalg.norm(pos[s] - pos[TARGET_SYSID])) for s in (1, 2, 3)}
                sep = min(float(np.linalg.norm(pos[i] - pos[j])) for i, j in ((1, 2), (1, 3), (2, 3)))
                return {"range": rng, "sep": sep, "est": est_errors(), "v1": pos[1],
                        "nb": sorted({n for a in agents for n in a._neighbour_ids})}

            before = [sample()]
            for _ in range(10):  # 0.5 s wall (3 s vehicle) of undisturbed flight
                await asyncio.sleep(0.05)
                before.append(sample())
            adv = BusAdversary(group, bus_port, victim=1, impersonate=2, fake=9, rate_hz=20.0).open()
            run = adv.start(ATTACK_WALL_S)
            during = []
            while not run.done():
                await asyncio.sleep(0.05)
                during.append(sample())
            await run
            hub = mission.bus_hub  # the last injections arrive (counted; at most a loaded second)
            if signed:
                await wait_until(lambda: sum(hub.rejected.values()) >= sum(adv.sent.values()), 10,
                                 f"every injection counted: sent {dict(adv.sent)}, {hub.rejected}")
            else:
                await wait_until(lambda: hub.rejected["garbage"] >= adv.sent["garbage"], 5,
                                 f"garbage counted: sent {dict(adv.sent)}, {hub.rejected}")
            status = mission.status()
            mission.request_stop("test")
            rc = await asyncio.wait_for(task, 40)
        finally:
            if adv is not None:
                adv.close()
            if not task.done():
                task.cancel()
            truth.close()
    assert rc == 0, mission.result_reason
    return mission, adv, before, during, status, key_hex


def _summary(before, during):
    r0 = np.mean([s["range"][1] for s in before])
    dev = max(abs(s["range"][1] - r0) for s in during)
    moved = max(float(np.linalg.norm(s["v1"] - during[0]["v1"])) for s in during)
    return {"range0": r0, "range_dev_max": dev, "v1_moved_max": moved,
            "sep_min": min(s["sep"] for s in during), "est_err_max": max(max(s["est"]) for s in during),
            # median over the attack of the worst agent's error: robust to the short excursions the
            # estimates make without any attack (seen up to ≈ 20 m for < 0.5 s wall)
            "est_err_median": float(np.median([max(s["est"]) for s in during])),
            "neighbours": sorted({n for s in during for n in s["nb"]})}


def test_signed_bus_3uav_mission_is_unaffected_and_counts_every_injection(tmp_path, caplog):
    caplog.set_level(logging.DEBUG)
    mission, adv, before, during, status, key_hex = asyncio.run(_fly_under_attack(tmp_path, signed=True))
    s = _summary(before, during)
    print("signed:", s, dict(adv.sent))
    assert adv.sent["unsigned"] > 50 and adv.sent["replay"] > 20 and adv.sent["bad signature"] > 50
    assert s["neighbours"] == [1, 2, 3]              # no agent ever listed the fake 9
    assert s["range_dev_max"] < 10.0, s              # vehicle 1 keeps its place in the formation
    assert s["sep_min"] > 8.0, s                     # min_separation_m of the mission
    assert s["est_err_median"] < 8.0, s              # the fake estimate 60 m away never got in
    hub = mission.bus_hub
    assert hub.rejected["unsigned"] == adv.sent["unsigned"], (hub.rejected, adv.sent)
    assert hub.rejected["bad signature"] == adv.sent["bad signature"], (hub.rejected, adv.sent)
    assert hub.rejected["replay"] + hub.rejected["outside window"] == adv.sent["replay"], hub.rejected
    assert hub.rejected["garbage"] == adv.sent["garbage"], hub.rejected
    assert status["bus"]["signed"] and status["bus"]["rejected"] == sum(adv.sent.values())
    # the key is nowhere: logs, status, step logs, emulator log
    assert read_key_file(tmp_path / "bus.key").hex() == key_hex
    texts = [r.getMessage() for r in caplog.records] + [json.dumps(status)]
    texts += [p.read_text() for p in (tmp_path / "logs").glob("*.jsonl")]
    texts += [p.read_text(errors="replace") for p in tmp_path.glob("*.log")]
    for t in texts:
        assert key_hex not in t and key_hex.upper() not in t
    assert any("rejected (unsigned)" in t for t in texts)


def test_unsigned_bus_same_attack_moves_the_swarm(tmp_path):
    mission, adv, before, during, status, _ = asyncio.run(_fly_under_attack(tmp_path, signed=False))
    s = _summary(before, during)
    print("unsigned:", s, dict(adv.sent))
    assert 9 in s["neighbours"], s                   # the fake neighbour is believed
    assert s["range_dev_max"] > 15.0, s              # vehicle 1 is pushed out of the formation
    assert s["est_err_median"] > 20.0, s             # the fake estimate drags the estimates
    assert not status["bus"]["signed"] and status["bus"]["rejected_by_reason"].keys() <= {"garbage"}
