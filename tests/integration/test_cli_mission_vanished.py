"""Vehicles that vanish (emulator killed) never hang `mission stop` or SIGTERM on the mission process.

Regression for a report that `mission stop` hung > 60 s after the emulator had exited and SIGTERM
needed SIGKILL: the stop must end within its deadline, non-zero, naming the vehicle that could not
be confirmed landed; the mission process must exit by itself and leave no PID file / socket.
"""

import os
import signal
from pathlib import Path

import pytest

from swarm_ctl.agent.control_socket import MissionPaths
from tests.integration.test_agent_harness import emulator, mission_yaml, write_scenario
from tests.integration.test_cli_mission_e2e import _cli, _tracking, _wait_status
from tests.ports import free_udp_ports
from tests.support import wait_until

pytestmark = pytest.mark.timeout(60)

STOP_S = 15.0  # deadlines.stop_s of the mission under test: the stop must end before it


def _exited(pid: int) -> bool:
    """True once ``pid`` is gone or a zombie (the detached mission is not our child: no waitpid)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError, IndexError):
        return True
    return state in ("Z", "X")


def _wait_exit(pid: int, timeout_s: float) -> bool:
    return bool(wait_until(lambda: _exited(pid), timeout_s))


def _setup(tmp_path: Path):
    """One airborne emulated vehicle and its mission file (stop deadline STOP_S)."""
    ports = free_udp_ports(1)
    rt = tmp_path / "rt"
    scen = write_scenario(tmp_path / "scen.yaml", n=1, start_state="airborne_hold", altitude_m=6.0)
    cfg = mission_yaml(tmp_path / "m.yaml", ports, log_dir=tmp_path / "logs", bus_port=free_udp_ports(1)[0],
                       altitude_m=6.0)
    cfg.write_text(cfg.read_text().replace("stop_s: 60.0", f"stop_s: {STOP_S}"))
    return ports, rt, scen, cfg


@pytest.fixture
def vanished(tmp_path):
    """A detached mission tracking one vehicle whose emulator was then killed (no goodbye).

    Yields ``(rt, paths, pid)``; the mission process is SIGKILLed afterwards if it is still alive.
    """
    ports, rt, scen, cfg = _setup(tmp_path)
    paths = MissionPaths(rt, "default")
    pid = None
    try:
        with emulator(scen, ports[0], 1) as emu:
            r = _cli("start", "--config", str(cfg), "--detach", rt=rt, timeout=30)
            assert r.returncode == 0, r.stderr
            pid = int(paths.pid.read_text().split()[0])
            _wait_status(rt, _tracking, 20, "tracking")
            emu.kill()
            emu.wait()
        yield rt, paths, pid
    finally:
        if pid is not None and not _exited(pid):
            os.kill(pid, signal.SIGKILL)


@pytest.mark.parametrize("how", ["stop", "sigterm"])
def test_vanished_vehicle_stop_ends_with_reason(vanished, how):
    rt, paths, pid = vanished
    if how == "stop":
        # a hang raises TimeoutExpired: the stop must answer before the mission's stop deadline
        stop = _cli("stop", "--timeout", str(STOP_S + 5.0), rt=rt, timeout=STOP_S)
        assert stop.returncode != 0, stop.stdout
        reason = stop.stdout + stop.stderr
        assert "vehicle1" in reason and "did not complete" in reason, reason
    else:
        os.kill(pid, signal.SIGTERM)
    assert _wait_exit(pid, STOP_S), f"mission process {pid} still running after the stop"
    log = paths.log.read_text(errors="replace")
    assert "vehicle1" in log and "did not complete" in log, log[-2000:]
    if how == "sigterm":
        assert "signal SIGTERM" in log
    assert not paths.pid.exists() and not paths.sock.exists()


def test_second_sigterm_abandons_at_once(vanished):
    _, paths, pid = vanished
    os.kill(pid, signal.SIGTERM)
    # the second signal once the first one is being handled (the stop request is logged)
    assert wait_until(lambda: "stop requested (signal SIGTERM)" in paths.log.read_text(errors="replace"),
                      5.0, period_s=0.05), "first SIGTERM not handled"
    os.kill(pid, signal.SIGTERM)
    # abandoning does not wait for the 5 s command-ACK deadline of the end action
    assert _wait_exit(pid, 4.0), f"mission process {pid} did not abandon on the second SIGTERM"
    assert "abandoning" in paths.log.read_text(errors="replace")
    assert not paths.pid.exists() and not paths.sock.exists()
