"""The emulator's per-link data rate (PX4's ``mavlink start -r``): streams scaled down to fit, as PX4 does."""

import pytest

from sim_bridge.mavlink.msgids import HEARTBEAT
from sim_bridge.mavlink.rates import stream_rates
from sim_bridge.mavlink.scheduler import MIN_RATE_MULT, StreamScheduler
from swarm_ctl.wire.sizes import frame_bytes

ATTITUDE, LOCAL_POSITION_NED = 30, 32


def _bytes_per_s(s: StreamScheduler, seconds: float = 20.0) -> tuple[float, dict[int, int]]:
    """Run the scheduler for ``seconds`` of simulated time; bytes/s of what went out, and counts."""
    t, counts = 2.0, {}
    while t < 2.0 + seconds:
        for mid in s.due(t):
            counts[mid] = counts.get(mid, 0) + 1
        t += s.tick_s
    total = 0
    for mid, n in counts.items():
        try:
            total += n * frame_bytes(mid)
        except ValueError:
            total += n * 44
    return total / seconds, counts


def test_without_a_data_rate_streams_go_at_their_rates():
    s = StreamScheduler(stream_rates("px4", "offboard"))
    bps, counts = _bytes_per_s(s)
    assert s.rate_mult == 1.0
    assert counts[ATTITUDE] / 20.0 == pytest.approx(100.0, rel=0.05)  # PX4 SITL's onboard link
    assert bps > 15_000


def test_a_radio_data_rate_scales_every_stream_but_the_heartbeat_to_fit():
    s = StreamScheduler(stream_rates("px4", "offboard"), data_rate_bytes_s=5760)
    bps, counts = _bytes_per_s(s)
    assert 0.1 < s.rate_mult < 0.5
    assert bps <= 5760 * 1.05
    # PX4 SITL at -b 57600 -r 5760 measured LOCAL_POSITION_NED ≈ 6.6 Hz, ATTITUDE ≈ 20 Hz
    assert counts[LOCAL_POSITION_NED] / 20.0 == pytest.approx(6.6, abs=1.5)
    assert counts[ATTITUDE] / 20.0 == pytest.approx(21.0, abs=4.0)
    assert counts[HEARTBEAT] / 20.0 == pytest.approx(1.0, abs=0.1)
    assert s.interval_us(ATTITUDE) == 10_000  # MESSAGE_INTERVAL reports what was asked for


def test_stopping_streams_gives_the_budget_back_to_the_rest():
    s = StreamScheduler(stream_rates("px4", "offboard"), data_rate_bytes_s=5760)
    before = s.rate_mult
    for mid in list(stream_rates("px4", "offboard")):
        if mid not in (HEARTBEAT, ATTITUDE, LOCAL_POSITION_NED):
            s.set_interval(mid, -1, 0.0)
    s.set_interval(ATTITUDE, 20_000, 0.0)
    s.set_interval(LOCAL_POSITION_NED, 20_000, 0.0)
    assert s.rate_mult == 1.0 > before  # 2 × 50 Hz × 40 B fits: nothing scaled
    _, counts = _bytes_per_s(s)
    assert counts[ATTITUDE] / 20.0 == pytest.approx(50.0, rel=0.05)


def test_the_multiplier_has_a_floor_and_a_bad_rate_is_refused():
    s = StreamScheduler(stream_rates("px4", "offboard"), data_rate_bytes_s=10.0)
    assert s.rate_mult == MIN_RATE_MULT
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="data rate"):
            StreamScheduler({ATTITUDE: 10.0}, data_rate_bytes_s=bad)
