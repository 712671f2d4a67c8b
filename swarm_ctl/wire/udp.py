"""Asyncio UDP MAVLink 2 endpoint (pymavlink's codec, no ``mavutil``).

One :class:`MavlinkEndpoint` owns one UDP socket:

* it binds a local address (port 0 = let the OS pick; read :attr:`MavlinkEndpoint.local_address`);
* it sends to a remote that is either fixed (``udpout``), learned from the first valid datagram
  (``udpin``: answer whoever talks to it), or follows the latest valid sender (real PX4 SITL does
  *not*: each of its UDP links latches the first sender for the instance's lifetime, measured);
* it packs messages with one pymavlink codec per ``(sysid, compid)`` sender, so every sender has
  its own sequence number (MAVLink's per-component ``seq``);
* it parses every datagram on its own (a UDP datagram carries whole frames; bytes left over at the
  end of a datagram are a truncated frame and are dropped so they cannot poison the next one) and
  delivers the messages to a callback or to a bounded async queue;
* bad input never raises: garbage, bad CRC, truncated frames, unknown message ids and parser
  errors are counted in :attr:`MavlinkEndpoint.faults` and logged at most once per kind per
  ``log_interval_s`` (:class:`RateLimitedLog`).

URLs follow MAVSDK: ``udpin://0.0.0.0:14540`` (bind, learn the remote),
``udpout://127.0.0.1:14580`` (send to a fixed remote from an ephemeral local port).

Typical use::

    ep = await MavlinkEndpoint.open(("127.0.0.1", 0), remote=("127.0.0.1", 14540))
    ep.send(mavlink2.MAVLink_heartbeat_message(...), sysid=1, compid=1)
    msg, addr = await ep.recv(timeout_s=1.0)
    ep.close()
"""

from __future__ import annotations

import asyncio
import logging
import socket
import time
from collections.abc import Callable
from typing import Literal

from pymavlink.dialects.v20 import common as mavlink2

from swarm_ctl.errors import LinkError
from swarm_ctl.wire.endpoint import (
    Address,
    EndpointCore,
    MessageCallback,
    Packer,
    pymavlink_pack,
)
from swarm_ctl.wire.url import UdpUrl, parse_url

log = logging.getLogger(__name__)

LearnMode = Literal["never", "first", "latest"]

_HEADER_LEN_V1 = 6
_FRESH_EXPECTED_LENGTH = _HEADER_LEN_V1 + 2  # pymavlink's initial ``expected_length``


# --------------------------------------------------------------------------------------------
# endpoint
# --------------------------------------------------------------------------------------------
class _Protocol(asyncio.DatagramProtocol):
    def __init__(self, endpoint: MavlinkEndpoint) -> None:
        self._ep = endpoint

    def datagram_received(self, data: bytes, addr: tuple) -> None:  # type: ignore[override]
        self._ep._on_datagram(data, (addr[0], addr[1]))

    def error_received(self, exc: Exception) -> None:
        self._ep.stats.send_errors += 1
        self._ep._faultlog.fault("socket error", repr(exc))

    def connection_lost(self, exc: Exception | None) -> None:
        self._ep._closed.set()


