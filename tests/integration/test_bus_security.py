"""Swarm bus under attack over real loopback multicast (no vehicles): two genuine agents' buses, one
adversary injecting spoofed neighbours, spoofed target estimates, replays, foreign-key frames and
garbage. Signed: the neighbour tables hold only the genuine peer at its genuine position and every
injected frame is counted as rejected, by reason. Unsigned: the same attack gets in."""

import asyncio
import logging

import numpy as np
import pytest

from swarm_ctl.agent.clock import MonotonicClock
from swarm_ctl.bus import BusHub, OwnState, SwarmBus
from swarm_ctl.config import SwarmBusConfig
from swarm_ctl.geometry.frames import Home
from tests.integration.bus_adversary import BusAdversary
from tests.ports import free_udp_ports

HOME = Home(47.397742, 8.545594, 488.0)
KEY = bytes(range(1, 33))




async def _exchange_under_attack(signed: bool):
    port = free_udp_ports(1)[0]
    group = f"239.255.147.{port % 250 + 1}"
    cfg = SwarmBusConfig(port=port, group=group)
    clock = MonotonicClock()
    key = KEY if signed else None
    hubs = [BusHub(cfg, key=key), BusHub(cfg, key=key)]
    a = await SwarmBus(cfg, 1, 2.0, clock, hub=hubs[0]).open()
    b = await SwarmBus(cfg, 2, 2.0, clock, hub=hubs[1]).open()
    a.home = b.home = HOME
    adv = BusAdversary(group, port, victim=1, impersonate=2, fake=9, rate_hz=40.0).open()
    own_a = OwnState(np.array([0.0, 0.0, -30.0]), np.zeros(3), target_pos_ned_m=np.array([50.0, 0.0, 0.0]),
                     target_vel_ned_m_s=np.zeros(3), target_cov=np.eye(6))
    own_b = OwnState(np.array([0.0, 40.0, -30.0]), np.zeros(3))
    seen_fake = False
    try:
        task = adv.start(1.5)
        while not task.done():
            a.publish(own_a, 0)
            b.publish(own_b, 0)
            await asyncio.sleep(0.02)
            seen_fake |= a.table.get(9) is not None or b.table.get(9) is not None
        await task
        # let the last injections arrive (loopback: microseconds), then look
        await asyncio.sleep(0.2)
        return hubs, a, b, adv, seen_fake
    finally:
        adv.close()
        a.close()
        b.close()
        for h in hubs:
            h.close()


def test_signed_bus_rejects_every_injected_frame_by_reason(caplog):
    caplog.set_level(logging.WARNING, logger="swarm_ctl.bus.hub")
    hubs, a, b, adv, seen_fake = asyncio.run(_exchange_under_attack(signed=True))
    assert adv.sent["unsigned"] > 20 and adv.sent["replay"] > 10 and adv.sent["garbage"] > 20
    assert not seen_fake and a.table.get(9) is None and b.table.get(9) is None
    # the genuine peers, at their genuine positions; no target share but a's
    assert b.table.get(1).pos_ned_m == pytest.approx([0.0, 0.0, -30.0], abs=0.05)
    assert a.table.get(2).pos_ned_m == pytest.approx([0.0, 40.0, -30.0], abs=0.05)
    assert b.table.get(1).target.pos_ned_m == pytest.approx([50.0, 0.0, 0.0], abs=0.05)
    for hub in hubs:
        r = hub.rejected
        assert r["unsigned"] == adv.sent["unsigned"], r
        assert r["bad signature"] == adv.sent["bad signature"], r
        assert r["replay"] + r["outside window"] == adv.sent["replay"], r
        assert r["garbage"] == adv.sent["garbage"], r
        assert r["link id"] == 0
        rep = hub.security_report()
        assert rep["signed"] and rep["rejected"] == sum(adv.sent.values()) and rep["accepted"] > 50
    # rate-limited: one line per reason and hub in 1.5 s (the first), not one per frame
    lines = [r for r in caplog.records if "rejected" in r.getMessage()]
    assert 0 < len(lines) <= 2 * 5, [r.getMessage() for r in lines]


def test_unsigned_bus_lets_the_same_attack_in():
    hubs, a, b, adv, seen_fake = asyncio.run(_exchange_under_attack(signed=False))
    assert seen_fake  # the fake neighbour got into the tables
    assert hubs[0].rejected["unsigned"] == 0 and hubs[0].rejected["garbage"] == adv.sent["garbage"]
    assert not hubs[0].security_report()["signed"]
