"""`swarm-ctl mission` error paths (no emulator needed): bad config, unreachable endpoint, clash."""


import pytest

from swarm_ctl.agent.control_socket import MissionLock, MissionPaths, runtime_dir
from swarm_ctl.cli import main
from tests.ports import free_udp_ports


@pytest.fixture
def rt(tmp_path, monkeypatch):
    d = tmp_path / "rt"
    monkeypatch.setenv("SWARM_CTL_RUNTIME_DIR", str(d))
    return d


def test_bad_config_names_the_field(tmp_path, rt, capsys):
    p = tmp_path / "bad.yaml"
    p.write_text("vehicles:\n  - {url: 'udpin://0.0.0.0:1', system_id: 1}\nswarm:\n  k_gain: -3\n")
    assert main(["mission", "start", "--config", str(p)]) == 2
    err = capsys.readouterr().err
    assert "swarm.k_gain" in err and str(p) in err


def test_missing_config_file(tmp_path, rt, capsys):
    assert main(["mission", "start", "--config", str(tmp_path / "nope.yaml")]) == 2
    assert "file not found" in capsys.readouterr().err


def test_unreachable_endpoint_clear_error_after_deadline(tmp_path, rt, capsys):
    port, bus_port = free_udp_ports(2)
    p = tmp_path / "m.yaml"
    p.write_text(f"vehicles:\n  - {{url: 'udpin://127.0.0.1:{port}', system_id: 7}}\n"
                 f"deadlines: {{connect_s: 0.5, position_s: 0.5}}\nlog_dir: {tmp_path / 'logs'}\n"
                 f"bus: {{port: {bus_port}}}\n")
    assert main(["mission", "start", "--config", str(p)]) == 1
    err = capsys.readouterr().err
    assert f"no usable vehicle on udpin://127.0.0.1:{port}" in err and "missing: heartbeat" in err
    assert "system id 7" in err


def test_second_mission_on_same_endpoints_is_refused(tmp_path, rt, capsys):
    port = free_udp_ports(2)[0]  # port + 1 too
    url = f"udpin://0.0.0.0:{port}"
    held = MissionLock(MissionPaths(runtime_dir(), "other"), [url]).acquire()
    try:
        rc = main(["mission", "start", "--vehicles", "1", "--base-port", str(port), "--name", "mine"])
        assert rc == 3
        assert "already running on endpoint" in capsys.readouterr().err
        # same name refused too
        rc = main(["mission", "start", "--vehicles", "1", "--base-port", str(port + 1), "--name", "other"])
        assert rc == 3
    finally:
        held.release()


def test_status_and_stop_without_mission(rt, capsys):
    assert main(["mission", "status"]) == 1
    assert "no mission is running" in capsys.readouterr().err
    assert main(["mission", "status", "--json"]) == 1
    assert '"ok": false' in capsys.readouterr().out
    assert main(["mission", "stop"]) == 1