class MavlinkEndpoint(EndpointCore):
    """A UDP socket speaking MAVLink 2. Create with :meth:`open` or :meth:`from_url` (inside a loop).

    Messages go to ``on_message(msg, addr)`` if given (called synchronously from the event loop:
    keep it short and non-blocking), else to a bounded queue read with :meth:`recv` /
    :meth:`messages` (when full, the oldest message is dropped and counted).
    """

    def __init__(
        self,
        *,
        remote: Address | None,
        learn_remote: LearnMode,
        on_message: MessageCallback | None,
        queue_size: int,
        name: str,
        log_interval_s: float,
        clock: Callable[[], float],
        packer: Packer = pymavlink_pack,
    ) -> None:
        super().__init__(
            remote=remote,
            on_message=on_message,
            queue_size=queue_size,
            name=name,
            log_interval_s=log_interval_s,
            clock=clock,
            packer=packer,
            logger_name=__name__,
        )
        self._learn = learn_remote
        self._parser = mavlink2.MAVLink(None, 0, 0)
        self._parser.robust_parsing = True
        self._sock = None
        self._closed = asyncio.Event()

    # ---- construction ------------------------------------------------------------------------
    @classmethod
    async def open(
        cls,
        local: Address = ("127.0.0.1", 0),
        *,
        remote: Address | None = None,
        learn_remote: LearnMode | None = None,
        on_message: MessageCallback | None = None,
        queue_size: int = 10_000,
        name: str = "",
        log_interval_s: float = 10.0,
        clock: Callable[[], float] = time.monotonic,
        packer: Packer = pymavlink_pack,
    ) -> MavlinkEndpoint:
        """Bind ``local`` and return a ready endpoint.

        ``learn_remote`` defaults to ``"first"`` without a ``remote`` (udpin) and ``"never"`` with
        one (udpout). ``"latest"`` starts at ``remote`` and follows the latest valid sender.
        Raises :class:`~swarm_ctl.errors.LinkError` if the address cannot be bound.
        """
        if learn_remote is None:
            learn_remote = "first" if remote is None else "never"
        ep = cls(
            remote=remote,
            learn_remote=learn_remote,
            on_message=on_message,
            queue_size=queue_size,
            name=name,
            log_interval_s=log_interval_s,
            clock=clock,
            packer=packer,
        )
        loop = asyncio.get_running_loop()
        # our own socket object, so sends can call sendto() directly (asyncio's wrapper hides it)
        sock = socket.socket(socket.AF_INET6 if ":" in local[0] else socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.setblocking(False)
            sock.bind(local)
            transport, _ = await loop.create_datagram_endpoint(lambda: _Protocol(ep), sock=sock)
        except OSError as exc:
            sock.close()
            raise LinkError(f"cannot bind UDP {local[0]}:{local[1]} ({name or 'endpoint'}): {exc}") from exc
        ep._transport = transport  # type: ignore[assignment]
        ep._sock = sock
        sockname = transport.get_extra_info("sockname")
        ep._local = (sockname[0], sockname[1])
        return ep

    @classmethod
    async def from_url(cls, url: str | UdpUrl, **kwargs) -> MavlinkEndpoint:
        """``udpin://H:P`` binds H:P and learns the remote; ``udpout://H:P`` sends to H:P from an
        ephemeral port on the matching interface (127.0.0.1 for loopback remotes), or from the
        URL's ``?bind=`` port (the same peer again after a restart)."""
        u = parse_url(url) if isinstance(url, str) else url
        if not isinstance(u, UdpUrl):
            raise LinkError(f"{u} is not a UDP endpoint (open it with swarm_ctl.wire.open_endpoint)")
        if u.mode == "udpin":
            return await cls.open((u.host, u.port), remote=None, **kwargs)
        local_host = "127.0.0.1" if u.host.startswith("127.") or u.host == "localhost" else "0.0.0.0"
        return await cls.open((local_host, u.bind_port or 0), remote=u.address, **kwargs)

    # ---- sending (datagrams) ------------------------------------------------------------------
    def _send_datagram(self, data: bytes, n: int, also_to: tuple[Address, ...], delay_s: float) -> None:
        remote = self._remote
        dests = (remote,) if remote is not None else ()
        if also_to:
            dests += tuple(a for a in also_to if a != remote)
        if remote is None:
            self.stats.dropped_no_remote += n
        if delay_s > 0:
            asyncio.get_running_loop().call_later(delay_s, self._send_all, data, dests, n)
        else:
            self._send_all(data, dests, n)

    def _send_all(self, data: bytes, dests: tuple[Address, ...], n: int) -> None:
        if self._transport is None or self._transport.is_closing():
            return
        for addr in dests:
            self._sendto(data, addr, n)

    def _sendto(self, buf: bytes, dest: Address, n_messages: int = 1) -> None:
        try:
            if self._sock is not None and not self._transport.get_write_buffer_size():  # type: ignore[union-attr]
                self._sock.sendto(buf, dest)  # fast path: the socket is writable, skip asyncio's queue
            else:
                self._transport.sendto(buf, dest)  # type: ignore[union-attr]
        except BlockingIOError:
            self._transport.sendto(buf, dest)  # type: ignore[union-attr]
        except OSError as exc:
            self.stats.send_errors += 1
            self._faultlog.fault("send error", f"{dest}: {exc!r}")
            return
        self.stats.messages_out += n_messages
        self.stats.datagrams_out += 1
        self.stats.bytes_out += len(buf)

    # ---- receiving ---------------------------------------------------------------------------
    def _reset_parser(self) -> None:
        p = self._parser
        p.buf = bytearray()
        p.buf_index = 0
        p.expected_length = _FRESH_EXPECTED_LENGTH
        p.have_prefix_error = False

    def _on_datagram(self, data: bytes, addr: Address) -> None:
        self.stats.datagrams_in += 1
        self.stats.bytes_in += len(data)
        try:
            msgs = self._parser.parse_buffer(data) or []
            leftover = self._parser.buf_len()
        except Exception as exc:  # noqa: BLE001 - hostile input must never kill the link
            self._faultlog.fault("parser error", f"from {addr}: {exc!r}")
            self._reset_parser()
            return
        if leftover:
            self._faultlog.fault("truncated frame", f"{leftover} bytes from {addr}")
            self._reset_parser()
        good = self._handle_parsed(msgs, addr)
        if good and (self._learn == "latest" or (self._learn == "first" and self._remote is None)):
            self._remote = addr

    def close(self) -> None:
        """Close the socket (idempotent); pending and future :meth:`recv` calls raise LinkError."""
        if self._transport is not None and not self._transport.is_closing():
            self._transport.close()
            self._wake_receivers()

    async def wait_closed(self) -> None:
        """Until the socket is really closed (asyncio closes it on a later loop turn), so its port can be
        bound again at once — a link re-opened on the same ``?bind=`` port in the same process."""
        if self._transport is not None:
            await self._closed.wait()
