"""MAVLink 2 over a byte stream: TCP (client or server) and serial lines (pyserial).

A :class:`StreamEndpoint` has the same API as the UDP :class:`~swarm_ctl.wire.udp.MavlinkEndpoint`
(the shared :class:`~swarm_ctl.wire.endpoint.EndpointCore`: per-sender codecs, signing, batching,
fault counting, delivery), so the vehicle link, the bus and the emulator do not care which one
carries their bytes. What a stream adds:

* **Framing with resynchronisation** (:class:`~swarm_ctl.wire.framing.StreamFramer`): a frame cut
  short or garbage between frames costs one byte of scanning, never the good frame that follows.
* **Connections that come back.** ``tcpout`` connects, and reconnects after the server goes away;
  ``serial`` opens the device, and reopens it after it disappears (a USB cable pulled and plugged
  in again, a ``/dev/serial/by-id`` link re-pointed). Both retry every ``reconnect_s`` (doubling up
  to ``max_reconnect_s``); sends while disconnected are dropped and counted, like a UDP endpoint
  without a remote. ``tcpin`` listens and serves any number of clients: a reply goes to the client
  that asked, everything else to every connected client (as a MAVLink router's TCP server does).
* **A pty as the device end** (:meth:`StreamEndpoint.open_pty`): the endpoint holds a pseudo-terminal's
  master side and names its slave (``/dev/pts/N``, optionally behind a stable symlink) for a client
  to open as ``serial:///dev/pts/N:BAUD`` — how the emulator looks like a flight controller on a
  UART. It keeps a slave descriptor of its own open, so a client that closes and reopens the device
  (an agent restarting) finds it as it left it.
* **Back-pressure**: a write that would grow the transport's buffer past :attr:`StreamEndpoint.
  max_buffer_bytes` is dropped and counted (``stats.dropped_backpressure``), as a UART's driver
  drops what the line cannot carry, instead of queueing latency without bound.
* :attr:`StreamEndpoint.link` — :class:`StreamLinkState`: connected or not, how often it connected
  and dropped, the last error — what ``mission status`` shows for a stream link.

Peer addresses: a TCP client is its ``(host, port)``; a serial peer is ``(device, baud)``.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import time
import tty
from collections.abc import Callable
from dataclasses import dataclass

import serial  # pyserial
import serial_asyncio_fast
from pymavlink.dialects.v20 import common as mavlink2

from swarm_ctl.errors import LinkError
from swarm_ctl.wire.endpoint import (
    Address,
    EndpointCore,
    MessageCallback,
    Packer,
    pymavlink_pack,
)
from swarm_ctl.wire.framing import StreamFramer
from swarm_ctl.wire.url import SerialUrl, TcpUrl

log = logging.getLogger(__name__)

_STX_V2, _STX_V1 = 0xFD, 0xFE
_HEADER_V2, _HEADER_V1 = 10, 6
_CRC_LEN, _SIGNATURE_LEN = 2, 13
_IFLAG_SIGNED = mavlink2.MAVLINK_IFLAG_SIGNED


# --------------------------------------------------------------------------------------------
# connection state
# --------------------------------------------------------------------------------------------
@dataclass(slots=True)
class StreamLinkState:
    """The stream's connection history, for status displays."""

    kind: str  # "tcpin" | "tcpout" | "serial"
    target: str  # what it connects to / listens on / opens
    connected: bool = False
    clients: int = 0
    connects: int = 0
    disconnects: int = 0
    #: bytes of a frame cut short when the stream broke (also counted as "truncated frame")
    truncated_bytes: int = 0
    last_error: str = ""
    since_s: float = 0.0  # clock time of the last connect / disconnect

    def summary(self) -> dict:
        return {"kind": self.kind, "target": self.target, "connected": self.connected,
                "clients": self.clients, "connects": self.connects, "disconnects": self.disconnects,
                "last_error": self.last_error}


class _Conn(asyncio.Protocol):
    """One connected byte stream (a TCP connection or an open serial device)."""

    def __init__(self, ep: StreamEndpoint, peer: Address | None = None) -> None:
        self._ep = ep
        self.peer: Address | None = peer
        self.transport: asyncio.Transport | None = None
        self.framer = StreamFramer(ep._new_parser())
        self.lost = asyncio.get_running_loop().create_future()
        self.made = asyncio.Event()

    def connection_made(self, transport) -> None:  # type: ignore[override]
        self.transport = transport
        self.made.set()
        if self.peer is None:
            pn = transport.get_extra_info("peername")
            self.peer = (str(pn[0]), int(pn[1])) if pn else ("?", 0)
        self._ep._on_connect(self)

    def data_received(self, data: bytes) -> None:
        self._ep._on_bytes(self, data)

    def connection_lost(self, exc: Exception | None) -> None:
        self._ep._on_disconnect(self, exc)
        if not self.lost.done():
            self.lost.set_result(exc)


