"""Telemetry streams that fit a link's byte budget (a telemetry radio, a slow serial line).

A stream of message k at r_k Hz costs ``r_k · b_k`` bytes/s on the wire, with ``b_k`` its MAVLink 2
frame (10-byte header + payload + 2-byte CRC, + 13 when signed; the payload at its full length —
MAVLink 2 trims trailing zeros, so this is an upper bound). The streams the agent asks for get what
the budget leaves after a reserve for what it cannot stop (HEARTBEAT, SYS_STATUS, TIMESYNC, ACKs,
the autopilot's status text)::

    usable  = share · B − reserve
    s       = min(1, usable / Σ_k r_k · b_k)        one factor for every stream (their ratios kept)
    r'_k    = max(min_hz_k, s · r_k)

``fits`` is False when even that does not fit (``Σ max(min_hz_k, s·r_k)·b_k > usable``): the link
cannot carry what the control loop needs, and the agent says so in ``mission status``.
"""

from __future__ import annotations

from dataclasses import dataclass

from swarm_ctl.wire.sizes import frame_bytes

__all__ = ["StreamPlan", "fit_stream_rates", "frame_bytes"]

#: fraction of the budget the requested streams and the reserve may use (the rest absorbs bursts:
#: command ACKs, parameter reads, status text)
DEFAULT_SHARE = 0.8
#: bytes/s of what the agent cannot stop on a PX4 link (HEARTBEAT 1 Hz, SYS_STATUS and
#: EXTENDED_SYS_STATE, TIMESYNC, HOME_POSITION, BATTERY_STATUS, …; the emulator measured ≈ 700 B/s at
#: PX4's onboard rates after the agent's requests)
DEFAULT_RESERVE_BYTES_S = 700.0


@dataclass(frozen=True, slots=True)
class StreamPlan:
    """The rates to ask for (``rates_hz``), their bytes/s, and whether they fit the budget."""

    rates_hz: dict[str, float]
    bytes_s: float
    usable_bytes_s: float
    fits: bool


def fit_stream_rates(budget_bytes_s: float, wanted_hz: dict[str, float],
                     min_hz: dict[str, float] | None = None, *, signed: bool = False,
                     share: float = DEFAULT_SHARE,
                     reserve_bytes_s: float = DEFAULT_RESERVE_BYTES_S) -> StreamPlan:
    """Scale ``wanted_hz`` by one factor so the streams fit ``share · budget − reserve`` (module doc);
    ``min_hz`` floors each stream (the control loop's least). Rates of 0 (streams to stop) stay 0."""
    if not budget_bytes_s > 0:
        raise ValueError(f"budget must be > 0 B/s, got {budget_bytes_s!r}")
    floors = min_hz or {}
    cost = {k: frame_bytes(k, signed) for k in wanted_hz}
    usable = share * budget_bytes_s - reserve_bytes_s
    full = sum(r * cost[k] for k, r in wanted_hz.items())
    s = 1.0 if full <= 0 else min(1.0, max(0.0, usable) / full)
    rates = {k: (0.0 if r <= 0 else max(floors.get(k, 0.0), s * r)) for k, r in wanted_hz.items()}
    used = sum(r * cost[k] for k, r in rates.items())
    return StreamPlan(rates, used, usable, fits=used <= usable + 1e-9)
