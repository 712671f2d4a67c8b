"""A neighbour's clock read in ours: when what it sent was taken (pure, explicit times).

Each agent stamps what it publishes with its own vehicle time (``time_boot_ms`` of its
GLOBAL_POSITION_INT and FOLLOW_TARGET). That clock has its own origin (the neighbour's autopilot
booted at another moment), and the bus delays every message by a latency ``d ≥ 0``: a few
milliseconds on a LAN, tens to hundreds on a radio, whose queue adds up to ≈ 0.7 s. Each message
gives::

    received − sent = offset + d

The smallest value over a window is ``offset + d_min``. A time ``τ`` on the neighbour's clock is
then ours at ``τ + offset + d_min``: late by the link's smallest latency only. A time stamp of
receipt is late by the whole latency, queue included. The window's minimum is a monotonic deque
(O(1) per sample). It forgets samples older than ``window_s``. A value above the minimum by more
than ``reset_s`` means the neighbour's clock went back (it restarted, its time near zero again), so
the clock starts afresh. A ``τ`` read in ours never lies after the newest receipt.

The clocks are taken to run at one rate. Vehicle clocks do, to parts per million. A sender on
another rate drifts against the window's minimum: one that runs slower than ours reads up to
``window_s`` × the rate difference too old. An emulator at twice real time against a sender on the
wall clock is such a case; its messages then look stale.
"""

from __future__ import annotations

from collections import deque

__all__ = ["PeerClock"]


class PeerClock:
    """``offset + d_min`` of one neighbour (module doc) from ``(sent_s, received_s)`` pairs."""

    def __init__(self, window_s: float = 10.0, reset_s: float = 2.0) -> None:
        if not (window_s > 0 and reset_s > 0):
            raise ValueError(f"window_s and reset_s must be > 0, got {window_s!r}, {reset_s!r}")
        self.window_s = float(window_s)
        self.reset_s = float(reset_s)
        self._mins: deque[tuple[float, float]] = deque()  # (received_s, received − sent), increasing
        self._last_received_s = float("-inf")
        self.resets = 0

    @property
    def offset_s(self) -> float | None:
        """``offset + d_min`` (s; None before the first sample)."""
        return self._mins[0][1] if self._mins else None

    def observe(self, sent_s: float, received_s: float) -> None:
        """One message sent at ``sent_s`` (its clock) and received at ``received_s`` (ours)."""
        d = received_s - sent_s
        if self._mins and d > self._mins[0][1] + self.reset_s:
            self._mins.clear()
            self.resets += 1
        while self._mins and self._mins[-1][1] >= d:
            self._mins.pop()
        self._mins.append((received_s, d))
        while self._mins[0][0] < received_s - self.window_s:
            self._mins.popleft()
        self._last_received_s = max(self._last_received_s, received_s)

    def to_local(self, sent_s: float) -> float | None:
        """``sent_s`` (its clock) in ours, at most the newest receipt (None before the first sample)."""
        off = self.offset_s
        return None if off is None else min(sent_s + off, self._last_received_s)