class _PtyReader(asyncio.Protocol):
    """Read side of a pty master: forwards bytes and loss to the connection that writes."""

    def __init__(self, conn: _Conn) -> None:
        self._conn = conn

    def data_received(self, data: bytes) -> None:
        self._conn.data_received(data)

    def connection_lost(self, exc: Exception | None) -> None:
        self._conn.connection_lost(exc)


class _AnyOpen:
    """``_transport`` stand-in of :class:`EndpointCore`: open while the endpoint is not closed."""

    def __init__(self, ep: StreamEndpoint) -> None:
        self._ep = ep

    def is_closing(self) -> bool:
        return self._ep._closing


# --------------------------------------------------------------------------------------------
# endpoint
# --------------------------------------------------------------------------------------------
class StreamEndpoint(EndpointCore):
    """MAVLink 2 over TCP or a serial line; open with :meth:`from_url` inside a running loop."""

    def __init__(
        self,
        url: TcpUrl | SerialUrl,
        *,
        on_message: MessageCallback | None,
        queue_size: int,
        name: str,
        log_interval_s: float,
        clock: Callable[[], float],
        packer: Packer = pymavlink_pack,
        reconnect_s: float = 0.5,
        max_reconnect_s: float = 2.0,
    ) -> None:
        super().__init__(remote=None, on_message=on_message, queue_size=queue_size, name=name,
                         log_interval_s=log_interval_s, clock=clock, packer=packer,
                         logger_name=__name__)
        self.url = url
        self._clock = clock
        self._reconnect_s = reconnect_s
        self._max_reconnect_s = max_reconnect_s
        self._conns: dict[Address, _Conn] = {}
        self._closing = False
        self._transport = _AnyOpen(self)
        self._server: asyncio.base_events.Server | None = None
        self._supervisor: asyncio.Task | None = None
        self.link = StreamLinkState(kind=url.mode, target=str(url))
        self._connected = asyncio.Event()
        #: drop a write rather than let a transport's unsent bytes grow past this
        self.max_buffer_bytes = 16_384
        self._pty_fds: list[int] = []
        self._pty_link: str | None = None

    def _new_parser(self) -> mavlink2.MAVLink:
        p = mavlink2.MAVLink(None, 0, 0)
        p.robust_parsing = True
        return p

    # ---- construction ------------------------------------------------------------------------
    @classmethod
    async def from_url(
        cls,
        url: TcpUrl | SerialUrl,
        *,
        on_message: MessageCallback | None = None,
        queue_size: int = 10_000,
        name: str = "",
        log_interval_s: float = 10.0,
        clock: Callable[[], float] = time.monotonic,
        packer: Packer = pymavlink_pack,
        reconnect_s: float = 0.5,
        max_reconnect_s: float = 2.0,
    ) -> StreamEndpoint:
        """Open the stream. ``tcpin`` binds at once (:class:`LinkError` if it cannot); ``serial``
        opens the device at once (:class:`LinkError` naming it if it cannot: a wrong path is an
        error, not a wait) and reopens it if it goes away later; ``tcpout`` connects in the
        background and keeps trying, so the server may start after the client."""
        ep = cls(url, on_message=on_message, queue_size=queue_size, name=name,
                 log_interval_s=log_interval_s, clock=clock, packer=packer,
                 reconnect_s=reconnect_s, max_reconnect_s=max_reconnect_s)
        loop = asyncio.get_running_loop()
        if isinstance(url, SerialUrl):
            conn = await ep._open_serial()  # raises LinkError when the device cannot be opened
            ep._supervisor = loop.create_task(ep._keep_open(first=conn), name=f"stream {url}")
        elif url.mode == "tcpin":
            try:
                ep._server = await loop.create_server(lambda: _Conn(ep), url.host, url.port)
            except OSError as exc:
                raise LinkError(
                    f"cannot listen on TCP {url.host}:{url.port} ({name or 'endpoint'}): {exc}") from exc
            sock = ep._server.sockets[0].getsockname()
            ep._local = (sock[0], sock[1])
        else:
            ep._supervisor = loop.create_task(ep._keep_open(first=None), name=f"stream {url}")
        return ep

    @classmethod
    async def open_pty(
        cls,
        *,
        baud: int = 921600,
        link_path: str | None = None,
        on_message: MessageCallback | None = None,
        queue_size: int = 10_000,
        name: str = "",
        log_interval_s: float = 10.0,
        clock: Callable[[], float] = time.monotonic,
        packer: Packer = pymavlink_pack,
    ) -> StreamEndpoint:
        """The device end of a new pty: clients open :attr:`device` (or ``link_path``, a symlink to
        it made here and removed on :meth:`close`) as ``serial://DEVICE:BAUD``. ``baud`` is only
        reported: a pty moves bytes as fast as both ends read them."""
        master, slave = os.openpty()
        tty.setraw(slave)
        device = os.ttyname(slave)
        ep = cls(SerialUrl(device, baud), on_message=on_message, queue_size=queue_size, name=name,
                 log_interval_s=log_interval_s, clock=clock, packer=packer)
        ep._pty_fds = [master, slave]
        if link_path is not None:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(link_path)
            os.symlink(device, link_path)
            ep._pty_link = link_path
        loop = asyncio.get_running_loop()
        conn = _Conn(ep, peer=(device, baud))
        await loop.connect_write_pipe(lambda: conn, os.fdopen(os.dup(master), "wb", buffering=0))
        await loop.connect_read_pipe(lambda: _PtyReader(conn), os.fdopen(os.dup(master), "rb", buffering=0))
        ep.link.kind = "pty"
        ep._local = (device, baud)
        return ep

    @property
    def device(self) -> str | None:
        """The serial device path a client opens (pty and serial endpoints), else None."""
        return self.url.device if isinstance(self.url, SerialUrl) else None

    async def _open_serial(self) -> _Conn:
        u = self.url
        assert isinstance(u, SerialUrl)
        if not os.path.exists(u.device):
            raise LinkError(f"cannot open serial {u.device}: no such device")
        loop = asyncio.get_running_loop()
        try:
            _, conn = await serial_asyncio_fast.create_serial_connection(
                loop, lambda: _Conn(self, peer=u.address), u.device, baudrate=u.baud,
                bytesize=8, parity="N", stopbits=1, exclusive=True)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise LinkError(f"cannot open serial {u.device} at {u.baud} baud: {exc}") from exc
        await conn.made.wait()  # type: ignore[attr-defined]  # pyserial-asyncio calls it soon after
        self._local = u.address
        return conn  # type: ignore[return-value]

    async def _open_tcp(self) -> _Conn:
        u = self.url
        assert isinstance(u, TcpUrl)
        loop = asyncio.get_running_loop()
        try:
            transport, conn = await loop.create_connection(lambda: _Conn(self), u.host, u.port)
        except OSError as exc:
            raise LinkError(f"cannot connect to TCP {u.host}:{u.port}: {exc}") from exc
        sock = transport.get_extra_info("sockname")
        self._local = (sock[0], sock[1])
        return conn  # type: ignore[return-value]

    async def _keep_open(self, first: _Conn | None) -> None:
        """Hold one connection open: (re)connect with a doubling back-off while not closed."""
        conn, delay = first, self._reconnect_s
        while not self._closing:
            if conn is None:
                try:
                    opener = self._open_serial if isinstance(self.url, SerialUrl) else self._open_tcp
                    conn = await opener()
                except LinkError as exc:
                    if self.link.last_error != str(exc):
                        log.info("%s: %s (retrying every ≤ %.1f s)", self.name or self.url, exc,
                                 self._max_reconnect_s)
                    self.link.last_error = str(exc)
                    await asyncio.sleep(delay)
                    delay = min(2 * delay, self._max_reconnect_s)
                    continue
            delay = self._reconnect_s
            await conn.lost
            conn = None
            if not self._closing:
                await asyncio.sleep(self._reconnect_s)

    async def wait_connected(self, timeout_s: float) -> None:
        """Until a connection (a client, for ``tcpin``) is up; ``TimeoutError`` after ``timeout_s``."""
        async with asyncio.timeout(timeout_s):
            await self._connected.wait()

    # ---- connection events -------------------------------------------------------------------
    def _on_connect(self, conn: _Conn) -> None:
        assert conn.peer is not None
        if self._closing:
            conn.transport.close()  # type: ignore[union-attr]
            return
        self._conns[conn.peer] = conn
        self._remote = conn.peer
        link = self.link
        link.connected, link.clients = True, len(self._conns)
        link.connects += 1
        link.since_s = self._clock()
        self._connected.set()
        log.info("%s: connected %s", self.name or self.url, conn.peer)

    def _on_disconnect(self, conn: _Conn, exc: Exception | None) -> None:
        if self._conns.get(conn.peer) is conn:  # type: ignore[arg-type]
            del self._conns[conn.peer]  # type: ignore[arg-type]
        left = conn.framer.reset()
        link = self.link
        if left:
            link.truncated_bytes += left
            self._faultlog.fault("truncated frame", f"{left} bytes from {conn.peer} when the stream broke")
        link.clients = len(self._conns)
        link.connected = bool(self._conns)
        if not self._conns:
            self._connected.clear()
        self._remote = next(reversed(self._conns)) if self._conns else None
        if self._closing:
            return
        link.disconnects += 1
        link.since_s = self._clock()
        link.last_error = f"{conn.peer} went away" + (f": {exc}" if exc else "")
        self._faultlog.fault("stream lost", link.last_error)

    def _on_bytes(self, conn: _Conn, data: bytes) -> None:
        self.stats.datagrams_in += 1
        self.stats.bytes_in += len(data)
        try:
            msgs = conn.framer.feed(data)
        except Exception as exc:  # noqa: BLE001 - hostile input must never kill the link
            self._faultlog.fault("parser error", f"from {conn.peer}: {exc!r}")
            conn.framer.reset()
            return
        self._handle_parsed(msgs, conn.peer)  # type: ignore[arg-type]

    # ---- sending -----------------------------------------------------------------------------
    def send(
        self, msg: mavlink2.MAVLink_message, sysid: int, compid: int, addr: Address | None = None
    ) -> None:
        """Send one message to the client ``addr``, or (no ``addr``) to every connected peer."""
        if addr is not None:
            super().send(msg, sysid, compid, addr)
        elif not self._conns:
            self.stats.dropped_no_remote += 1
        else:
            self._write_all(self.pack(msg, sysid, compid), 1)

    def _send_datagram(self, data: bytes, n: int, also_to: tuple[Address, ...], delay_s: float) -> None:
        # a stream has one peer per connection: ``also_to`` names no other place to send to
        if delay_s > 0:
            asyncio.get_running_loop().call_later(delay_s, self._write_all, data, n)
        else:
            self._write_all(data, n)

    def _write_all(self, data: bytes, n: int) -> None:
        if not self._conns:
            self.stats.dropped_no_remote += n
            return
        for conn in list(self._conns.values()):
            self._write(conn, data, n)

    def _sendto(self, buf: bytes, dest: Address, n_messages: int = 1) -> None:
        conn = self._conns.get(dest)
        if conn is None:  # a reply to a client that has gone, or to "the remote" of a listener
            if dest == self._remote and self._conns:
                self._write_all(buf, n_messages)
            else:
                self.stats.dropped_no_remote += n_messages
            return
        self._write(conn, buf, n_messages)

    def _write(self, conn: _Conn, buf: bytes, n_messages: int) -> None:
        t = conn.transport
        if t is None or t.is_closing():
            self.stats.dropped_no_remote += n_messages
            return
        if t.get_write_buffer_size() + len(buf) > self.max_buffer_bytes:
            self.stats.dropped_backpressure += n_messages
            return
        try:
            t.write(buf)
        except (OSError, RuntimeError) as exc:
            self.stats.send_errors += 1
            self._faultlog.fault("send error", f"{conn.peer}: {exc!r}")
            return
        self.stats.messages_out += n_messages
        self.stats.datagrams_out += 1
        self.stats.bytes_out += len(buf)

    def write_buffer_bytes(self) -> int:
        """Bytes queued in the transports and not yet written (a slow serial line backs up here)."""
        return sum(c.transport.get_write_buffer_size() for c in self._conns.values()
                   if c.transport is not None and not c.transport.is_closing())

    # ---- closing -----------------------------------------------------------------------------
    def close(self) -> None:
        """Close every connection and the listener (idempotent); receivers get LinkError."""
        if self._closing:
            return
        self._closing = True
        if self._supervisor is not None:
            self._supervisor.cancel()
        if self._server is not None:
            self._server.close()
        for conn in list(self._conns.values()):
            if conn.transport is not None:
                conn.transport.close()
        self._conns.clear()
        for fd in self._pty_fds:
            with contextlib.suppress(OSError):
                os.close(fd)
        self._pty_fds = []
        if self._pty_link is not None:
            with contextlib.suppress(OSError):
                os.unlink(self._pty_link)
        self._remote = None
        self.link.connected, self.link.clients = False, 0
        self._wake_receivers()
