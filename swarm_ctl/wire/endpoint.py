"""What every MAVLink 2 endpoint shares, whatever carries its bytes (UDP, TCP, a serial line).

:class:`EndpointCore` owns the MAVLink side of an endpoint; a transport subclass owns the bytes:

* one pymavlink codec per ``(sysid, compid)`` sender, so every sender has its own sequence number
  (MAVLink's per-component ``seq``), MAVLink 2 signing when a codec signs;
* batching (:meth:`EndpointCore.queue` / :meth:`EndpointCore.flush`): several frames per write, as
  PX4 sends them, flushed before a batch exceeds :attr:`EndpointCore.max_datagram_bytes`;
* classification of parsed frames: garbage, bad CRC, bad signature, unknown message ids are counted
  in :attr:`EndpointCore.faults` and logged at most once per kind per ``log_interval_s``
  (:class:`~swarm_ctl.wire.ratelog.RateLimitedLog`); PX4's undecodable-but-normal ids are counted
  apart; good messages go to a callback or to a bounded async queue (oldest dropped when full);
* :meth:`EndpointCore.recv` / :meth:`EndpointCore.recv_match` / :meth:`EndpointCore.messages`.

A subclass provides ``_transport`` (anything with ``is_closing()``), ``_remote`` (where sends go;
None = nowhere yet), :meth:`EndpointCore._send_datagram` and :meth:`EndpointCore._sendto`, and
calls :meth:`EndpointCore._handle_parsed` with what its parser produced.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink2

from swarm_ctl.errors import LinkError, LinkTimeout
from swarm_ctl.wire.ratelog import RateLimitedLog
from swarm_ctl.wire.signing import refresh_timestamp

log = logging.getLogger(__name__)

Address = tuple[str, int]
MessageCallback = Callable[[mavlink2.MAVLink_message, Address], None]

_CLOSED = object()  # queue sentinel put by close()

#: How an endpoint turns a message into bytes: pymavlink's own ``msg.pack(mav)`` unless the owner
#: passes another packer (the emulator passes its byte-identical faster framer, sim_bridge's framing).
Packer = Callable[[mavlink2.MAVLink_message, mavlink2.MAVLink], bytes]


def pymavlink_pack(msg: mavlink2.MAVLink_message, mav: mavlink2.MAVLink) -> bytes:
    """``msg.pack(mav)``: pymavlink's MAVLink 2 encoding (payload, framing, CRC, signing)."""
    return msg.pack(mav)


#: Message ids real PX4 SITL sends that pymavlink's ``common`` dialect does not define (measured on
#: PX4 SITL: LINK_NODE_STATUS 8, TIME_ESTIMATE_TO_TARGET 380, EVENT 410, CURRENT_EVENT_SEQUENCE 411,
#: CURRENT_MODE 436; and their siblings RESPONSE_EVENT_ERROR 413, AVAILABLE_MODES 435,
#: AVAILABLE_MODES_MONITOR 437). Every PX4 link carries them: not a fault.
UNDECODED_PX4_IDS = frozenset({8, 380, 410, 411, 413, 435, 436, 437})


@dataclass(slots=True)
class EndpointStats:
    """Traffic counters of one endpoint (faults are in :attr:`EndpointCore.faults`).

    ``datagrams_*`` count writes and reads of the transport: UDP datagrams, or stream chunks.
    """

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
    bytes_in: int = 0
    #: writes refused because the transport's buffer is full (a serial line slower than the sender)
    dropped_backpressure: int = 0


def _unknown_id(msg: mavlink2.MAVLink_message) -> int:
    """The message id of pymavlink's ``MAVLink_unknown`` (its type name is ``UNKNOWN_<id>``)."""
    try:
        return int(msg.get_type().rpartition("_")[2])
    except ValueError:
        return -1


def bad_data_kind(reason: str) -> str:
    """The fault kind of a pymavlink ``BAD_DATA`` reason: garbage, bad crc, bad signature, bad frame."""
    if "prefix" in reason:
        return "garbage"
    if "CRC" in reason:
        return "bad crc"
    if "signature" in reason:
        return "bad signature"
    return "bad frame"


