"""What the filter reports: the estimate snapshot it shares (:class:`TargetEstimate`) and the outcome
of an update (:class:`UpdateResult`, with a :class:`Rejection` and its reason tag per unused detection)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: Rejection reasons (machine-readable tags in :class:`Rejection`).
REASON_NONFINITE = "nonfinite"
REASON_STALE = "stale"
REASON_FUTURE = "future"
REASON_OUTSIDE_IMAGE = "outside_image"
REASON_BEHIND_CAMERA = "behind_camera"
REASON_DEPTH_UNCERTAIN = "depth_uncertain"
REASON_GATED = "gated"
REASON_NOT_INITIALISED = "not_initialised"


@dataclass(frozen=True, slots=True)
class Rejection:
    """Observation ``index`` (position in the sequence given to :meth:`TargetUKF.update`) was not used."""

    index: int
    reason: str
    detail: str = ""


@dataclass(frozen=True, slots=True)
class UpdateResult:
    """Outcome of :meth:`TargetUKF.update`.

    ``accepted``: indices used; ``rejected``: the others, with reasons; ``mahalanobis2``: the gate
    statistic d² per index where it was computed (accepted and gated observations);
    ``initialised_now``: the filter was initialised from these observations (they were consumed
    by the initialisation, not applied as a measurement update); ``ground_prior``: the ground
    pseudo-measurement was applied; ``rewound_s``: how far the filter went back to apply a late
    detection at its own time, re-applying ``reapplied`` later events (0: none was late).
    """

    t_s: float
    accepted: tuple[int, ...] = ()
    rejected: tuple[Rejection, ...] = ()
    mahalanobis2: dict[int, float] = field(default_factory=dict)
    initialised_now: bool = False
    ground_prior: bool = False
    rewound_s: float = 0.0
    reapplied: int = 0

    @property
    def reasons(self) -> dict[int, str]:
        """``{index: reason}`` of the rejected observations."""
        return {r.index: r.reason for r in self.rejected}


@dataclass(frozen=True, slots=True, eq=False)
class TargetEstimate:
    """Snapshot of the estimate at ``t_s``: ``mean`` (6,) = [p_ned_m, v_ned_m_s] or (9,) with the
    acceleration, ``cov`` (n, n)."""

    t_s: float
    mean: np.ndarray
    cov: np.ndarray

    @property
    def pos_ned_m(self) -> np.ndarray:
        return self.mean[:3]

    @property
    def vel_ned_m_s(self) -> np.ndarray:
        return self.mean[3:6]
