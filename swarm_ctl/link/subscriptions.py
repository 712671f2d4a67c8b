"""Message subscriptions of a link: bounded async streams and synchronous callbacks.

:class:`Subscriptions` is the link's registry: :meth:`Subscriptions.subscribe` hands out a
:class:`MessageSubscription` (``async for msg in sub`` / ``await sub.get(timeout_s)``),
:meth:`Subscriptions.add_message_callback` registers a callback, and the link's dispatch hands
every accepted message to :meth:`Subscriptions.deliver`. Filters: message type, source system
(-1 = the link's target system, None = any) and source component (None = any).
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from swarm_ctl.errors import LinkError, LinkTimeout

log = logging.getLogger(__name__)

MAVLinkMessage = mavlink.MAVLink_message
MessageCallback = Callable[[MAVLinkMessage], None]


class MessageSubscription:
    """Bounded async stream of MAVLink messages of one type (oldest dropped when full).

    Use as ``async for msg in sub`` or ``await sub.get(timeout_s)``; close it (or use
    ``with link.subscribe(...) as sub``) to unsubscribe. Iteration ends when the link closes.
    """

    _CLOSED = object()

    def __init__(self, registry: Subscriptions, msg_type: str | None, system: int | None,
                 component: int | None, maxsize: int) -> None:
        self.msg_type = msg_type
        self.system = system
        self.component = component
        self.dropped = 0
        self._registry = registry
        self._queue: asyncio.Queue = asyncio.Queue(maxsize=maxsize)
        self._closed = False

    def matches(self, msg: MAVLinkMessage) -> bool:
        return ((self.system is None or msg.get_srcSystem() == self.system)
                and (self.component is None or msg.get_srcComponent() == self.component))

    def _push(self, item) -> None:
        if self._queue.full():
            self._queue.get_nowait()
            self.dropped += 1
        self._queue.put_nowait(item)

    async def get(self, timeout_s: float | None = None) -> MAVLinkMessage:
        """Next message; :class:`LinkTimeout` after ``timeout_s``; :class:`LinkError` once closed."""
        if self._closed and self._queue.empty():
            raise LinkError(f"subscription to {self.msg_type} is closed")
        try:
            async with asyncio.timeout(timeout_s):
                item = await self._queue.get()
        except TimeoutError:
            raise LinkTimeout(f"{self.msg_type} from system {self.system} component {self.component}",
                              timeout_s or 0.0) from None
        if item is self._CLOSED:
            self._queue.put_nowait(item)  # keep later get() calls failing too
            raise LinkError(f"subscription to {self.msg_type} is closed")
        return item

    def __aiter__(self) -> AsyncIterator[MAVLinkMessage]:
        return self

    async def __anext__(self) -> MAVLinkMessage:
        try:
            return await self.get()
        except LinkTimeout:  # pragma: no cover - get() without timeout never times out
            raise
        except LinkError:
            raise StopAsyncIteration from None

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._registry._unsubscribe(self)
            self._push(self._CLOSED)

    def __enter__(self) -> MessageSubscription:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclass(slots=True)
class _Callback:
    fn: MessageCallback
    msg_type: str | None
    system: int | None
    component: int | None

    def matches(self, msg: MAVLinkMessage) -> bool:
        return ((self.system is None or msg.get_srcSystem() == self.system)
                and (self.component is None or msg.get_srcComponent() == self.component))


class Subscriptions:
    """The subscription part of one link (``system=-1`` in the filters means ``target_system``)."""

    def __init__(self, *, name: str, target_system: int, queue_size: int) -> None:
        self.name = name
        self.target_system = target_system
        self.queue_size = queue_size
        self._subs: list[MessageSubscription] = []
        self._callbacks: list[_Callback] = []

    def subscribe(self, msg_type: str | None, *, component: int | None = None,
                  system: int | None = -1, maxsize: int | None = None) -> MessageSubscription:
        """Stream of messages of ``msg_type`` (e.g. ``"CAMERA_TRACKING_IMAGE_STATUS"``; None = all).

        ``system`` defaults (-1) to the target system; None = any system. ``component`` None = any
        (e.g. ``component=link.camera_component_id`` for the camera).
        """
        sub = MessageSubscription(self, msg_type.upper() if msg_type else None,
                                  self.target_system if system == -1 else system, component,
                                  maxsize or self.queue_size)
        self._subs.append(sub)
        return sub

    def add_message_callback(self, msg_type: str | None, callback: MessageCallback, *,
                             component: int | None = None, system: int | None = -1) -> Callable[[], None]:
        """Call ``callback(msg)`` synchronously for every matching message; returns the remover.

        Keep callbacks short and non-blocking; an exception in one is logged and swallowed.
        """
        cb = _Callback(callback, msg_type.upper() if msg_type else None,
                       self.target_system if system == -1 else system, component)
        self._callbacks.append(cb)

        def remove() -> None:
            if cb in self._callbacks:
                self._callbacks.remove(cb)
        return remove

    def _unsubscribe(self, sub: MessageSubscription) -> None:
        if sub in self._subs:
            self._subs.remove(sub)

    def deliver(self, msg: MAVLinkMessage) -> None:
        """Hand one accepted message to every matching subscription, then every matching callback."""
        mtype = msg.get_type()
        for sub in self._subs:
            if (sub.msg_type is None or sub.msg_type == mtype) and sub.matches(msg):
                sub._push(msg)
        for cb in list(self._callbacks):
            if (cb.msg_type is None or cb.msg_type == mtype) and cb.matches(msg):
                try:
                    cb.fn(msg)
                except Exception:  # noqa: BLE001 - a subscriber bug must not kill the link
                    log.exception("%s: message callback for %s failed", self.name, mtype)

    def close_all(self) -> None:
        """End every subscription (their iterations stop)."""
        for sub in list(self._subs):
            sub.close()
