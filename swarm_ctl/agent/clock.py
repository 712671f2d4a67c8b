"""Injectable clocks and a drift-free rate loop.

A :class:`Clock` gives ``now()`` in seconds of *vehicle time* and sleeps until an absolute time.
Three implementations:

* :class:`MonotonicClock` — wall time (``time.monotonic``), speed 1.
* :class:`ScaledClock`    — ``t = t0 + speed · (mono − mono0)``: an emulator run with ``--speed``.
* :class:`VehicleClock`   — follows the autopilot's ``time_boot_ms``: offset and rate learned from
  (local, vehicle) pairs, so the control loop runs at 1/Δt of *vehicle* time whatever the
  emulator's speed.

:func:`rate_loop` keeps an absolute next deadline ``t_k = t_0 + k·T`` (no drift); a late tick
skips the deadlines already past (counted in :class:`LoopStats`) instead of bunching up.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections import deque
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass
from typing import Protocol


class Clock(Protocol):
    """Seconds of vehicle time; ``speed`` = vehicle seconds per wall second."""

    @property
    def speed(self) -> float: ...

    def now(self) -> float: ...

    async def sleep_until(self, t_s: float) -> None: ...


class MonotonicClock:
    """Wall clock (``time.monotonic``)."""

    speed = 1.0

    def __init__(self, mono: Callable[[], float] = time.monotonic) -> None:
        self._mono = mono

    def now(self) -> float:
        return self._mono()

    async def sleep_until(self, t_s: float) -> None:
        await asyncio.sleep(max(0.0, t_s - self._mono()))

    def wall_s(self, duration_s: float) -> float:
        return duration_s


class ScaledClock:
    """``t = t0 + speed · (mono − mono0)``: vehicle time of an emulator running ``speed`` × real time."""

    def __init__(self, speed: float = 1.0, t0_s: float = 0.0,
                 mono: Callable[[], float] = time.monotonic) -> None:
        if not (math.isfinite(speed) and speed > 0):
            raise ValueError(f"speed must be positive and finite, got {speed!r}")
        self._speed = speed
        self._mono = mono
        self._mono0 = mono()
        self._t0 = t0_s

    @property
    def speed(self) -> float:
        return self._speed

    def now(self) -> float:
        return self._t0 + self._speed * (self._mono() - self._mono0)

    async def sleep_until(self, t_s: float) -> None:
        await asyncio.sleep(max(0.0, (t_s - self.now()) / self._speed))

    def wall_s(self, duration_s: float) -> float:
        return duration_s / self._speed


class VehicleClock:
    """Vehicle time from ``time_boot_ms`` samples: ``t_v ≈ t_v0 + r · (mono − mono0)``.

    Until the first sample it runs at speed 1 from 0. The offset follows the *least-delayed* sample
    (``min(t_v − r·mono)`` over recent samples) so network delay does not bias it; the rate ``r`` is
    the slope between the first and the latest sample once they are ≥ ``min_span_s`` apart.
    """

    def __init__(self, mono: Callable[[], float] = time.monotonic, min_span_s: float = 2.0,
                 window: int = 50) -> None:
        self._mono = mono
        self._min_span_s = min_span_s
        self._first: tuple[float, float] | None = None  # (mono, t_vehicle)
        self._rate = 1.0
        self._offset = -mono()  # t_v = offset + rate * (mono − m0); m0 = 0 until the first sample
        self._rate_at = 0.0
        self._recent: deque[tuple[float, float]] = deque(maxlen=window)
        self._last_now = -math.inf
        self._n_obs = 0

    @property
    def speed(self) -> float:
        return self._rate

    @property
    def synced(self) -> bool:
        return self._first is not None

    def observe(self, time_boot_ms: int, mono_s: float | None = None) -> None:
        """Feed one vehicle timestamp received at local time ``mono_s`` (default: now).

        Times are kept relative to the first sample's local time ``m0`` so that a small rate
        update moves ``now()`` by ``Δr · (m − m0)`` inside the window only, never by ``Δr · mono``.
        """
        m = self._mono() if mono_s is None else mono_s
        tv = time_boot_ms / 1000.0
        if self._first is None or tv < self._first[1]:  # first sample, or the vehicle rebooted
            self._first = (m, tv)
            self._rate = 1.0
            self._rate_at = 0.0
            self._recent.clear()
        m0, tv0 = self._first
        rel = m - m0
        rescan = False
        if rel >= self._min_span_s and tv > tv0 and rel - self._rate_at >= 1.0:
            self._rate = (tv - tv0) / rel  # slope first -> latest, updated at most once per second
            self._rate_at = rel
            rescan = True
        self._recent.append((rel, tv))
        # offset = max over recent samples of (t_v − r·(m − m0)): the least-delayed sample
        self._n_obs += 1
        cand = tv - self._rate * rel
        if rescan or self._n_obs % 25 == 0:
            self._offset = max(v - self._rate * mm for mm, v in self._recent)
        elif cand > self._offset:
            self._offset = cand

    def now(self) -> float:
        """Vehicle time, never decreasing (offset updates can move the estimate back a little)."""
        m0 = self._first[0] if self._first is not None else 0.0
        t = self._offset + self._rate * (self._mono() - m0)
        if t < self._last_now and self._last_now - t < 5.0:  # a reboot (big jump) is let through
            return self._last_now
        self._last_now = t
        return t

    async def sleep_until(self, t_s: float) -> None:
        await asyncio.sleep(max(0.0, (t_s - self.now()) / self._rate))

    def wall_s(self, duration_s: float) -> float:
        return duration_s / self._rate


@dataclass(slots=True)
class LoopStats:
    """What a :func:`rate_loop` did: ticks run, deadlines skipped, worst lateness (vehicle s)."""

    ticks: int = 0
    missed: int = 0
    max_late_s: float = 0.0


@dataclass(frozen=True, slots=True)
class Tick:
    index: int
    scheduled_s: float
    now_s: float


async def rate_loop(clock: Clock, rate_hz: float, stats: LoopStats | None = None) -> AsyncIterator[Tick]:
    """Yield ticks at ``t_k = t_0 + k / rate_hz`` of ``clock`` time (absolute deadlines, no drift)."""
    if not (math.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"rate_hz must be positive, got {rate_hz!r}")
    period = 1.0 / rate_hz
    st = stats if stats is not None else LoopStats()
    t0 = clock.now()
    k = 0
    while True:
        scheduled = t0 + k * period
        now = clock.now()
        late = now - scheduled
        st.max_late_s = max(st.max_late_s, late)
        st.ticks += 1
        yield Tick(k, scheduled, now)
        k += 1
        now = clock.now()
        # deadlines already past are skipped: k ← max(k, ⌈(now − t0)/T⌉), the phase is kept
        k_next = max(k, math.ceil((now - t0) / period - 1e-6))
        st.missed += k_next - k
        k = k_next
        await clock.sleep_until(t0 + k * period)