class EndpointCore:
    """The MAVLink half of an endpoint; see the module docstring for what a transport adds."""

    def __init__(
        self,
        *,
        remote: Address | None,
        on_message: MessageCallback | None,
        queue_size: int,
        name: str,
        log_interval_s: float,
        clock: Callable[[], float],
        packer: Packer = pymavlink_pack,
        logger_name: str = __name__,
    ) -> None:
        self.name = name
        self._packer = packer
        self._remote = remote
        self._on_message = on_message
        self._queue: asyncio.Queue[tuple[mavlink2.MAVLink_message, Address]] | None = (
            None if on_message is not None else asyncio.Queue(maxsize=queue_size)
        )
        self._senders: dict[tuple[int, int], mavlink2.MAVLink] = {}
        self._transport = None
        self._pending = bytearray()
        self._pending_count = 0
        #: flush a queued batch before it grows beyond this (fits a 1500-byte Ethernet MTU)
        self.max_datagram_bytes = 1400
        self._local: Address = ("", 0)
        self.stats = EndpointStats()
        self._faultlog = RateLimitedLog(
            logging.getLogger(f"{logger_name}.{name}" if name else logger_name), log_interval_s, clock
        )

    # ---- properties --------------------------------------------------------------------------
    @property
    def local_address(self) -> Address:
        """The bound (host, port); the real port when opened with port 0."""
        return self._local

    @property
    def remote_address(self) -> Address | None:
        """Where :meth:`send` goes; None while there is nowhere to send (no peer yet)."""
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

        Without a remote (udpin before the first datagram, a stream not connected) the message is
        dropped and counted in ``stats.dropped_no_remote`` — that is normal start-up, not an error.
        """
        dest = addr or self._remote
        if dest is None or self._transport is None or self._transport.is_closing():
            self.stats.dropped_no_remote += 1
            return
        buf = self.pack(msg, sysid, compid)
        self._sendto(buf, dest)

    def queue(self, msg: mavlink2.MAVLink_message, sysid: int, compid: int) -> None:
        """Pack ``msg`` into the pending batch for the current remote; :meth:`flush` sends it.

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
        """Send the batch built by :meth:`queue` (no-op when empty), also to ``also_to`` peers
        (datagram transports only).

        ``delay_s`` > 0 sends it that many (wall) seconds later, e.g. to model link latency.
        """
        if not self._pending:
            return
        data, n = bytes(self._pending), self._pending_count
        self._pending.clear()
        self._pending_count = 0
        self._send_datagram(data, n, also_to, delay_s)

    def send_bytes(self, data: bytes, addr: Address | None = None) -> None:
        """Send raw bytes (already-packed frames, or deliberate garbage in tests)."""
        dest = addr or self._remote
        if dest is None or self._transport is None or self._transport.is_closing():
            self.stats.dropped_no_remote += 1
            return
        self._sendto(data, dest)

    def _send_datagram(self, data: bytes, n: int, also_to: tuple[Address, ...], delay_s: float) -> None:
        raise NotImplementedError

    def _sendto(self, buf: bytes, dest: Address, n_messages: int = 1) -> None:
        raise NotImplementedError

    # ---- receiving ---------------------------------------------------------------------------
    def _handle_parsed(self, msgs, addr: Address) -> bool:
        """Count, log or deliver what a parser produced from ``addr``; True if any was a valid message."""
        good = False
        for msg in msgs:
            msgid = msg.get_msgId()
            if msgid == mavlink2.MAVLINK_MSG_ID_BAD_DATA:
                reason = getattr(msg, "reason", "")
                self._faultlog.fault(bad_data_kind(reason), f"from {addr}: {reason}")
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
        return good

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

    def _wake_receivers(self) -> None:
        """Make pending and future :meth:`recv` calls raise LinkError (called by ``close``)."""
        if self._queue is not None:
            if self._queue.full():
                with contextlib.suppress(asyncio.QueueEmpty):
                    self._queue.get_nowait()
            self._queue.put_nowait(_CLOSED)
