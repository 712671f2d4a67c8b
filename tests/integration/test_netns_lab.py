"""The namespace lab (tests/netns.py) itself: the product's bus socket crosses its LAN in both modes,
nothing of it appears in the machine's own namespace, and it leaves nothing behind — processes
included — even when the test body fails."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest

from tests.integration.test_agent_harness import ROOT
from tests.netns import NetnsLab, lab_namespaces, netns_unavailable
from tests.ports import free_udp_ports
from tests.support import wait_until

pytestmark = [pytest.mark.skipif(netns_unavailable() is not None, reason=str(netns_unavailable())),
              pytest.mark.timeout(60)]

PY = sys.executable


def _bus(mode: str, lab: NetnsLab, host, port: int) -> str:
    """The bus section on ``host``'s LAN interface (its loopback when it is not on the LAN); unsigned, so
    it must say so (the product refuses an unsigned bus off loopback otherwise)."""
    if mode == "multicast":
        return json.dumps({"mode": "multicast", "group": "239.255.146.9", "port": port,
                           "interface": host.addr or "127.0.0.1", "allow_unsigned": True})
    return json.dumps({"mode": "broadcast", "port": port, "allow_unsigned": True,
                       "broadcast_address": lab.broadcast_address if host.addr else "127.255.255.255"})


@pytest.mark.parametrize("mode", ["multicast", "broadcast"])
def test_the_bus_socket_crosses_the_lan_between_namespaces(tmp_path, mode):
    port = free_udp_ports(1)[0]
    with NetnsLab() as lab:
        a, b, c = lab.host("a"), lab.host("b"), lab.host("c", lan=False)
        listeners = {h.label: lab.popen(h, [PY, "-m", "tests.integration.bus_watch", "listen",
                                            _bus(mode, lab, h, port),
                                            "--seconds", "3"], log=tmp_path / f"{h.label}.log", cwd=ROOT)
                     for h in (b, c)}
        for h in (b, c):  # each listener says when its socket is open
            assert wait_until(lambda h=h: '"listening"' in (tmp_path / f"{h.label}.log").read_text(), 20), h
        sent = lab.run(a, [PY, "-m", "tests.integration.bus_watch", "beacon", _bus(mode, lab, a, port),
                           "--system-id", "42", "--count", "10", "--period", "0.05"], timeout=20, cwd=ROOT)
        assert sent.returncode == 0, sent.stderr
        for p in listeners.values():
            p.wait(20)
        heard = {k: (tmp_path / f"{k}.log").read_text() for k in listeners}
        got_b = json.loads(heard["b"].strip().splitlines()[-1])
        assert got_b["systems"] == {"42": 10} and got_b["senders"] == [a.addr], heard
        # c is not on the LAN: the same bus on its loopback hears nothing
        assert json.loads(heard["c"].strip().splitlines()[-1])["systems"] == {}, heard


def test_lab_addresses_exist_only_inside_its_namespaces(tmp_path):
    with NetnsLab() as lab:
        a, b = lab.host("a"), lab.host("b", lan=False)
        cable = lab.link(a, b)
        root = subprocess.run(["ip", "-o", "addr"], capture_output=True, text=True).stdout
        links = subprocess.run(["ip", "-o", "link"], capture_output=True, text=True).stdout
        assert "10.231." not in root and "lan0" not in links and "tob" not in links
        inside = lab.run(a, ["ip", "-o", "addr"], timeout=10).stdout
        assert f"{a.addr}/24" in inside and "127.0.0.1/8" in inside  # the loopback is up
        assert cable == ("10.231.128.1", "10.231.128.2") and f"{cable[0]}/30" in inside
        assert f"{cable[1]}/30" in lab.run(b, ["ip", "-o", "addr", "show", "dev", "toa"], timeout=10).stdout


def test_close_kills_everything_and_deletes_the_namespaces_even_on_failure(tmp_path):
    lab = NetnsLab()
    names = []
    with pytest.raises(RuntimeError, match="the test failed"), lab:
        a = lab.host("a")
        lab.host("b")
        names = lab.namespaces()
        # a process that ignores SIGTERM, and one the lab did not start itself (a grandchild)
        lab.popen(a, [PY, "-c", "import signal, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); "
                      "print('ready', flush=True); time.sleep(600)"], log=tmp_path / "stubborn.log")
        lab.popen(a, ["sh", "-c", "sleep 600 & wait"], log=tmp_path / "sh.log")
        stubborn = tmp_path / "stubborn.log"
        ready = wait_until(lambda: len(lab.pids(a)) >= 3 and "ready" in stubborn.read_text(), 10, 0.05)
        assert ready, lab.pids(a)
        pids = lab.pids(a)
        t_fail = time.monotonic()
        raise RuntimeError("the test failed")
    assert time.monotonic() - t_fail >= 4.5  # the stubborn one got its SIGTERM grace, then SIGKILL
    assert len(names) == 3 and not set(names) & set(lab_namespaces())
    for pid in pids:
        assert _gone(pid), f"process {pid} survived the lab"


def _gone(pid: int) -> bool:
    """Not running (no such process, or a zombie waiting for its parent)."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] == "Z"
    except OSError:
        return True
