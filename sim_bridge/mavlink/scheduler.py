"""Per-link stream scheduler in simulated time: which messages are due at ``t``, and MESSAGE_INTERVAL.

A link with a data rate (PX4's ``mavlink start -r B/s``, e.g. ``-b 57600 -r 5760`` for a telemetry
radio) scales its streams down to fit, as PX4 does (mavlink_main.cpp ``update_rate_mult``): with
``b_k`` the frame bytes of stream k and ``T_k`` its requested interval,

    const    = Σ_{k fixed} b_k / T_k                      (HEARTBEAT is never scaled)
    mult     = clamp((R − const) / Σ_{k scaled} b_k / T_k, 0.05, 1)
    T'_k     = T_k / mult

so streams never exceed the rate (no flow control: never scaled up) and something always goes out.
MESSAGE_INTERVAL still reports the requested interval.

The scheduler counts every emission as on time (sent before its next slot was due, i.e. within
``max(interval, tick)`` of its due time), late, or skipped (a whole slot missed);
``tools/bench_sim.py`` reports the fraction.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass

from sim_bridge.mavlink.msgids import HEARTBEAT
from sim_bridge.mavlink.rates import FIXED_STREAMS
from swarm_ctl.wire.sizes import frame_bytes

#: PX4's floor of the rate multiplier: something always goes out
MIN_RATE_MULT = 0.05
#: frame bytes assumed for a message outside the common dialect (PX4's development messages)
_UNKNOWN_FRAME_B = 44


def _stream_bytes(msgid: int) -> int:
    try:
        return frame_bytes(msgid)
    except ValueError:
        return _UNKNOWN_FRAME_B


class _Stream:
    __slots__ = ("default_s", "interval_s", "next_due")

    def __init__(self, interval_s: float, next_due: float) -> None:
        self.default_s = interval_s
        self.interval_s = interval_s
        self.next_due = next_due


@dataclass(slots=True)
class StreamStats:
    on_time: int = 0
    late: int = 0
    skipped: int = 0

    @property
    def fraction_on_time(self) -> float:
        total = self.on_time + self.late + self.skipped
        return self.on_time / total if total else 1.0


class StreamScheduler:
    """Which messages of one link are due at simulated time ``t`` (interval 0 = off)."""

    def __init__(
        self,
        rates_hz: dict[int, float],
        *,
        boot_t: float = 0.0,
        data_start_s: float = 0.5,
        heartbeat_start_s: float = 1.3,
        tick_s: float = 0.01,
        phase_frac: float = 0.0,
        data_rate_bytes_s: float | None = None,
    ) -> None:
        self.tick_s = tick_s
        if data_rate_bytes_s is not None and not data_rate_bytes_s > 0:
            raise ValueError(f"data rate must be > 0 B/s, got {data_rate_bytes_s!r}")
        self.data_rate_bytes_s = data_rate_bytes_s
        #: the factor every scaled stream's rate is multiplied by (1 without a data rate)
        self.rate_mult = 1.0
        self.stats = StreamStats()
        self._streams: dict[int, _Stream] = {}
        for msgid, hz in rates_hz.items():
            iv = 1.0 / hz if hz > 0 else 0.0
            # phase_frac spreads N vehicles' streams over the interval (instances never boot in lockstep)
            start = boot_t + (heartbeat_start_s if msgid == HEARTBEAT else data_start_s) + phase_frac * iv
            self._streams[msgid] = _Stream(iv, start)
        self._heap: list[tuple[float, int]] = []  # (due time, group index)
        self._groups: list[tuple[float, list[int]]] = []  # (interval, message ids)
        self._rebuild()

    def interval_us(self, msgid: int) -> int:
        """MESSAGE_INTERVAL semantics: −1 off / not streamed, else µs."""
        s = self._streams.get(msgid)
        if s is None:
            return 0  # PX4 (measured): 0 for a message it does not stream at all
        return -1 if s.interval_s <= 0 else int(round(s.interval_s * 1e6))

    def set_interval(self, msgid: int, interval_us: float, now: float) -> bool:
        """SET_MESSAGE_INTERVAL: −1 off, 0 default, > 0 µs. False if this link cannot stream it."""
        s = self._streams.get(msgid)
        if s is None or msgid in FIXED_STREAMS or not math.isfinite(interval_us):
            return False
        self._sync()
        if interval_us < 0:
            s.interval_s = 0.0
        elif interval_us == 0:
            s.interval_s = s.default_s
        else:
            s.interval_s = max(interval_us * 1e-6, 1e-3)
        s.next_due = max(now, s.next_due if s.interval_s > 0 else now)
        if s.interval_s > 0:
            s.next_due = min(s.next_due, now + s.interval_s)
        self._rebuild()
        return True

    def _update_rate_mult(self) -> None:
        """``mult`` of the module docstring, from the requested intervals."""
        if self.data_rate_bytes_s is None:
            self.rate_mult = 1.0
            return
        fixed = scaled = 0.0
        for msgid, s in self._streams.items():
            if s.interval_s > 0:
                bps = _stream_bytes(msgid) / s.interval_s
                if msgid in FIXED_STREAMS:
                    fixed += bps
                else:
                    scaled += bps
        mult = 1.0 if scaled <= 0 else (self.data_rate_bytes_s - fixed) / scaled
        self.rate_mult = min(1.0, max(MIN_RATE_MULT, mult))

    def effective_interval_s(self, msgid: int) -> float:
        """The interval a stream is sent at after the data-rate scaling (0 = off)."""
        s = self._streams[msgid]
        if s.interval_s <= 0 or msgid in FIXED_STREAMS:
            return s.interval_s
        return s.interval_s / self.rate_mult

    def _rebuild(self) -> None:
        """One heap entry per group of streams that share interval and due time (most of a link's
        streams: PX4's rates are few), so a tick costs one heap operation per group, not per message."""
        self._update_rate_mult()
        groups: dict[tuple[float, float], list[int]] = {}
        for msgid, s in self._streams.items():
            if s.interval_s > 0:
                groups.setdefault((s.next_due, self.effective_interval_s(msgid)), []).append(msgid)
        self._groups = [(iv, sorted(ids)) for (_, iv), ids in groups.items()]
        self._heap = [(nd, k) for k, (nd, _) in enumerate(groups)]
        heapq.heapify(self._heap)

    def _sync(self) -> None:
        """Write the groups' due times back to their streams (before an interval changes)."""
        for nd, k in self._heap:
            for msgid in self._groups[k][1]:
                self._streams[msgid].next_due = nd

    def due(self, t: float) -> list[int]:
        """Message ids due at ``t``; advances each stream's next due time (drift-free, a heap)."""
        h = self._heap
        if not h or h[0][0] > t:
            return []
        out: list[int] = []
        stats = self.stats
        groups = self._groups
        tick = self.tick_s
        while h and h[0][0] <= t:
            nd, k = h[0]
            iv, ids = groups[k]
            if t - nd <= (iv if iv > tick else tick):  # sent before its next slot was due
                stats.on_time += len(ids)
            else:
                stats.late += len(ids)
            out += ids
            nd += iv
            if nd <= t:
                missed = int((t - nd) // iv) + 1
                stats.skipped += missed * len(ids)
                nd += missed * iv
            heapq.heapreplace(h, (nd, k))
        return out
