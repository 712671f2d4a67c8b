"""PX4 SITL's UDP port layout, in one place, and free-port helpers for tests and tools.

PX4 (``ROMFS/px4fmu_common/init.d-posix/px4-rc.mavlink``), instance ``i`` (0-based, system id
``i + 1``) binds the ``*_LOCAL_BASE + i`` ports and sends to 127.0.0.1 on the remote ones:

* offboard / API link ("onboard" mode): local 14580 + i -> remote 14540 + i (from instance 10 on
  all send to 14549);
* GCS link ("normal" mode + 50 Hz position/attitude streams): local 18570 + i -> remote 14550;
* onboard payload (camera) link: local 14280 + i -> remote 14030 + i;
* gimbal link (PX4 talks to a MAVLink gimbal device): local 13030 + i -> remote 13280 + i.

:class:`Px4Ports` is that layout for one real PX4 instance (:mod:`sim_bridge.px4_sitl`,
the camera bridge); :class:`PortPlan` the emulator's (:mod:`sim_bridge.runner`), PX4's by default.
"""

from __future__ import annotations

import random
import socket
from dataclasses import dataclass, field

from swarm_ctl.errors import ConfigError

API_REMOTE_BASE = 14540
API_LOCAL_BASE = 14580
GCS_REMOTE = 14550
GCS_LOCAL_BASE = 18570
PAYLOAD_LOCAL_BASE = 14280
PAYLOAD_REMOTE_BASE = 14030
GIMBAL_LOCAL_BASE = 13030
GIMBAL_REMOTE_BASE = 13280
MAX_INSTANCES = 10  # from 10 on PX4 shares the offboard remote port 14549
#: TCP server port of vehicle 0 when the emulator's API links are TCP (mavlink-router's and
#: MAVProxy's conventional 5760; vehicle i: 5760 + i)
TCP_BASE = 5760


@dataclass(frozen=True, slots=True)
class Px4Ports:
    """UDP ports of PX4 SITL instance ``i`` (PX4 binds ``*_local``, sends to 127.0.0.1:``*_remote``)."""

    instance: int

    @property
    def system_id(self) -> int:
        return self.instance + 1

    @property
    def api_local(self) -> int:  # offboard / API link (onboard mode)
        return API_LOCAL_BASE + self.instance

    @property
    def api_remote(self) -> int:
        return API_REMOTE_BASE + min(self.instance, MAX_INSTANCES - 1)

    @property
    def gcs_local(self) -> int:  # normal mode + 50 Hz position/attitude streams
        return GCS_LOCAL_BASE + self.instance

    gcs_remote: int = field(default=GCS_REMOTE, init=False)

    @property
    def payload_local(self) -> int:  # onboard payload (camera) link
        return PAYLOAD_LOCAL_BASE + self.instance

    @property
    def payload_remote(self) -> int:
        return PAYLOAD_REMOTE_BASE + self.instance

    @property
    def gimbal_local(self) -> int:  # gimbal link: PX4 talks to a MAVLink gimbal device here
        return GIMBAL_LOCAL_BASE + self.instance

    @property
    def gimbal_remote(self) -> int:
        return GIMBAL_REMOTE_BASE + self.instance


@dataclass(frozen=True, slots=True)
class PortPlan:
    """The emulator's UDP layout; defaults are PX4 SITL's (the constants above). A base of 0 binds
    ephemeral local ports."""

    host: str = "127.0.0.1"
    bind_host: str = "127.0.0.1"
    base_port: int = API_REMOTE_BASE
    gcs_port: int = GCS_REMOTE
    local_port_base: int = API_LOCAL_BASE
    gcs_local_port_base: int = GCS_LOCAL_BASE
    #: how each vehicle's offboard-API link is reached: "udp" (PX4 SITL's layout above), "tcp"
    #: (vehicle i listens on ``bind_host:tcp_base_port + i``, as a MAVLink router's TCP server), or
    #: "serial" (vehicle i is the device end of a pty it creates, like a flight controller's TELEM
    #: port on a UART; ``serial_dir`` gets a stable link ``vehicle<sysid>`` to each device)
    api_link: str = "udp"
    tcp_base_port: int = TCP_BASE
    serial_dir: str | None = None
    serial_baud: int = 921600

    def check(self, n: int) -> None:
        if self.api_link not in ("udp", "tcp", "serial"):
            raise ConfigError("ports.api_link", f"must be udp, tcp or serial, got {self.api_link!r}")
        if self.api_link == "tcp" and not (self.tcp_base_port == 0 or 1 <= self.tcp_base_port <= 65535 - n):
            raise ConfigError("ports.tcp_base_port", f"{self.tcp_base_port} (+{n - 1}) is outside 1..65535")
        for name in ("base_port", "gcs_port", "local_port_base", "gcs_local_port_base"):
            v = getattr(self, name)
            span = n - 1 if name != "gcs_port" else 0
            if not (v == 0 or 1 <= v and v + span <= 65535):
                raise ConfigError(f"ports.{name}", f"{v} (+{span}) is outside 1..65535")
        if self.base_port == 0 and self.api_link == "udp":
            raise ConfigError("ports.base_port", "must be a real port (clients listen there)")



def free_udp_ports(n: int, host: str = "127.0.0.1") -> list[int]:
    """``n`` distinct UDP ports that were free a moment ago (bind port 0, read, release) — for tests
    that must tell a client where to listen. A tiny race remains; never use 14540/14550 in tests."""
    socks, ports = [], []
    try:
        for _ in range(n):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind((host, 0))
            socks.append(s)
            ports.append(s.getsockname()[1])
    finally:
        for s in socks:
            s.close()
    return ports


def consecutive_free_udp_ports(n: int, host: str = "127.0.0.1", tries: int = 50) -> int:
    """A base port b such that b..b+n−1 were all free (for ``base_port`` of n vehicles)."""
    rnd = random.Random()
    for _ in range(tries):
        base = rnd.randrange(20000, 32000 - n)  # below Linux's ephemeral range (32768+): no clash
        # with the emulator's own ephemeral local ports
        socks = []
        try:
            for k in range(n):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind((host, base + k))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError(f"no {n} consecutive free UDP ports found")
