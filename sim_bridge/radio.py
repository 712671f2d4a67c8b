"""A radio link's impairments, one direction at a time: loss, delay + jitter (so packets reorder),
and a bandwidth cap with a finite buffer, as a SiK telemetry radio or a mesh Wi-Fi hop behaves.

:class:`RadioChannel` decides, for each packet offered at time ``t`` (seconds, any monotonic clock),
when it arrives or that it never does. The model, per packet of ``n`` bytes::

    backlog   = max(0, busy_until − t) · rate                     bytes still queued in the radio
    dropped   if backlog + n > buffer_bytes                       (tail drop: the radio's FIFO is full)
    busy_until = max(busy_until, t) + n / rate                    air time, first come first served
    lost      with probability ``loss``                           (after using its air time)
    arrival   = busy_until + delay + U(−jitter, +jitter), ≥ busy_until

so a link sent faster than its rate first queues (latency grows up to buffer/rate), then drops:
what the sender sees on a 57600-baud radio (≈ 5.7 kB/s after framing) when it asks for more than
fits. ``rate_bytes_s = inf`` is an uncapped link; jitter larger than the packet spacing reorders.

Randomness comes from the ``np.random.Generator`` passed in, so a seeded run repeats exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from swarm_ctl.errors import ConfigError

#: bytes/s a SiK radio at 57600 baud air rate moves (8N1 framing, ECC off), as PX4 budgets it
SIK_57600_BYTES_S = 5760.0


@dataclass(frozen=True, slots=True)
class RadioProfile:
    """The impairments of one direction of a link (all zero / inf = a perfect link)."""

    loss: float = 0.0
    delay_s: float = 0.0
    jitter_s: float = 0.0
    rate_bytes_s: float = math.inf
    buffer_bytes: int = 4096

    def __post_init__(self) -> None:
        checks = {
            "loss": 0.0 <= self.loss <= 1.0,
            "delay_s": math.isfinite(self.delay_s) and self.delay_s >= 0.0,
            "jitter_s": math.isfinite(self.jitter_s) and 0.0 <= self.jitter_s,
            "rate_bytes_s": self.rate_bytes_s > 0.0 and not math.isnan(self.rate_bytes_s),
            "buffer_bytes": self.buffer_bytes >= 300,  # one MAVLink 2 frame at most 280 bytes
        }
        for name, ok in checks.items():
            if not ok:
                raise ConfigError(f"radio.{name}", f"invalid value {getattr(self, name)!r}")

    @property
    def perfect(self) -> bool:
        return self.loss == 0 and self.delay_s == 0 and self.jitter_s == 0 and math.isinf(self.rate_bytes_s)

    @classmethod
    def parse(cls, spec: str) -> RadioProfile:
        """``"loss=0.2,delay_ms=80,jitter_ms=40,rate_bps=5760,buffer=4096"`` (any subset, any order);
        ``rate_bps`` is bytes per second, ``baud=57600`` sets the SiK radio's byte rate instead."""
        kw: dict[str, float] = {}
        for part in filter(None, (p.strip() for p in spec.split(","))):
            key, eq, val = part.partition("=")
            try:
                num = float(val)
            except ValueError:
                raise ConfigError(f"radio.{key}", f"expected a number, got {val!r} in {spec!r}") from None
            if not eq:
                raise ConfigError("radio", f"expected key=value, got {part!r} in {spec!r}")
            if key == "loss":
                kw["loss"] = num
            elif key == "delay_ms":
                kw["delay_s"] = num / 1000.0
            elif key == "jitter_ms":
                kw["jitter_s"] = num / 1000.0
            elif key == "rate_bps":
                kw["rate_bytes_s"] = num
            elif key == "baud":
                kw["rate_bytes_s"] = num / 10.0  # 8N1: 10 bits on the air per byte
            elif key == "buffer":
                kw["buffer_bytes"] = int(num)
            else:
                raise ConfigError(f"radio.{key}", "unknown key (loss, delay_ms, jitter_ms, rate_bps, "
                                  "baud, buffer)")
        return cls(**kw)  # type: ignore[arg-type]


@dataclass(slots=True)
class RadioStats:
    """What a channel did with what it was offered."""

    offered: int = 0
    offered_bytes: int = 0
    delivered: int = 0
    delivered_bytes: int = 0
    lost: int = 0
    overflow: int = 0
    max_backlog_bytes: float = 0.0

    def summary(self, duration_s: float) -> str:
        """One line: what was offered and delivered (B/s over ``duration_s``), lost, dropped full, backlog."""
        d = max(duration_s, 1e-9)
        return (f"offered {self.offered} ({self.offered_bytes / d:.0f} B/s), delivered {self.delivered} "
                f"({self.delivered_bytes / d:.0f} B/s), lost {self.lost}, overflow {self.overflow}, "
                f"max backlog {self.max_backlog_bytes:.0f} B")


@dataclass(slots=True)
class RadioChannel:
    """One direction of an impaired link: :meth:`admit` returns each packet's arrival time or None."""

    profile: RadioProfile
    rng: np.random.Generator
    busy_until_s: float = -math.inf
    stats: RadioStats = field(default_factory=RadioStats)

    def backlog_bytes(self, t_s: float) -> float:
        """Bytes queued in the radio at ``t_s`` (0 on an uncapped link)."""
        rate = self.profile.rate_bytes_s
        if math.isinf(rate):
            return 0.0
        return max(0.0, self.busy_until_s - t_s) * rate

    def admit(self, t_s: float, n_bytes: int) -> float | None:
        """When a packet of ``n_bytes`` offered at ``t_s`` arrives, or None if it never does."""
        p, st = self.profile, self.stats
        st.offered += 1
        st.offered_bytes += n_bytes
        backlog = self.backlog_bytes(t_s)
        # tail drop: the radio's FIFO cannot take it
        if backlog + n_bytes > p.buffer_bytes and not math.isinf(p.rate_bytes_s):
            st.overflow += 1
            return None
        st.max_backlog_bytes = max(st.max_backlog_bytes, backlog + n_bytes)
        # air time, first come first served
        on_air_s = 0.0 if math.isinf(p.rate_bytes_s) else n_bytes / p.rate_bytes_s
        self.busy_until_s = max(self.busy_until_s, t_s) + on_air_s
        sent_s = self.busy_until_s
        if p.loss > 0.0 and self.rng.random() < p.loss:
            st.lost += 1
            return None
        # arrival = sent + delay + U(−jitter, +jitter), never before it was sent
        jitter = self.rng.uniform(-p.jitter_s, p.jitter_s) if p.jitter_s > 0.0 else 0.0
        st.delivered += 1
        st.delivered_bytes += n_bytes
        return max(sent_s, sent_s + p.delay_s + jitter)
