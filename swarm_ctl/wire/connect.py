"""Open any MAVLink endpoint from its URL: UDP (:mod:`.udp`), TCP or serial (:mod:`.stream`)."""

from __future__ import annotations

from swarm_ctl.wire.stream import StreamEndpoint
from swarm_ctl.wire.udp import MavlinkEndpoint
from swarm_ctl.wire.url import EndpointUrl, UdpUrl, parse_url

Endpoint = MavlinkEndpoint | StreamEndpoint


async def open_endpoint(url: str | EndpointUrl, **kwargs) -> Endpoint:
    """The endpoint for ``url`` (see :mod:`swarm_ctl.wire.url` for the forms), opened in the running
    loop; keyword arguments as :meth:`MavlinkEndpoint.open` (``on_message``, ``name``, ``packer``, …).

    Raises :class:`~swarm_ctl.errors.LinkError` naming the URL when it is malformed or cannot be
    opened (an address that cannot be bound, a serial device that is not there).
    """
    u = parse_url(url) if isinstance(url, str) else url
    if isinstance(u, UdpUrl):
        return await MavlinkEndpoint.from_url(u, **kwargs)
    stream_kwargs = {k: v for k, v in kwargs.items() if k != "learn_remote"}
    return await StreamEndpoint.from_url(u, **stream_kwargs)
