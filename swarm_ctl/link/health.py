"""What a link carries, measured: bytes/s each way, the rate of the streams the agent needs, and
whether the link can carry them — for ``mission status`` and for the agent's own checks.

A telemetry radio (a SiK radio at 57600 baud moves ≈ 5.7 kB/s) cannot carry PX4's default stream
set: PX4 then scales every stream down together (measured on PX4 SITL at ``-b 57600 -r 5760``:
LOCAL_POSITION_NED 6.5 Hz, ATTITUDE 22 Hz, where the agent asks for 30 Hz each). The agent asks
for what it needs and stops the rest; :class:`LinkHealth` says whether that was enough:

    rate_k(t) = arrivals of stream k in the last ``window_s`` / window_s
    starved   = { k : rate_k < min_fraction · wanted_k }     (once the window has filled)

Bytes/s come from the endpoint's counters, differenced between two readings.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

#: the streams the control loop cannot do without
NEEDED_STREAMS = ("LOCAL_POSITION_NED", "ATTITUDE")


@dataclass(slots=True)
class CounterRate:
    """The rate of a growing counter (bytes): ``(count − count₀) / (t − t₀)`` since the baseline
    reading, updated only for readings at least ``min_dt_s`` after it (closer ones return the last
    rate and keep the baseline, so a reader polling fast still sees the traffic)."""

    min_dt_s: float = 0.2
    rate: float = 0.0
    _last: tuple[float, int] | None = None

    def start(self, t_s: float, count: int) -> None:
        """The baseline, unless one is set already."""
        if self._last is None:
            self._last = (t_s, count)

    def read(self, t_s: float, count: int) -> float:
        if self._last is None:
            self._last = (t_s, count)
        elif t_s - self._last[0] >= self.min_dt_s:
            self.rate = (count - self._last[1]) / (t_s - self._last[0])
            self._last = (t_s, count)
        return self.rate


@dataclass(slots=True)
class LinkHealth:
    """Arrival times of the needed streams (a window each) and byte-counter readings."""

    window_s: float = 2.0
    min_fraction: float = 0.5
    wanted_hz: dict[str, float] = field(default_factory=dict)
    _arrivals: dict[str, deque] = field(default_factory=dict)
    _t_first: float | None = None
    _in_rate: CounterRate = field(default_factory=CounterRate)
    _out_rate: CounterRate = field(default_factory=CounterRate)

    def want(self, message: str, rate_hz: float) -> None:
        """The agent asked for ``message`` at ``rate_hz`` (0 = stopped: no longer watched)."""
        if rate_hz > 0:
            self.wanted_hz[message] = rate_hz
            self._arrivals.setdefault(message, deque())
        else:
            self.wanted_hz.pop(message, None)

    def on_message(self, mtype: str, now_s: float) -> None:
        if self._t_first is None:
            self._t_first = now_s
        q = self._arrivals.get(mtype)
        if q is not None:
            q.append(now_s)
            while q and q[0] < now_s - self.window_s:
                q.popleft()

    def rate_hz(self, mtype: str, now_s: float) -> float:
        q = self._arrivals.get(mtype)
        if not q:
            return 0.0
        while q and q[0] < now_s - self.window_s:
            q.popleft()
        return len(q) / self.window_s

    def starved(self, now_s: float) -> dict[str, tuple[float, float]]:
        """``{stream: (measured Hz, wanted Hz)}`` for the streams arriving below their share."""
        if self._t_first is None or now_s - self._t_first < self.window_s:
            return {}
        out = {}
        for k, want in self.wanted_hz.items():
            got = self.rate_hz(k, now_s)
            if got < self.min_fraction * want:
                out[k] = (round(got, 1), want)
        return out

    def bytes_per_s(self, now_s: float, bytes_in: int, bytes_out: int) -> tuple[float, float]:
        """(in, out) bytes/s since the previous reading (the first: since the first message arrived)."""
        if self._t_first is not None:
            self._in_rate.start(self._t_first, 0)
            self._out_rate.start(self._t_first, 0)
        return self._in_rate.read(now_s, bytes_in), self._out_rate.read(now_s, bytes_out)

    def summary(self, now_s: float, bytes_in: int, bytes_out: int) -> dict:
        b_in, b_out = self.bytes_per_s(now_s, bytes_in, bytes_out)
        return {"bytes_in_s": round(b_in), "bytes_out_s": round(b_out),
                "streams_hz": {k: round(self.rate_hz(k, now_s), 1) for k in self.wanted_hz},
                "starved": self.starved(now_s)}
