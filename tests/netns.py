"""Linux network namespaces for tests that look like the field: one namespace per machine, a LAN.

A :class:`NetnsLab` is a set of network namespaces named ``<prefix><pid>x<n>-<host>`` (unique per
process and per lab), each with its loopback up, optionally joined to one virtual LAN: a bridge
``br0`` in the lab's own ``-lan`` namespace, and per host a veth pair created directly in the two
namespaces (``lan0`` in the host, ``<host>`` on the bridge) — no interface, address or route of the
lab ever exists in the machine's own namespace, so nothing it sends can leave the machine or reach
any host address but its own namespaces' (and their 127.0.0.0/8). Addresses come from
:data:`LAN_NET` (10.231.0.0/24), the k-th host to join the LAN at ``10.231.0.<k+1>``; a
point-to-point cable between two hosts (:meth:`NetnsLab.link`) gets the next /30 of
:data:`LINK_NET` (10.231.128.0/17). The bridge floods
multicast (``mcast_snooping 0``: no IGMP querier runs on it) and broadcast, like a Wi-Fi mesh.

Processes run in a namespace through ``ip netns exec NS argv`` (it execs, so the process's pid is
the command's: ``kill -9`` hits the program itself), each in its own session, output to a log file.
:meth:`NetnsLab.close` — also on failure, and for stale labs of dead test processes
(:func:`sweep_stale`) — kills every process still in the lab's namespaces (``ip netns pids``) and
deletes the namespaces, which removes their links. No kernel ``netem``: impair links in userspace
(``sim-bridge run --radio``). A started process gets ``PR_SET_PDEATHSIG`` = SIGKILL, so a test
process that dies without cleaning up takes its processes with it.

    with NetnsLab() as lab:
        lan = lab.lan()                        # the bridge namespace
        a, b = lab.host("a", lan=True), lab.host("b", lan=True)
        addr_a, addr_b = lab.link(a, b)        # also a point-to-point cable (10.231.128.x/30)
        p = lab.popen(a, ["python", "-m", "..."], log=path)
        r = lab.run(b, ["swarm-ctl", "mission", "status"], timeout=10)

:func:`netns_unavailable` says why namespaces cannot be made here (not root, no ``ip``, no
CAP_NET_ADMIN) — the tests' module-level skip reason.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import ipaddress
import itertools
import os
import re
import shutil
import signal
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

#: the lab's LAN and its point-to-point links (/30 each), inside its namespaces only
LAN_NET = ipaddress.ip_network("10.231.0.0/24")
LINK_NET = ipaddress.ip_network("10.231.128.0/17")
PREFIX = "swt"
IP = "ip"
_labs = itertools.count()
PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:
    """preexec_fn: SIGKILL this child when the thread that started it ends (a test process killed
    before its cleanup must not leave vehicles flying); kept across ``ip netns exec``'s exec."""
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)


def _ip(*args: str, check: bool = True, timeout: float = 10.0) -> subprocess.CompletedProcess:
    r = subprocess.run([IP, *args], capture_output=True, text=True, timeout=timeout)
    if check and r.returncode != 0:
        raise NetnsError(f"ip {' '.join(args)}: {r.stderr.strip() or r.returncode}")
    return r


class NetnsError(RuntimeError):
    """An ``ip`` command of the lab failed."""


@functools.cache
def netns_unavailable() -> str | None:
    """None when this process can create network namespaces, else why not (a skip reason)."""
    if shutil.which(IP) is None:
        return "no `ip` command (iproute2) on PATH"
    if os.geteuid() != 0:
        return f"network namespaces need root (CAP_NET_ADMIN); running as uid {os.geteuid()}"
    probe = f"{PREFIX}{os.getpid()}xprobe"
    try:
        r = _ip("netns", "add", probe, check=False)
        if r.returncode != 0:
            return f"cannot create a network namespace: {r.stderr.strip()}"
        r = _ip("-n", probe, "link", "add", "br0", "type", "bridge", check=False)
        if r.returncode != 0:
            return f"cannot create a bridge in a network namespace: {r.stderr.strip()}"
    finally:
        _ip("netns", "del", probe, check=False)
    return None


