"""The filter's recent past, so that a late detection is applied at the time it was taken.

Detections reach the filter late: a video stream delivers a frame 0.1–0.4 s after capture, and a
neighbour's ray comes over the swarm bus a control period or more after its camera saw the target
(a radio adds its own queue).  Meanwhile the filter has predicted on, and has often applied newer
detections.  Applied at the estimate's time, a detection of a target moving at ``v`` that is ``τ``
old is a measurement displaced by ``v·τ`` (2.4 m for 0.3 s at 8 m/s), and the filter turns that into
a lagging position and a wrong velocity.

Re-filtering handles such out-of-sequence measurements exactly: the filter records, for the last
``window_s``, every event that changed its estimate — a group of detections, the ground prior on
its own, a neighbour's fused estimate — with its time and the state it left.  A detection older
than the estimate rolls the filter back to the state after the last event before it
(:meth:`History.rewind`), and that detection and every later event are applied again in time order.
Predictions need no record: they are re-done from the restored state.  Older than the recorded past
(``base``), a detection is applied at the estimate's time, as without a history.

Cost: one stacked update per re-applied event (≈ 0.1–0.3 ms); ``max_events`` bounds it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from swarm_ctl.estimation.observation import CameraObservation
from swarm_ctl.estimation.results import TargetEstimate

__all__ = ["Event", "History", "Snapshot"]

#: Events whose times differ by less than this are taken as simultaneous (the filter's grouping).
SAME_TIME_S = 1e-6


@dataclass(slots=True, eq=False)  # not frozen: created with every event, and frozen init is slow
class Snapshot:
    """The filter's state at ``t_s``: its mean and covariance, and with the IMM each model's."""

    t_s: float
    x: np.ndarray
    P: np.ndarray
    imm_x: np.ndarray | None = None
    imm_P: np.ndarray | None = None
    imm_mu: np.ndarray | None = None


@dataclass(slots=True, eq=False)
class Event:
    """What the filter applied at ``t_s`` — ``observations`` as one group (``()`` with no ``fused``:
    the ground prior alone) or a neighbour's estimate ``fused`` — and the state it left (``after``)."""

    t_s: float
    observations: tuple[CameraObservation, ...]
    fused: TargetEstimate | None
    after: Snapshot


class History:
    """The events of the last ``window_s`` (at most ``max_events``), oldest first, and ``base``: the
    state before the oldest of them (None = nothing to roll back to)."""

    def __init__(self, window_s: float, max_events: int = 128) -> None:
        if not window_s >= 0.0 or max_events < 1:
            raise ValueError(f"window_s must be >= 0 and max_events >= 1, got {window_s!r}, {max_events!r}")
        self.window_s = float(window_s)
        self.max_events = int(max_events)
        self.base: Snapshot | None = None
        self.events: list[Event] = []

    def reset(self, state: Snapshot) -> None:
        """Forget the past: the filter starts afresh from ``state`` (initialised or overwritten)."""
        self.base = state
        self.events = []

    def record(self, event: Event) -> None:
        """Append an event (not older than the last one), then drop those older than ``window_s``
        before it (and beyond ``max_events``); the newest dropped event's state becomes ``base``."""
        if self.events and event.t_s < self.events[-1].t_s - SAME_TIME_S:
            raise ValueError(f"event at {event.t_s} s recorded after one at {self.events[-1].t_s} s")
        self.events.append(event)
        horizon = event.t_s - self.window_s
        n_old = 0
        while n_old < len(self.events) - 1 and self.events[n_old].t_s < horizon:
            n_old += 1
        n_old = max(n_old, len(self.events) - self.max_events)
        if n_old:
            self.base = self.events[n_old - 1].after
            del self.events[:n_old]

    def rewind(self, t_s: float) -> tuple[Snapshot, Sequence[Event]] | None:
        """For something that happened at ``t_s``: the state after the last event before it and the
        events from ``t_s`` on (removed: re-applying them records them again); None when ``t_s`` is
        before ``base``.

        ``t_s`` after every event gives the last event's state and no events: the filter is only
        rolled back over its predictions."""
        k = len(self.events)
        while k > 0 and self.events[k - 1].t_s >= t_s - SAME_TIME_S:
            k -= 1
        if k > 0:
            state = self.events[k - 1].after
        elif self.base is not None and self.base.t_s < t_s + SAME_TIME_S:
            state = self.base
        else:
            return None
        later = self.events[k:]
        del self.events[k:]
        return state, later
