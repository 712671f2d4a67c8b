"""A neighbour's clock in ours (swarm_ctl.bus.peer_clock) and the times the bus's rays and estimates
carry (swarm_ctl.bus.table / codec, real MAVLink encoding): taken, not received."""

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from swarm_ctl.bus.codec import OwnState, decode_into, encode_own_state
from swarm_ctl.bus.peer_clock import PeerClock
from swarm_ctl.bus.table import PeerTable
from swarm_ctl.geometry.frames import Home

HOME = Home(42.30, -83.23, 180.0)


def _radio_latencies(n: int, rng) -> np.ndarray:
    """20 ms of air time plus a queue that fills and drains (up to ≈ 0.7 s), as a SiK radio's."""
    queue = 0.7 * (np.arange(n) % 25) / 25.0  # fills over 2.5 s, then empties
    return 0.02 + queue + rng.uniform(0.0, 0.005, n)


def test_a_neighbours_time_is_read_in_ours_late_by_the_links_smallest_latency_only():
    rng = np.random.default_rng(1)
    clock = PeerClock(window_s=10.0)
    offset = 1234.5  # its autopilot booted 1234.5 s after ours
    sent = np.arange(0.0, 30.0, 0.1)
    lat = _radio_latencies(len(sent), rng)
    err_local, err_receipt = [], []
    for s, d in zip(sent, lat, strict=True):
        received = s + offset + d
        clock.observe(s, received)
        if s > 5.0:
            err_local.append(clock.to_local(s) - (s + offset))
            err_receipt.append(received - (s + offset))
    assert np.median(err_receipt) > 0.15  # the queue
    assert 0.0 <= np.median(err_local) < 0.03 and max(err_local) < 0.03
    assert clock.to_local(sent[-1] + 100.0) == pytest.approx(sent[-1] + offset + lat[-1])  # never ahead


def test_a_neighbour_that_restarts_is_relearned_at_once():
    clock = PeerClock()
    for k in range(50):
        clock.observe(500.0 + 0.1 * k, 1000.0 + 0.1 * k + 0.03)
    assert clock.offset_s == pytest.approx(500.03)
    for k in range(5):  # its companion computer rebooted: its time starts again near zero
        clock.observe(3.0 + 0.1 * k, 1010.0 + 0.1 * k + 0.03)
    assert clock.resets == 1 and clock.offset_s == pytest.approx(1007.03)
    assert clock.to_local(3.2) == pytest.approx(1010.23)


def test_the_window_forgets_an_old_minimum():
    clock = PeerClock(window_s=2.0)
    clock.observe(0.0, 10.0)  # offset + latency 10.0
    for k in range(1, 40):
        clock.observe(0.1 * k, 0.1 * k + 10.5)  # 0.5 s more: within reset_s, not a restart
    assert clock.resets == 0 and clock.offset_s == pytest.approx(10.5)
    with pytest.raises(ValueError):
        PeerClock(window_s=0.0)


def test_rays_and_estimates_over_a_queueing_radio_carry_the_time_they_were_taken():
    """A neighbour publishes position, estimate and ray each 0.1 s with its own clock; the datagrams
    come through a radio's queue. The ray's ``taken_s`` and the estimate's time are when they were
    sent, in our clock, within the air time; the receipt is up to the queue's 0.7 s later."""
    rng = np.random.default_rng(2)
    table = PeerTable(own_system_id=1, stale_after_s=5.0)
    codec = mavlink2.MAVLink(None, srcSystem=2, srcComponent=191)
    parser = mavlink2.MAVLink(None)
    offset = -40.0  # its clock is 40 s ahead of ours
    sent = np.arange(10.0, 40.0, 0.1)
    lat = _radio_latencies(len(sent), rng)
    ray_err, target_err, queue = [], [], []
    for s, d in zip(sent, lat, strict=True):
        own = OwnState(np.array([0.0, 0.0, -50.0]), np.zeros(3), target_pos_ned_m=np.array([80.0, 0.0, 0.0]),
                       target_vel_ned_m_s=np.zeros(3), target_cov=np.eye(6), sees_target=True,
                       ray_ned_m=np.array([80.0, 0.0, 50.0]))
        received = s + offset + d
        for m in encode_own_state(own, HOME, int(round(s * 1000))):
            for back in parser.parse_buffer(m.pack(codec)) or []:
                decode_into(table, back, HOME, received)
        p = table.get(2)
        assert p.ray.t_s == received and p.ray.taken_s <= received
        if s > 15.0:
            ray_err.append(p.ray.taken_s - (s + offset))
            target_err.append(p.target.t_s - (s + offset))
            queue.append(d)
    assert np.median(queue) > 0.15
    assert max(np.abs(ray_err)) < 0.03 and max(np.abs(target_err)) < 0.03
