"""Counters and control-loop timing of one agent (what ``mission status`` reports)."""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from swarm_ctl.agent.clock import LoopStats

#: Window (wall s) of the ``recent`` control-loop timing in ``mission status``.
RECENT_WINDOW_S = 10.0


@dataclass(slots=True)
class AgentStats:
    setpoints: int = 0
    detections: int = 0
    detection_triggered_ticks: int = 0
    fused: int = 0
    neighbour_rays: int = 0  # neighbours' detection rays used (bus.share_detections)
    late_updates: int = 0  # filter updates applied at their detections' (earlier) time by re-filtering
    rewound_s_max: float = 0.0  # the furthest the filter went back for one (s)
    compute_s_total: float = 0.0
    latency_s: list[float] | None = None  # detection receipt → setpoint sent (wall s), if recording


class LoopTiming:
    """Lateness of scheduled ticks, skipped deadlines and detection → triggered-tick delays, since the
    start and over a recent wall-clock window."""

    def __init__(self) -> None:
        self.loop = LoopStats()
        self._late: deque[float] = deque(maxlen=2000)  # wall s a scheduled tick ran after its deadline
        # (monotonic s, kind, value): "late" = a scheduled tick's lateness (wall s), "trig" = detection
        # receipt → triggered tick start (wall s), "missed" = deadlines skipped
        self._recent: deque[tuple[float, str, float]] = deque(maxlen=4000)

    def scheduled(self, mono_s: float, late_wall_s: float) -> None:
        self._late.append(late_wall_s)
        self._recent.append((mono_s, "late", late_wall_s))

    def triggered(self, mono_s: float, delay_wall_s: float) -> None:
        self._recent.append((mono_s, "trig", delay_wall_s))

    def missed(self, mono_s: float, n: int) -> None:
        self.loop.missed += n
        self._recent.append((mono_s, "missed", float(n)))

    def summary(self, stats: AgentStats, recent_s: float = RECENT_WINDOW_S) -> dict[str, Any]:
        """Ticks, skipped deadlines, lateness of scheduled ticks (wall ms) since the start, and the same
        over the last ``recent_s`` wall seconds (``recent``: steady state, without the start-up), with
        the delay from a detection's receipt to the tick it triggered."""
        late = np.array(self._late) * 1e3 if self._late else np.zeros(1)
        since = time.monotonic() - recent_s
        rec = [(k, v) for t, k, v in self._recent if t >= since]
        r_late = [1e3 * v for k, v in rec if k == "late"]
        r_trig = [1e3 * v for k, v in rec if k == "trig"]

        def pct(xs: list[float], q: float) -> float | None:
            return round(float(np.percentile(xs, q)), 3) if xs else None

        return {"ticks": self.loop.ticks, "missed": self.loop.missed,
                "detection_triggered": stats.detection_triggered_ticks,
                "late_ms_p50": round(float(np.percentile(late, 50)), 3),
                "late_ms_p99": round(float(np.percentile(late, 99)), 3),
                "late_ms_max": round(float(late.max()), 3),
                "compute_ms_mean": round(1e3 * stats.compute_s_total / max(self.loop.ticks, 1), 3),
                "recent": {"window_s": recent_s, "ticks": sum(1 for k, _ in rec if k != "missed"),
                           "scheduled": len(r_late), "triggered": len(r_trig),
                           "missed": int(sum(v for k, v in rec if k == "missed")),
                           "late_ms_p50": pct(r_late, 50), "late_ms_p99": pct(r_late, 99),
                           "late_ms_max": round(max(r_late), 3) if r_late else None,
                           "trigger_delay_ms_p50": pct(r_trig, 50), "trigger_delay_ms_p99": pct(r_trig, 99),
                           "trigger_delay_ms_max": round(max(r_trig), 3) if r_trig else None}}
