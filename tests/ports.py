"""Free UDP ports for the tests, without the probe-then-bind race between test workers.

Probing — bind port 0, read the number, close, hand it out — races: the kernel can give the same
ephemeral port to the next prober (another pytest-xdist worker, or an emulator's own ephemeral local
sockets) before the test binds it. Two workers have met on one swarm-bus port that way: the bus
binds with ``SO_REUSEADDR``, so neither bind failed and the two buses heard each other.

Instead, :func:`free_udp_ports` hands out ports from a range of this process's own:

* the **test window** 10000–19999, minus the ports PX4 SITL and the emulator use by default
  (:data:`RESERVED`: 5600 camera frames, 13000–13299 gimbal links, 14000–14600 payload, API and GCS
  links, 18570–18600 GCS locals) and minus the OS ephemeral range
  (``/proc/sys/net/ipv4/ip_local_port_range``, where every ``bind(port 0)`` lands), is cut into one
  slice per xdist worker (``PYTEST_XDIST_WORKER`` = ``gwK`` of ``PYTEST_XDIST_WORKER_COUNT``); a
  process outside xdist (a single pytest, a tool) takes the whole window. Workers of one session
  never share a port;
* within its slice a process walks forward from a random start (two sessions side by side rarely
  meet), skips a port that is taken — checked by a wildcard bind of UDP and TCP *without*
  ``SO_REUSEADDR``, so a bus socket bound to a multicast group with ``SO_REUSEADDR`` counts as taken —
  and never hands a port out twice;
* the product's own probing stays outside the window: ``sim_bridge.ports.consecutive_free_udp_ports``
  (emulated sweeps, the demo) draws from 20000–31999 and ``free_udp_ports`` / ``bind(port 0)`` from
  the ephemeral range.

A port stays free until the test binds it only because nobody else picks from this slice.
"""

from __future__ import annotations

import os
import random
import socket
import threading

#: the test window [low, high)
WINDOW = (10000, 20000)
#: ports PX4 SITL, the emulator's defaults and the camera frames use (inclusive ranges)
RESERVED = ((5600, 5600), (13000, 13299), (14000, 14600), (18570, 18600))
#: assumed when /proc does not say (Linux's default)
DEFAULT_EPHEMERAL = (32768, 60999)


def ephemeral_range() -> tuple[int, int]:
    """The OS's ephemeral port range (inclusive), from /proc; Linux's default elsewhere."""
    try:
        with open("/proc/sys/net/ipv4/ip_local_port_range") as fh:
            low, high = (int(x) for x in fh.read().split())
        return low, high
    except (OSError, ValueError):
        return DEFAULT_EPHEMERAL


def worker_slice(worker: str | None, count: int | None,
                 ephemeral: tuple[int, int] | None = None) -> list[int]:
    """The ports (ascending) of xdist worker ``worker`` (``"gw3"``) of ``count``; all of the window for
    ``worker`` None. Slices of one session are disjoint and avoid :data:`RESERVED` and ``ephemeral``."""
    lo_e, hi_e = ephemeral if ephemeral is not None else ephemeral_range()
    excluded = (*RESERVED, (lo_e, hi_e))
    ports = [p for p in range(*WINDOW) if not any(a <= p <= b for a, b in excluded)]
    if not ports:
        raise RuntimeError(f"no test ports: the window {WINDOW} lies in the ephemeral range {lo_e}-{hi_e}")
    if worker is None:
        return ports
    k = int(worker.removeprefix("gw")) if worker.removeprefix("gw").isdigit() else 0
    n = max(int(count or 1), k + 1)
    size = len(ports) // n
    return ports[k * size:(k + 1) * size]


def port_is_free(port: int) -> bool:
    """Nothing is bound to ``port`` on any address, UDP or TCP (wildcard bind, no ``SO_REUSEADDR``)."""
    for kind in (socket.SOCK_DGRAM, socket.SOCK_STREAM):
        with socket.socket(socket.AF_INET, kind) as s:
            try:
                s.bind(("", port))
            except OSError:
                return False
    return True


class PortPool:
    """Hands out the ports of one slice: each at most once, each free when handed out."""

    def __init__(self, ports: list[int], start: int | None = None) -> None:
        if not ports:
            raise RuntimeError("empty port slice")
        self.ports = ports
        self._next = random.randrange(len(ports)) if start is None else start % len(ports)
        self._left = len(ports)  # ports not yet looked at (handed out or found taken)
        self._given: set[int] = set()
        self._lock = threading.Lock()

    def take(self, n: int = 1) -> list[int]:
        """``n`` consecutive free ports (vehicle i at ``ports[0] + i``)."""
        with self._lock:
            while self._left >= n:
                i = self._next
                run = self.ports[i:i + n]
                if len(run) < n or run[-1] - run[0] != n - 1:  # at the slice's end or across a gap
                    self._advance(1)
                    continue
                taken = [j for j, p in enumerate(run) if p in self._given or not port_is_free(p)]
                if taken:  # start again after the taken port
                    self._advance(taken[0] + 1)
                    continue
                self._given.update(run)
                self._advance(n)
                return run
            raise RuntimeError(f"this worker's {len(self.ports)} test ports are used up (asked for {n})")

    def _advance(self, k: int) -> None:
        self._next = (self._next + k) % len(self.ports)
        self._left -= k


_pool: PortPool | None = None


def free_udp_ports(n: int = 1) -> list[int]:
    """``n`` consecutive UDP ports on 127.0.0.1, free now and handed out by no one else: from this
    xdist worker's slice of the test window (see the module doc), never twice in a process."""
    global _pool
    if _pool is None:
        _pool = PortPool(worker_slice(os.environ.get("PYTEST_XDIST_WORKER"),
                                      int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))))
    return _pool.take(n)
