"""A swarm-bus watcher and a beacon, run as processes in a test's network namespaces (no tests here).

``python -m tests.integration.bus_watch listen BUS_JSON --seconds S`` opens the product's own bus
socket (:class:`swarm_ctl.bus.hub.BusHub`: the same multicast / broadcast socket and signature checks
as an agent) with the ``bus`` section given as JSON, prints ``{"listening": true}`` once the socket
is open, listens ``S`` seconds and prints one JSON line: ``{"accepted", "rejected_by_reason",
"systems": {sysid: frames}, "senders": [address, ...]}`` — what an operator's machine on the LAN
hears of the swarm. ``beacon BUS_JSON --system-id N --count K``
sends K unsigned HEARTBEATs from system N through the same socket (the namespace lab's own test).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
from collections import Counter

from pymavlink.dialects.v20 import common as mavlink2

from swarm_ctl.bus.hub import BusHub
from swarm_ctl.config.mission import SwarmBusConfig


class _Count:
    def __init__(self) -> None:
        self.systems: Counter[int] = Counter()

    def on_message(self, m) -> None:
        self.systems[m.get_srcSystem()] += 1


async def listen(cfg: SwarmBusConfig, seconds: float) -> dict:
    hub = BusHub(cfg)
    senders: set[str] = set()
    raw = hub._on_datagram

    def on_datagram(data: bytes, addr=None) -> None:
        if addr:
            senders.add(addr[0])
        raw(data, addr)

    hub._on_datagram = on_datagram  # type: ignore[method-assign]  # also note who sent
    count = _Count()
    hub.attach(count)
    await hub.open()
    print(json.dumps({"listening": True}), flush=True)  # the test starts the beacon on this line
    try:
        await asyncio.sleep(seconds)
    finally:
        hub.close()
    return {"accepted": hub.accepted, "rejected_by_reason": dict(hub.rejected),
            "systems": {str(k): v for k, v in sorted(count.systems.items())}, "senders": sorted(senders)}


async def beacon(cfg: SwarmBusConfig, system_id: int, count: int, period_s: float) -> dict:
    hub = BusHub(cfg, key=None)
    await hub.open()
    mav = mavlink2.MAVLink(None, srcSystem=system_id, srcComponent=cfg.component_id)
    try:
        for _ in range(count):
            hub.sendto(mav.heartbeat_encode(mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_INVALID,
                                            0, 0, 0).pack(mav))
            await asyncio.sleep(period_s)
    finally:
        hub.close()
    return {"sent": count}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bus_watch")
    ap.add_argument("role", choices=("listen", "beacon"))
    ap.add_argument("bus", help="the bus section as JSON (SwarmBusConfig)")
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--system-id", type=int, default=250)
    ap.add_argument("--count", type=int, default=20)
    ap.add_argument("--period", type=float, default=0.1)
    a = ap.parse_args(argv)
    cfg = SwarmBusConfig.model_validate(json.loads(a.bus))
    if a.role == "listen":
        out = asyncio.run(listen(cfg, a.seconds))
    else:
        out = asyncio.run(beacon(cfg, a.system_id, a.count, a.period))
    print(json.dumps(out), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
