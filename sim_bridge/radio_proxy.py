"""A UDP relay that puts a radio between two MAVLink peers: one :class:`~sim_bridge.radio.RadioChannel`
per direction (loss, delay + jitter, bandwidth cap with a finite buffer).

It works for any UDP MAVLink peer — an agent and the emulator, or an agent and real PX4 SITL — so
the same impairment is measured on both::

    agent (udpout → 127.0.0.1:LISTEN) ── proxy ── (udpout → UPSTREAM) PX4 / emulator

Datagrams from the client side (the first sender heard on ``listen``, then the latest) go "up" to
``upstream`` from the proxy's own ephemeral socket; what comes back on that socket goes "down" to
the client. A datagram is the unit of loss, as on a radio that carries whole MAVLink frames.
"""

from __future__ import annotations

import asyncio
import logging

import numpy as np

from sim_bridge.radio import RadioChannel, RadioProfile

log = logging.getLogger(__name__)

Address = tuple[str, int]


class _Side(asyncio.DatagramProtocol):
    def __init__(self, on_datagram) -> None:
        self._on_datagram = on_datagram
        self.transport: asyncio.DatagramTransport | None = None

    def connection_made(self, transport) -> None:  # type: ignore[override]
        self.transport = transport

    def datagram_received(self, data: bytes, addr) -> None:  # type: ignore[override]
        self._on_datagram(data, (addr[0], addr[1]))


class RadioProxy:
    """Open with :meth:`start`; :attr:`listen_address` is where the client sends."""

    def __init__(self, up: RadioChannel, down: RadioChannel, upstream: Address) -> None:
        self.up, self.down, self.upstream = up, down, upstream
        self._loop = asyncio.get_running_loop()
        self._client: Address | None = None
        self._listen = _Side(self._from_client)
        self._out = _Side(self._from_upstream)

    @classmethod
    async def start(
        cls,
        listen: Address,
        upstream: Address,
        up: RadioProfile,
        down: RadioProfile,
        rng: np.random.Generator,
    ) -> RadioProxy:
        """Bind ``listen`` (port 0 = any) and relay to ``upstream`` through the two profiles."""
        proxy = cls(RadioChannel(up, rng), RadioChannel(down, rng), upstream)
        loop = proxy._loop
        await loop.create_datagram_endpoint(lambda: proxy._listen, local_addr=listen)
        await loop.create_datagram_endpoint(lambda: proxy._out, local_addr=(listen[0], 0))
        return proxy

    @property
    def listen_address(self) -> Address:
        return self._listen.transport.get_extra_info("sockname")[:2]  # type: ignore[union-attr]

    def _from_client(self, data: bytes, addr: Address) -> None:
        self._client = addr
        self._schedule(self.up, data, self._out, self.upstream)

    def _from_upstream(self, data: bytes, addr: Address) -> None:
        if self._client is not None:
            self._schedule(self.down, data, self._listen, self._client)

    def _schedule(self, channel: RadioChannel, data: bytes, side: _Side, dest: Address) -> None:
        now = self._loop.time()
        at = channel.admit(now, len(data))
        if at is None:
            return
        if at <= now:
            self._send(side, data, dest)
        else:
            self._loop.call_at(at, self._send, side, data, dest)

    @staticmethod
    def _send(side: _Side, data: bytes, dest: Address) -> None:
        t = side.transport
        if t is not None and not t.is_closing():
            t.sendto(data, dest)

    def close(self) -> None:
        for side in (self._listen, self._out):
            if side.transport is not None:
                side.transport.close()
