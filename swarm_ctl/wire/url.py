"""MAVLink endpoint URLs in MAVSDK's forms, parsed once for every transport.

* ``udpin://HOST:PORT`` — bind HOST:PORT, answer whoever talks to it (``udp://`` is the same);
* ``udpout://HOST:PORT`` — send to HOST:PORT from an ephemeral local port;
* ``udpout://HOST:PORT?bind=LOCAL_PORT`` — the same from a fixed local port: a restarted agent is
  then the same peer as before, which matters to an autopilot that answers only its first sender
  (PX4's UDP links latch it: docs/PX4.md);
* ``tcpin://HOST:PORT`` — listen on HOST:PORT for TCP clients (a MAVLink router's or an autopilot's
  TCP server side);
* ``tcpout://HOST:PORT`` (also ``tcp://``) — connect to a TCP server, reconnecting when it goes away;
* ``serial:///dev/ttyX[:BAUD]`` — a serial line (a UART, a USB CDC device, a pty), BAUD defaulting to
  :data:`DEFAULT_BAUD` (57600, a SiK telemetry radio's rate, as MAVSDK).

An empty host means loopback (``udpin://:14540`` = 127.0.0.1): every interface is only ever bound
when asked for with ``0.0.0.0``. Every malformed URL raises :class:`~swarm_ctl.errors.LinkError`
naming the URL and what is wrong.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from swarm_ctl.errors import LinkError

Address = tuple[str, int]

#: serial baud rate when the URL gives none (MAVSDK's default; a SiK radio's air-side rate)
DEFAULT_BAUD = 57600

#: the baud rates a serial URL may name (POSIX termios rates up to 4 Mbit/s that pyserial sets)
STANDARD_BAUDS = frozenset({
    1200, 2400, 4800, 9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 576000, 921600,
    1000000, 1152000, 1500000, 2000000, 2500000, 3000000, 3500000, 4000000,
})

FORMS = ("udpin://HOST:PORT, udpout://HOST:PORT[?bind=LOCAL_PORT], tcpin://HOST:PORT, tcpout://HOST:PORT "
         "or serial:///dev/ttyX[:BAUD]")


@dataclass(frozen=True, slots=True)
class UdpUrl:
    """``udpin``: bind ``host:port`` and answer whoever talks to it. ``udpout``: send to ``host:port``
    from ``bind_port`` (None: an ephemeral local port)."""

    mode: Literal["udpin", "udpout"]
    host: str
    port: int
    bind_port: int | None = None

    @property
    def address(self) -> Address:
        return (self.host, self.port)

    def __str__(self) -> str:
        bind = "" if self.bind_port is None else f"?bind={self.bind_port}"
        return f"{self.mode}://{self.host}:{self.port}{bind}"


@dataclass(frozen=True, slots=True)
class TcpUrl:
    """``tcpin``: listen on ``host:port``. ``tcpout``: connect to ``host:port``."""

    mode: Literal["tcpin", "tcpout"]
    host: str
    port: int

    @property
    def address(self) -> Address:
        return (self.host, self.port)

    def __str__(self) -> str:
        return f"{self.mode}://{self.host}:{self.port}"


@dataclass(frozen=True, slots=True)
class SerialUrl:
    """A serial device and its baud rate (8N1, no flow control)."""

    device: str
    baud: int
    mode: Literal["serial"] = "serial"

    @property
    def address(self) -> Address:
        """(device, baud): what a stream endpoint reports as the peer of every message."""
        return (self.device, self.baud)

    def __str__(self) -> str:
        return f"serial://{self.device}:{self.baud}"


EndpointUrl = UdpUrl | TcpUrl | SerialUrl


def _host_port(url: str, rest: str) -> tuple[str, int]:
    host, colon, port_s = rest.rpartition(":")
    if not colon or not port_s.isdigit():
        raise LinkError(f"bad MAVLink URL {url!r}: missing or non-numeric port")
    port = int(port_s)
    if not 0 <= port <= 65535:
        raise LinkError(f"bad MAVLink URL {url!r}: port {port} out of range 0..65535")
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    if not host:  # loopback unless asked: udpin://0.0.0.0:P listens on every interface
        host = "127.0.0.1"
    return host, port


def _serial(url: str, rest: str) -> SerialUrl:
    device, colon, baud_s = rest.rpartition(":")
    if not colon or not baud_s.isdigit():  # no baud given (a device path holds no ':')
        device, baud = rest, DEFAULT_BAUD
    else:
        baud = int(baud_s)
    if not device.startswith("/"):
        raise LinkError(f"bad MAVLink URL {url!r}: serial needs an absolute device path, "
                        "e.g. serial:///dev/ttyUSB0:921600")
    if baud not in STANDARD_BAUDS:
        raise LinkError(f"bad MAVLink URL {url!r}: baud {baud} is not a standard rate "
                        f"({', '.join(str(b) for b in sorted(STANDARD_BAUDS))})")
    return SerialUrl(device, baud)


def _bind_port(url: str, query: str) -> int:
    """The local port of ``?bind=PORT`` (the only query a URL takes)."""
    key, eq, value = query.partition("=")
    if key != "bind" or not eq:
        raise LinkError(f"bad MAVLink URL {url!r}: the only option is ?bind=LOCAL_PORT, got {query!r}")
    if not value.isdigit() or not 1 <= int(value) <= 65535:
        raise LinkError(f"bad MAVLink URL {url!r}: bind needs a local port 1..65535, got {value!r}")
    return int(value)


def parse_url(url: str) -> EndpointUrl:
    """Parse any endpoint URL of the module docstring; :class:`LinkError` naming the URL if malformed."""
    scheme, sep, rest = url.partition("://")
    if not sep:
        raise LinkError(f"bad MAVLink URL {url!r}: expected {FORMS}")
    scheme = scheme.lower()
    rest, qmark, query = rest.partition("?")
    if qmark and scheme != "udpout":
        raise LinkError(f"bad MAVLink URL {url!r}: ?bind= is for udpout only (udpin binds its own "
                        "address already)")
    if scheme == "serial":
        return _serial(url, rest)
    scheme = {"udp": "udpin", "tcp": "tcpout"}.get(scheme, scheme)
    if scheme not in ("udpin", "udpout", "tcpin", "tcpout"):
        raise LinkError(f"bad MAVLink URL {url!r}: scheme must be udpin, udpout, tcpin, tcpout or "
                        f"serial, got {scheme!r}")
    host, port = _host_port(url, rest)
    if scheme in ("udpout", "tcpout") and host == "0.0.0.0":
        raise LinkError(f"bad MAVLink URL {url!r}: {scheme} needs a concrete remote host")
    if scheme == "tcpout" and port == 0:
        raise LinkError(f"bad MAVLink URL {url!r}: tcpout needs the server's port")
    if scheme.startswith("udp"):
        bind = _bind_port(url, query) if qmark else None
        return UdpUrl(scheme, host, port, bind)  # type: ignore[arg-type]
    return TcpUrl(scheme, host, port)  # type: ignore[arg-type]