def lab_namespaces() -> list[str]:
    """Every namespace with the lab prefix now present (any process's)."""
    r = _ip("netns", "list", check=False)
    names = [line.split()[0] for line in r.stdout.splitlines() if line.strip()]
    return [n for n in names if n.startswith(PREFIX)]


def _kill_all_in(ns: str) -> None:
    """SIGKILL every process in namespace ``ns`` (the lab's own: nothing else runs in it)."""
    r = _ip("netns", "pids", ns, check=False)
    for pid in (int(x) for x in r.stdout.split() if x.isdigit()):
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)


def sweep_stale() -> list[str]:
    """Delete the namespaces of labs whose test process is gone (a test killed before its cleanup)."""
    gone = []
    for ns in lab_namespaces():
        m = re.match(rf"{PREFIX}(\d+)x", ns)
        if m is None or Path(f"/proc/{m.group(1)}").exists():
            continue
        _kill_all_in(ns)
        _ip("netns", "del", ns, check=False)
        gone.append(ns)
    return gone


@dataclass
class Host:
    """One namespace of a lab ("a machine"): its name, and its LAN address if it is on the LAN."""

    ns: str
    label: str
    addr: str | None = None

    def argv(self, argv: list[str]) -> list[str]:
        """``argv`` run in this namespace."""
        return [IP, "netns", "exec", self.ns, *map(str, argv)]


