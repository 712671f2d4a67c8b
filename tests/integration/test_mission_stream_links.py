"""A mission file whose vehicles are ``tcpout://`` and ``serial://`` flies the emulator end to end:
``swarm-ctl mission start --detach`` from the ground → arm, take off, OFFBOARD, track → ``mission status``
shows each link's transport and bytes → ``mission stop`` → landed and disarmed. The emulator serves
its vehicles as a flight controller would (``sim-bridge run --api-link tcp|serial``)."""

import re

import pytest

from tests.integration.test_agent_harness import emulator, mission_yaml, write_scenario
from tests.integration.test_cli_mission_e2e import _cli, _tracking, _wait_status
from tests.ports import free_udp_ports

pytestmark = pytest.mark.timeout(150)


@pytest.mark.parametrize("api_link", ["tcp", "serial"])
def test_a_mission_over_a_stream_link_flies_from_the_ground_and_lands(api_link, tmp_path):
    tcp_port, bus_port = free_udp_ports(2)  # a free number for the TCP server as well
    rt = tmp_path / "rt"
    scen = write_scenario(tmp_path / "scen.yaml", n=1, altitude_m=8.0)
    extra = ("--api-link", "tcp", "--tcp-base-port", str(tcp_port)) if api_link == "tcp" else \
        ("--api-link", "serial", "--serial-dir", str(tmp_path))
    url = (f"tcpout://127.0.0.1:{tcp_port}" if api_link == "tcp"
           else f"serial://{tmp_path}/vehicle1:921600")
    cfg = mission_yaml(tmp_path / "m.yaml", [1], log_dir=tmp_path / "logs", bus_port=bus_port, altitude_m=8.0)
    cfg.write_text(re.sub(r"url: '[^']*'", f"url: '{url}'", cfg.read_text()))
    with emulator(scen, 0, 1, extra_args=extra) as emu:
        r = _cli("start", "--config", str(cfg), "--detach", rt=rt, timeout=60)
        assert r.returncode == 0, r.stdout + r.stderr
        try:
            st = _wait_status(rt, _tracking, 90, "tracking from the ground")
            wire = st["vehicles"][0]["wire"]
            assert wire["transport"] == ("tcpout" if api_link == "tcp" else "serial"), wire
            assert wire["bytes_in_s"] > 1000 and wire["starved"] == {}, wire
            status = _cli("status", rt=rt)
            assert f"link {wire['transport']}" in status.stdout, status.stdout
        finally:
            stop = _cli("stop", rt=rt, timeout=90)
        assert stop.returncode == 0, stop.stdout + stop.stderr
        assert "landed" in stop.stdout, stop.stdout
    log = emu.log_path.read_text(errors="replace")
    assert "Traceback" not in log, log[-2000:]
