"""`swarm-ctl mission start --detach / status / stop` end to end against the emulator, and SIGTERM."""

import asyncio
import os
import signal
import subprocess
import sys

import pytest

from swarm_ctl.agent.control_socket import MissionError, MissionPaths, request
from tests.integration.test_agent_harness import ROOT, emulator, mission_yaml, write_scenario
from tests.ports import free_udp_ports
from tests.support import wait_until

pytestmark = pytest.mark.timeout(90)


def _cli(*args, rt, timeout=60):
    return subprocess.run([sys.executable, "-m", "swarm_ctl.cli", "mission", *args, "--runtime-dir", str(rt)],
                          cwd=ROOT, capture_output=True, text=True, timeout=timeout, env=dict(os.environ))


def _wait_status(rt, pred, timeout_s, what):
    """Poll the control socket in-process (the CLI's status is exercised separately below)."""
    paths = MissionPaths(rt, "default")
    last = [None]

    def poll():
        try:
            last[0] = asyncio.run(request(paths.sock, {"cmd": "status"}, 5.0))
        except MissionError:
            return None
        return last[0] if pred(last[0]) else None

    got = wait_until(poll, timeout_s)
    if got is None:
        raise AssertionError(f"timed out waiting for {what}; last status {last[0]}")
    return got


def _tracking(st) -> bool:
    return all(v["phase"] == "tracking" and v["control_mode"] == "track" for v in st["vehicles"])


def test_detach_status_stop_end_to_end(tmp_path):
    ports = free_udp_ports(2)
    rt = tmp_path / "rt"
    scen = write_scenario(tmp_path / "scen.yaml", n=2, start_state="airborne_hold", altitude_m=6.0)
    cfg = mission_yaml(tmp_path / "m.yaml", ports, log_dir=tmp_path / "logs", bus_port=free_udp_ports(1)[0],
                       altitude_m=6.0)
    # a signed bus: `swarm-ctl keygen` writes the key owner-only, --bus-key-file names it
    key_path = tmp_path / "bus.key"
    kg = subprocess.run([sys.executable, "-m", "swarm_ctl.cli", "keygen", str(key_path)], cwd=ROOT,
                        capture_output=True, text=True, timeout=30)
    assert kg.returncode == 0 and "key id" in kg.stdout, kg.stderr
    assert key_path.stat().st_mode & 0o777 == 0o600
    key_hex = key_path.read_text().strip()
    outputs = [kg.stdout + kg.stderr]
    with emulator(scen, ports[0], 2):
        r = _cli("start", "--config", str(cfg), "--detach", "--bus-key-file", str(key_path), rt=rt)
        outputs.append(r.stdout + r.stderr)
        assert r.returncode == 0, r.stderr
        assert "started in the background" in r.stdout
        st = _wait_status(rt, _tracking, 60, "both vehicles tracking")
        v = st["vehicles"][0]
        assert v["link"] == "ok" and v["flight_mode"] == "OFFBOARD" and v["armed"] is True
        assert {"pos_ned_m", "e_a", "neighbours"} <= set(v)
        assert st["bus"]["signed"] and st["bus"]["accepted"] > 0 and st["bus"]["rejected"] == 0
        assert st["bus"]["key_id"] in kg.stdout
        human = _cli("status", rt=rt)
        js = _cli("status", "--json", rt=rt)
        outputs += [human.stdout + human.stderr, js.stdout + js.stderr]
        assert human.returncode == 0 and "vehicle1" in human.stdout and "OFFBOARD" in human.stdout
        assert "swarm bus signed (key id" in human.stdout
        # a second mission on the same endpoints is refused
        again = _cli("start", "--config", str(cfg), "--name", "second", rt=rt)
        assert again.returncode == 3 and "already running on endpoint" in again.stderr
        stop = _cli("stop", rt=rt, timeout=80)
        assert stop.returncode == 0, stop.stderr + stop.stdout
        assert "vehicle1: landed" in stop.stdout and "vehicle2: landed" in stop.stdout
        after = _cli("status", rt=rt)
        assert after.returncode == 1 and "no mission is running" in after.stderr
    # the key never leaks: CLI output, status, the detached mission's log, step logs
    outputs += [stop.stdout + stop.stderr, (rt / "default.log").read_text(errors="replace")]
    outputs += [p.read_text() for p in (tmp_path / "logs").glob("*.jsonl")]
    assert any("MAVLink 2 signed (key id" in o for o in outputs)  # the mission's log says so
    for o in outputs:
        assert key_hex not in o and key_hex.upper() not in o
    assert (rt / "default.log").stat().st_mode & 0o777 == 0o600


def test_link_signing_required_refuses_a_vehicle_that_does_not_sign(tmp_path, monkeypatch):
    """The emulator, like PX4, has no MAVLink signing: with link_signing required the mission refuses
    to fly it (exit 1, the reason named) — the key comes from an environment variable."""
    ports = free_udp_ports(1)
    rt = tmp_path / "rt"
    scen = write_scenario(tmp_path / "scen.yaml", n=1, start_state="airborne_hold", altitude_m=6.0)
    cfg = mission_yaml(tmp_path / "m.yaml", ports, log_dir=tmp_path / "logs", bus_port=free_udp_ports(1)[0],
                       altitude_m=6.0)
    key_hex = bytes(range(32)).hex()
    monkeypatch.setenv("SWARM_TEST_KEY", key_hex)
    with emulator(scen, ports[0], 1):
        r = _cli("start", "--config", str(cfg), "--bus-key-env", "SWARM_TEST_KEY",
                 "--link-signing", "required", rt=rt)
    assert r.returncode == 1, r.stdout + r.stderr
    assert "does not sign" in r.stderr and key_hex not in r.stdout + r.stderr
    missing = _cli("start", "--config", str(cfg), "--bus-key-env", "SWARM_NO_SUCH_KEY", rt=rt)
    assert missing.returncode == 2 and "SWARM_NO_SUCH_KEY is not set" in missing.stderr


def test_sigterm_on_foreground_mission_is_mission_stop(tmp_path):
    ports = free_udp_ports(1)
    rt = tmp_path / "rt"
    scen = write_scenario(tmp_path / "scen.yaml", n=1, start_state="airborne_hold", altitude_m=6.0)
    cfg = mission_yaml(tmp_path / "m.yaml", ports, log_dir=tmp_path / "logs", bus_port=free_udp_ports(1)[0],
                       end_action="land", altitude_m=6.0)
    with emulator(scen, ports[0], 1):
        proc = subprocess.Popen([sys.executable, "-m", "swarm_ctl.cli", "mission", "start",
                                 "--config", str(cfg), "--runtime-dir", str(rt)], cwd=ROOT,
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        try:
            _wait_status(rt, _tracking, 40, "tracking")
            proc.send_signal(signal.SIGTERM)
            out, _ = proc.communicate(timeout=60)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        assert proc.returncode == 0, out
        assert "signal SIGTERM" in out and "landed and disarmed" in out