@dataclass
class NetnsLab:
    """Namespaces, a LAN and the processes in them; everything goes in :meth:`close`."""

    prefix: str = PREFIX
    hosts: dict[str, Host] = field(default_factory=dict)
    procs: list[subprocess.Popen] = field(default_factory=list)
    _lan: Host | None = None

    def __post_init__(self) -> None:
        self.tag = f"{self.prefix}{os.getpid()}x{next(_labs)}"
        self._next_addr = 2  # .1 stays free (a router's usual address)
        self._links = LINK_NET.subnets(new_prefix=30)

    # ---- building --------------------------------------------------------------------------
    def _namespace(self, label: str) -> Host:
        if label in self.hosts:
            raise NetnsError(f"host {label!r} already exists in lab {self.tag}")
        if not re.fullmatch(r"[a-z][a-z0-9]{0,7}", label):
            raise NetnsError(f"host label {label!r}: 1-8 lowercase letters/digits (an interface name)")
        ns = f"{self.tag}-{label}"
        _ip("netns", "add", ns)
        host = Host(ns, label)
        _ip("-n", ns, "link", "set", "dev", "lo", "up")
        return host

    def lan(self) -> Host:
        """The LAN's namespace with its bridge (created on first use)."""
        if self._lan is None:
            lan = self._namespace("lan")
            self._lan = lan
            _ip("-n", lan.ns, "link", "add", "br0", "type", "bridge")
            _ip("-n", lan.ns, "link", "set", "dev", "br0", "type", "bridge", "mcast_snooping", "0")
            _ip("-n", lan.ns, "link", "set", "dev", "br0", "up")
        return self._lan

    def host(self, label: str, lan: bool = True) -> Host:
        """A new namespace ``label`` (loopback up); with ``lan`` joined to the LAN as ``lan0`` with the
        next address of :data:`LAN_NET`."""
        if label == "lan":
            raise NetnsError("'lan' is the LAN's own namespace (lab.lan())")
        host = self._namespace(label)
        self.hosts[label] = host
        if lan:
            bridge = self.lan()
            if self._next_addr >= LAN_NET.num_addresses - 1:
                raise NetnsError(f"lab {self.tag}: the LAN {LAN_NET} is full")
            addr = str(LAN_NET[self._next_addr])
            self._next_addr += 1
            # both ends made in their namespaces: the pair never exists in the machine's namespace
            _ip("link", "add", "lan0", "netns", host.ns, "type", "veth", "peer", "name", label,
                "netns", bridge.ns)
            _ip("-n", bridge.ns, "link", "set", "dev", label, "master", "br0")
            _ip("-n", bridge.ns, "link", "set", "dev", label, "up")
            _ip("-n", host.ns, "addr", "add", f"{addr}/{LAN_NET.prefixlen}", "dev", "lan0")
            _ip("-n", host.ns, "link", "set", "dev", "lan0", "up")
            host.addr = addr
        return host

    def link(self, a: Host, b: Host) -> tuple[str, str]:
        """A point-to-point cable between ``a`` and ``b`` (a veth ``to<b>`` in a, ``to<a>`` in b, the
        next /30 of :data:`LINK_NET`): (a's address, b's address)."""
        net = next(self._links)
        addr_a, addr_b = str(net[1]), str(net[2])
        _ip("link", "add", f"to{b.label}", "netns", a.ns, "type", "veth", "peer", "name", f"to{a.label}",
            "netns", b.ns)
        for host, dev, addr in ((a, f"to{b.label}", addr_a), (b, f"to{a.label}", addr_b)):
            _ip("-n", host.ns, "addr", "add", f"{addr}/30", "dev", dev)
            _ip("-n", host.ns, "link", "set", "dev", dev, "up")
        return addr_a, addr_b

    @property
    def broadcast_address(self) -> str:
        return str(LAN_NET.broadcast_address)

    # ---- processes -------------------------------------------------------------------------
    def popen(self, host: Host, argv: list[str], log: Path, env: dict | None = None,
              cwd: Path | None = None) -> subprocess.Popen:
        """Start ``argv`` in ``host``'s namespace, its own session, stdout+stderr to ``log``; killed if
        the calling thread ends first (call from the test's main thread)."""
        with open(log, "ab") as fh:
            proc = subprocess.Popen(host.argv(argv), stdout=fh, stderr=subprocess.STDOUT,
                                    stdin=subprocess.DEVNULL, start_new_session=True, env=env, cwd=cwd,
                                    preexec_fn=_die_with_parent)  # noqa: PLW1509 - async-signal-safe prctl
        proc.log_path = log  # type: ignore[attr-defined]
        self.procs.append(proc)
        return proc

    def run(self, host: Host, argv: list[str], timeout: float, env: dict | None = None,
            cwd: Path | None = None) -> subprocess.CompletedProcess:
        """Run ``argv`` in ``host``'s namespace to completion (killed at ``timeout``; output captured)."""
        return subprocess.run(host.argv(argv), capture_output=True, text=True, timeout=timeout, env=env,
                              cwd=cwd, stdin=subprocess.DEVNULL)

    def pids(self, host: Host) -> list[int]:
        """Every process now in ``host``'s namespace."""
        return [int(x) for x in _ip("netns", "pids", host.ns, check=False).stdout.split() if x.isdigit()]

    @staticmethod
    def stop(proc: subprocess.Popen, sig: int = signal.SIGTERM, timeout_s: float = 10.0) -> int:
        """Signal ``proc``'s session, wait ``timeout_s``, then SIGKILL it; its exit code."""
        if proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, sig)
            try:
                proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(5)
        return proc.returncode

    # ---- teardown --------------------------------------------------------------------------
    def namespaces(self) -> list[str]:
        return [n for n in lab_namespaces() if n.startswith(self.tag + "-")]

    def close(self) -> None:
        """Stop the lab's processes (SIGTERM, then SIGKILL), kill anything left in its namespaces,
        delete the namespaces (their veths and the bridge go with them). Safe to call twice."""
        alive = [p for p in self.procs if p.poll() is None]
        for proc in alive:  # all at once: one grace period, not one each
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGTERM)
        deadline = time.monotonic() + 5.0
        for proc in alive:
            try:
                proc.wait(max(0.01, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                self.stop(proc, signal.SIGKILL, 5.0)
        for ns in self.namespaces():
            _kill_all_in(ns)
        for ns in self.namespaces():
            _ip("netns", "del", ns, check=False)
        self.hosts.clear()
        self._lan = None

    def __enter__(self) -> NetnsLab:
        sweep_stale()
        return self

    def __exit__(self, *exc) -> None:
        self.close()
