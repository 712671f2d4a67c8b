"""One UDP endpoint of an emulated vehicle and its telemetry schedule (:class:`Link`)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from sim_bridge.mavlink.scheduler import StreamScheduler
from swarm_ctl.wire.udp import MavlinkEndpoint

#: a peer that talked to a link within this many simulated seconds also receives its telemetry
PEER_TIMEOUT_S = 5.0



@dataclass(slots=True)
class Link:
    """One UDP endpoint of a vehicle and its telemetry schedule (``name``: 'offboard' or 'gcs').

    ``reply_to`` is the address of the message being handled (replies go there); ``peer`` is the
    latest address heard, which also receives telemetry for :data:`PEER_TIMEOUT_S`.
    """

    name: str
    endpoint: MavlinkEndpoint
    scheduler: StreamScheduler
    camera_detections: bool = True
    reply_to: tuple[str, int] | None = None
    peer: tuple[str, int] | None = None
    peer_t: float = -math.inf

    def heard(self, addr: tuple[str, int], t: float) -> None:
        self.peer = addr
        self.peer_t = t

    def peers(self, t: float) -> tuple[tuple[str, int], ...]:
        """Extra telemetry destinations at ``t`` (the recent peer, if any)."""
        if self.peer is not None and t - self.peer_t <= PEER_TIMEOUT_S:
            return (self.peer,)
        return ()
