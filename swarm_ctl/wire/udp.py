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
import contextlib
import logging
import socket
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal

from pymavlink.dialects.v20 import common as mavlink2

from swarm_ctl.errors import LinkError, LinkTimeout
from swarm_ctl.wire.ratelog import RateLimitedLog
from swarm_ctl.wire.signing import refresh_timestamp

log = logging.getLogger(__name__)

Address = tuple[str, int]
MessageCallback = Callable[[mavlink2.MAVLink_message, Address], None]
LearnMode = Literal["never", "first", "latest"]

_HEADER_LEN_V1 = 6
_CLOSED = object()  # queue sentinel put by close()
_FRESH_EXPECTED_LENGTH = _HEADER_LEN_V1 + 2  # pymavlink's initial ``expected_length``


# --------------------------------------------------------------------------------------------
# URLs
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class UdpUrl:
    """A MAVSDK-style UDP URL: ``mode://host:port``.

    ``udpin``: bind ``host:port`` and answer whoever talks to it.
    ``udpout``: send to ``host:port`` from an ephemeral local port.
    """

    mode: Literal["udpin", "udpout"]
    host: str
    port: int

    @property
    def address(self) -> Address:
        return (self.host, self.port)

    def __str__(self) -> str:
        return f"{self.mode}://{self.host}:{self.port}"


def parse_url(url: str) -> UdpUrl:
    """Parse ``udpin://HOST:PORT`` / ``udpout://HOST:PORT`` (also MAVSDK's ``udp://`` = udpin).

    Raises :class:`~swarm_ctl.errors.LinkError` naming the URL when it is malformed.
    """
    scheme, sep, rest = url.partition("://")
    if not sep:
        raise LinkError(f"bad MAVLink URL {url!r}: expected udpin://HOST:PORT or udpout://HOST:PORT")
    scheme = scheme.lower()
    if scheme == "udp":
        scheme = "udpin"
    if scheme not in ("udpin", "udpout"):
        raise LinkError(f"bad MAVLink URL {url!r}: scheme must be udpin or udpout, got {scheme!r}")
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
    if scheme == "udpout" and host == "0.0.0.0":
        raise LinkError(f"bad MAVLink URL {url!r}: udpout needs a concrete remote host")
    return UdpUrl(scheme, host, port)  # type: ignore[arg-type]


#: How an endpoint turns a message into bytes: pymavlink's own ``msg.pack(mav)`` unless the owner
#: passes another packer (the emulator passes its byte-identical faster framer, sim_bridge.mavlink.framing).
Packer = Callable[[mavlink2.MAVLink_message, mavlink2.MAVLink], bytes]


def pymavlink_pack(msg: mavlink2.MAVLink_message, mav: mavlink2.MAVLink) -> bytes:
    """``msg.pack(mav)``: pymavlink's MAVLink 2 encoding (payload, framing, CRC, signing)."""
    return msg.pack(mav)


# --------------------------------------------------------------------------------------------
# endpoint
# --------------------------------------------------------------------------------------------
#: Message ids real PX4 SITL sends that pymavlink's ``common`` dialect does not define (measured on
#: ../shared/px4-sitl: LINK_NODE_STATUS 8, TIME_ESTIMATE_TO_TARGET 380, EVENT 410,
#: CURRENT_EVENT_SEQUENCE 411, CURRENT_MODE 436; and their siblings RESPONSE_EVENT_ERROR 413,
#: AVAILABLE_MODES 435, AVAILABLE_MODES_MONITOR 437). Every PX4 link carries them: not a fault.
UNDECODED_PX4_IDS = frozenset({8, 380, 410, 411, 413, 435, 436, 437})


@dataclass(slots=True)
class EndpointStats:
    """Traffic counters of one endpoint (faults are in :attr:`MavlinkEndpoint.faults`)."""

    datagrams_in: int = 0
    messages_in: int = 0
    #: valid frames of ids in :data:`UNDECODED_PX4_IDS` (counted, neither delivered nor logged)
    undecoded_px4_in: int = 0
    messages_out: int = 0
    datagrams_out: int = 0
    bytes_out: int = 0
    dropped_no_remote: int = 0
    dropped_queue_full: int = 0
    send_errors: int = 0


def _unknown_id(msg: mavlink2.MAVLink_message) -> int:
    """The message id of pymavlink's ``MAVLink_unknown`` (its type name is ``UNKNOWN_<id>``)."""
    try:
        return int(msg.get_type().rpartition("_")[2])
    except ValueError:
        return -1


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


