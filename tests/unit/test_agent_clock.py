"""Clocks and the drift-free rate loop (virtual time; no wall-clock assertions)."""

import asyncio

import pytest

from swarm_ctl.agent.clock import LoopStats, ScaledClock, VehicleClock, rate_loop


class FakeClock:
    """Virtual time: sleep_until jumps to the deadline plus an optional per-tick work time."""

    speed = 1.0

    def __init__(self):
        self.t = 100.0

    def now(self):
        return self.t

    async def sleep_until(self, t_s):
        self.t = max(self.t, t_s)
        await asyncio.sleep(0)


def test_rate_loop_absolute_deadlines_no_drift():
    async def main():
        clock = FakeClock()
        ticks = []
        async for tick in rate_loop(clock, 10.0):
            ticks.append(tick.scheduled_s)
            clock.t += 0.013  # work inside the tick does not shift later deadlines
            if len(ticks) == 50:
                break
        return ticks

    ticks = asyncio.run(main())
    assert ticks[-1] == pytest.approx(100.0 + 4.9)
    assert all(b - a == pytest.approx(0.1) for a, b in zip(ticks, ticks[1:], strict=False))


def test_rate_loop_skips_missed_deadlines():
    async def main():
        clock = FakeClock()
        stats = LoopStats()
        out = []
        async for tick in rate_loop(clock, 10.0, stats):
            out.append(tick.index)
            if tick.index == 2:
                clock.t += 0.35  # a long stall: deadlines 3, 4, 5 are past
            if len(out) == 5:
                break
        return out, stats

    out, stats = asyncio.run(main())
    assert out == [0, 1, 2, 6, 7] and stats.missed == 3


def test_vehicle_clock_learns_rate_and_offset():
    mono = [0.0]
    vc = VehicleClock(mono=lambda: mono[0], min_span_s=1.0)
    for k in range(60):
        mono[0] = k * 0.1
        vc.observe(int(5000 + k * 100 * 4), mono_s=mono[0])  # vehicle runs 4x
    assert vc.speed == pytest.approx(4.0, rel=1e-3)
    assert vc.now() == pytest.approx(5.0 + 59 * 0.4, abs=1e-3)
    assert vc.wall_s(4.0) == pytest.approx(1.0, rel=1e-3)


def test_scaled_clock():
    mono = [10.0]
    c = ScaledClock(3.0, t0_s=1.0, mono=lambda: mono[0])
    mono[0] = 12.0
    assert c.now() == pytest.approx(7.0) and c.wall_s(3.0) == pytest.approx(1.0)
    with pytest.raises(ValueError):
        ScaledClock(0.0)
