"""tests/ports.py: per-worker port slices, free and never handed out twice."""

from __future__ import annotations

import os
import socket

import pytest

from tests.ports import RESERVED, WINDOW, PortPool, free_udp_ports, port_is_free, worker_slice

EPHEMERAL = (32768, 60999)


def _in(p: int, ranges) -> bool:
    return any(a <= p <= b for a, b in ranges)


def test_worker_slices_are_disjoint_and_avoid_px4_product_and_ephemeral_ports():
    n = 8
    slices = [worker_slice(f"gw{k}", n, EPHEMERAL) for k in range(n)]
    seen: set[int] = set()
    for s in slices:
        assert len(s) > 500
        assert not seen & set(s)
        seen |= set(s)
    assert all(WINDOW[0] <= p < WINDOW[1] for p in seen)
    assert not any(_in(p, RESERVED) for p in seen)
    assert not any(_in(p, ((14540, 14600), (18570, 18600), (13030, 13100), (5600, 5600))) for p in seen)
    # the product's emulated runs probe 20000-31999 (sim_bridge.ports.consecutive_free_udp_ports)
    assert max(seen) < 20000
    # a single process outside xdist takes the whole window
    assert set(worker_slice(None, None, EPHEMERAL)) >= seen


def test_a_slice_never_overlaps_an_ephemeral_range_that_reaches_into_the_window():
    s = worker_slice("gw0", 2, (15000, 60999))
    assert s and max(s) < 15000
    with pytest.raises(RuntimeError, match="ephemeral"):
        worker_slice(None, None, (1024, 65535))


def test_pool_hands_out_consecutive_ports_once_and_skips_taken_ones():
    ports = worker_slice("gw3", 4, EPHEMERAL)
    pool = PortPool(ports, start=0)
    first = pool.take(3)
    assert first == list(range(first[0], first[0] + 3))
    # hold the next port open elsewhere: the pool steps over it
    nxt = ports[ports.index(first[-1]) + 1]
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as held:
        held.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as the swarm bus binds
        held.bind(("127.0.0.1", nxt))
        assert not port_is_free(nxt)
        second = pool.take(2)
    assert nxt not in second and not set(first) & set(second)


def test_pool_is_used_up_rather_than_repeating_a_port(monkeypatch):
    monkeypatch.setattr("tests.ports.port_is_free", lambda port: True)
    pool = PortPool([40001, 40002, 40003], start=1)
    got = pool.take(1) + pool.take(1) + pool.take(1)
    assert sorted(got) == [40001, 40002, 40003]
    with pytest.raises(RuntimeError, match="used up"):
        pool.take(1)


def test_no_consecutive_run_across_a_gap(monkeypatch):
    monkeypatch.setattr("tests.ports.port_is_free", lambda port: True)
    pool = PortPool([40001, 40002, 40010, 40011, 40012], start=0)
    assert pool.take(3) == [40010, 40011, 40012]


def test_free_udp_ports_can_be_bound_and_differ_between_calls():
    a, b = free_udp_ports(2), free_udp_ports(1)
    assert not set(a) & set(b)
    # from this worker's own slice (the whole window outside xdist)
    env = os.environ
    mine = worker_slice(env.get("PYTEST_XDIST_WORKER"), int(env.get("PYTEST_XDIST_WORKER_COUNT", "1")))
    assert set(a + b) <= set(mine)
    for p in a + b:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", p))