class MavlinkEndpoint:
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
        self.name = name
        self._packer = packer
        self._remote = remote
        self._learn = learn_remote
        self._on_message = on_message
        self._queue: asyncio.Queue[tuple[mavlink2.MAVLink_message, Address]] | None = (
            None if on_message is not None else asyncio.Queue(maxsize=queue_size)
        )
        self._parser = mavlink2.MAVLink(None, 0, 0)
        self._parser.robust_parsing = True
        self._senders: dict[tuple[int, int], mavlink2.MAVLink] = {}
        self._transport: asyncio.DatagramTransport | None = None
        self._sock = None
        self._pending = bytearray()
        self._pending_count = 0
        #: flush a queued batch before it grows beyond this (fits a 1500-byte Ethernet MTU)
        self.max_datagram_bytes = 1400
        self._closed = asyncio.Event()
        self._local: Address = ("", 0)
        self.stats = EndpointStats()
        self._faultlog = RateLimitedLog(
            logging.getLogger(f"{__name__}.{name}" if name else __name__), log_interval_s, clock
        )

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
        ephemeral port on the matching interface (127.0.0.1 for loopback remotes)."""
        u = parse_url(url) if isinstance(url, str) else url
        if u.mode == "udpin":
            return await cls.open((u.host, u.port), remote=None, **kwargs)
        local_host = "127.0.0.1" if u.host.startswith("127.") or u.host == "localhost" else "0.0.0.0"
        return await cls.open((local_host, 0), remote=u.address, **kwargs)

    # ---- properties --------------------------------------------------------------------------
    @property
    def local_address(self) -> Address:
        """The bound (host, port); the real port when opened with port 0."""
        return self._local

    @property
    def remote_address(self) -> Address | None:
        """Where :meth:`send` goes; None for a udpin endpoint that has heard nothing yet."""
        return self._remote

    @property
    def faults(self) -> Counter[str]:
        """Counts of bad input by kind: garbage, bad crc, truncated, unknown id, bad frame, ..."""
        return self._faultlog.counts

    @property
    def closed(self) -> bool:
        return self._transport is None or self._transport.is_closing()

    # ---- sending -----------------------------------------------------------------------------
    def codec(self, sysid: int, compid: int) -> mavlink2.MAVLink:
        """The pymavlink codec of sender ``(sysid, compid)`` (created on first use)."""
        key = (sysid, compid)
        mav = self._senders.get(key)
        if mav is None:
            if not (0 <= sysid <= 255 and 0 <= compid <= 255):
                raise LinkError(f"bad MAVLink sender sysid={sysid} compid={compid}: must be 0..255")
            mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
            self._senders[key] = mav
        return mav

    def pack(self, msg: mavlink2.MAVLink_message, sysid: int, compid: int) -> bytes:
        """Encode ``msg`` as sender (sysid, compid) and advance that sender's sequence number."""
        mav = self.codec(sysid, compid)
        if mav.signing.sign_outgoing:
            refresh_timestamp(mav)
        buf = self._packer(msg, mav)
        mav.seq = (mav.seq + 1) % 256
        return buf

    def send(
        self, msg: mavlink2.MAVLink_message, sysid: int, compid: int, addr: Address | None = None
    ) -> None:
        """Send one message to ``addr`` or the current remote.

        Without a remote (udpin before the first datagram) the message is dropped and counted in
        ``stats.dropped_no_remote`` — that is normal start-up, not an error.
        """
        dest = addr or self._remote
        if dest is None or self._transport is None or self._transport.is_closing():
            self.stats.dropped_no_remote += 1
            return
        buf = self.pack(msg, sysid, compid)
        self._sendto(buf, dest)

    def queue(self, msg: mavlink2.MAVLink_message, sysid: int, compid: int) -> None:
        """Pack ``msg`` into the pending datagram for the current remote; :meth:`flush` sends it.

        Several frames per UDP datagram is what PX4 does on its UDP links (one ``sendto`` per
        batch, flushed before the datagram would exceed :attr:`max_datagram_bytes`); every MAVLink
        parser (pymavlink, MAVSDK) reads them one after another.
        """
        if not self.can_queue():
            self.stats.dropped_no_remote += 1
            return
        self._append((self.pack(msg, sysid, compid),))

    def queue_many(self, msgs, sysid: int, compid: int) -> None:
        """:meth:`queue` for several messages of one sender (the checks and codec lookup once)."""
        if not msgs:
            return
        if not self.can_queue():
            self.stats.dropped_no_remote += len(msgs)
            return
        mav = self.codec(sysid, compid)
        packer, signed = self._packer, mav.signing.sign_outgoing
        frames = []
        for msg in msgs:
            if signed:
                refresh_timestamp(mav)
            frames.append(packer(msg, mav))
            mav.seq = (mav.seq + 1) % 256
        self._append(frames)

    def can_queue(self) -> bool:
        """Whether :meth:`queue` would send (a remote is known and the endpoint is open)."""
        return self._remote is not None and self._transport is not None and not self._transport.is_closing()

    def send_frames(
        self, frames: Sequence[bytes], also_to: tuple[Address, ...] = (), delay_s: float = 0.0
    ) -> None:
        """:meth:`queue` then :meth:`flush` for frames packed elsewhere (their senders' :meth:`codec`
        sequence numbers already advanced by the caller); dropped and counted like :meth:`queue`
        without a remote. One datagram when they fit, as :meth:`flush` would send them."""
        if not frames:
            return
        if not self.can_queue():
            self.stats.dropped_no_remote += len(frames)
            return
        if not self._pending:
            data = b"".join(frames)
            if len(data) <= self.max_datagram_bytes:
                self._send_datagram(data, len(frames), also_to, delay_s)
                return
        self._append(frames)
        self.flush(also_to, delay_s)

    def _append(self, frames: Sequence[bytes]) -> None:
        limit = self.max_datagram_bytes
        for buf in frames:
            if self._pending and len(self._pending) + len(buf) > limit:
                self.flush()
            self._pending += buf
            self._pending_count += 1

    def flush(self, also_to: tuple[Address, ...] = (), delay_s: float = 0.0) -> None:
        """Send the datagram built by :meth:`queue` (no-op when empty), also to ``also_to`` peers.

        ``delay_s`` > 0 sends it that many (wall) seconds later, e.g. to model link latency.
        """
        if not self._pending:
            return
        data, n = bytes(self._pending), self._pending_count
        self._pending.clear()
        self._pending_count = 0
        self._send_datagram(data, n, also_to, delay_s)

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

    def send_bytes(self, data: bytes, addr: Address | None = None) -> None:
        """Send raw bytes (already-packed frames, or deliberate garbage in tests)."""
        dest = addr or self._remote
        if dest is None or self._transport is None or self._transport.is_closing():
            self.stats.dropped_no_remote += 1
            return
        self._sendto(data, dest)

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
        good = False
        for msg in msgs:
            msgid = msg.get_msgId()
            if msgid == mavlink2.MAVLINK_MSG_ID_BAD_DATA:
                reason = getattr(msg, "reason", "")
                kind = (
                    "garbage"
                    if "prefix" in reason
                    else "bad crc"
                    if "CRC" in reason
                    else "bad signature"
                    if "signature" in reason
                    else "bad frame"
                )
                self._faultlog.fault(kind, f"from {addr}: {reason}")
                continue
            if msgid == mavlink2.MAVLINK_MSG_ID_UNKNOWN:
                if _unknown_id(msg) in UNDECODED_PX4_IDS:  # its CRC cannot be checked: never a remote
                    self.stats.undecoded_px4_in += 1
                else:
                    self._faultlog.fault("unknown message id", f"from {addr}: {msg.get_type()}")
                continue
            good = True
            self.stats.messages_in += 1
            self._deliver(msg, addr)
        if good and (self._learn == "latest" or (self._learn == "first" and self._remote is None)):
            self._remote = addr

    def _deliver(self, msg: mavlink2.MAVLink_message, addr: Address) -> None:
        if self._on_message is not None:
            try:
                self._on_message(msg, addr)
            except Exception as exc:  # noqa: BLE001 - a handler bug must not kill the socket
                self._faultlog.fault("handler error", f"{msg.get_type()} from {addr}: {exc!r}")
                log.debug("handler error", exc_info=True)
            return
        q = self._queue
        assert q is not None
        if q.full():
            with contextlib.suppress(asyncio.QueueEmpty):
                q.get_nowait()
            self.stats.dropped_queue_full += 1
        q.put_nowait((msg, addr))

    async def recv(self, timeout_s: float | None = None) -> tuple[mavlink2.MAVLink_message, Address]:
        """Next (message, source address) from the queue; :class:`LinkTimeout` after ``timeout_s``."""
        if self._queue is None:
            raise LinkError("endpoint delivers to a callback; recv() is not available")
        if timeout_s is None:
            item = await self._queue.get()
        else:
            try:
                async with asyncio.timeout(timeout_s):
                    item = await self._queue.get()
            except TimeoutError:
                raise LinkTimeout(f"a MAVLink message on {self.name or self._local}", timeout_s) from None
        if item is _CLOSED:
            self._queue.put_nowait(_CLOSED)  # every other waiter sees it too
            raise LinkError(f"endpoint {self.name or self._local} is closed")
        return item

    async def recv_match(
        self, predicate: Callable[[mavlink2.MAVLink_message], bool], timeout_s: float
    ) -> mavlink2.MAVLink_message:
        """Wait for the first queued message satisfying ``predicate`` (others are discarded)."""
        try:
            async with asyncio.timeout(timeout_s):
                while True:
                    msg, _ = await self.recv()
                    if predicate(msg):
                        return msg
        except TimeoutError:
            raise LinkTimeout(f"matching MAVLink message on {self.name or self._local}", timeout_s) from None

    async def messages(self):
        """Async iterator over (message, address); ends when the endpoint is closed."""
        while True:
            try:
                yield await self.recv()
            except LinkError:
                if self.closed:
                    return
                raise

    def close(self) -> None:
        """Close the socket (idempotent); pending and future :meth:`recv` calls raise LinkError."""
        if self._transport is not None and not self._transport.is_closing():
            self._transport.close()
            if self._queue is not None:
                if self._queue.full():
                    with contextlib.suppress(asyncio.QueueEmpty):
                        self._queue.get_nowait()
                self._queue.put_nowait(_CLOSED)
