"""The radio model: loss, delay + jitter, bandwidth cap with a finite buffer (pure, seeded)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim_bridge.radio import SIK_57600_BYTES_S, RadioChannel, RadioProfile
from swarm_ctl.errors import ConfigError


def _channel(**kw) -> RadioChannel:
    return RadioChannel(RadioProfile(**kw), np.random.default_rng(1))


def test_a_perfect_link_delivers_everything_at_once():
    ch = _channel()
    assert RadioProfile().perfect
    assert [ch.admit(t, 100) for t in (0.0, 0.1, 0.2)] == [0.0, 0.1, 0.2]


def test_loss_rate_matches_its_probability():
    ch = _channel(loss=0.2)
    got = [ch.admit(i * 0.01, 50) for i in range(20_000)]
    lost = sum(g is None for g in got) / len(got)
    assert abs(lost - 0.2) < 0.01
    assert ch.stats.lost == sum(g is None for g in got) and ch.stats.overflow == 0


def test_delay_and_jitter_bound_the_arrival_and_reorder_packets():
    ch = _channel(delay_s=0.08, jitter_s=0.04)
    sent = np.arange(2000) * 0.005  # 200 packets/s: spacing 5 ms < jitter
    at = np.array([ch.admit(t, 40) for t in sent])
    lat = at - sent
    assert lat.min() >= 0.04 - 1e-9 and lat.max() <= 0.12 + 1e-9
    assert abs(np.median(lat) - 0.08) < 0.005
    assert np.any(np.diff(at) < 0)  # some arrive before the one sent before them


def test_a_capped_link_queues_then_tail_drops_and_never_exceeds_its_rate():
    ch = _channel(rate_bytes_s=SIK_57600_BYTES_S, buffer_bytes=4096)
    # offer 20 kB/s for 10 s to a 5.76 kB/s radio
    sent = np.arange(2000) * 0.005
    at = [ch.admit(t, 100) for t in sent]
    delivered = [a for a in at if a is not None]
    rate = ch.stats.delivered_bytes / (max(delivered) - 0.0)
    assert rate <= SIK_57600_BYTES_S * 1.01
    assert rate >= SIK_57600_BYTES_S * 0.95
    assert ch.stats.overflow > 0
    # latency bounded by buffer / rate: the queue does not grow without bound
    worst = max(a - t for a, t in zip(at, sent, strict=True) if a is not None)
    assert worst <= 4096 / SIK_57600_BYTES_S + 1e-9
    assert ch.stats.max_backlog_bytes <= 4096


def test_within_its_rate_a_capped_link_drops_nothing():
    ch = _channel(rate_bytes_s=SIK_57600_BYTES_S)
    at = [ch.admit(i * 0.05, 200) for i in range(400)]  # 4 kB/s offered
    assert all(a is not None for a in at) and ch.stats.overflow == 0


def test_profiles_parse_and_refuse_bad_values():
    p = RadioProfile.parse("loss=0.15, delay_ms=80, jitter_ms=40, baud=57600")
    assert (p.loss, p.delay_s, p.jitter_s, p.rate_bytes_s) == (0.15, 0.08, 0.04, 5760.0)
    assert math.isinf(RadioProfile.parse("").rate_bytes_s)
    for bad, field in [("loss=2", "radio.loss"), ("colour=3", "radio.colour"),
                       ("delay_ms=x", "radio.delay_ms"), ("buffer=10", "radio.buffer_bytes"),
                       ("jitter_ms=nan", "radio.jitter_s")]:
        with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
            RadioProfile.parse(bad)
