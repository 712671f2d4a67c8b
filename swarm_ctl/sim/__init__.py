"""The pure closed-loop simulation of N camera UAVs tracking a moving ground target (no MAVLink).

* :mod:`swarm_ctl.sim.closed_loop`: :func:`simulate` (camera, estimator, the control law and a
  vehicle model per step), the paper case (:func:`run_paper_case`, :func:`paper_core_config`) and
  its :func:`summary`;
* :mod:`swarm_ctl.sim.formation`: formation trials beyond the paper (:func:`random_start_scenario`,
  :func:`formation_metrics`).

``import swarm_ctl.sim`` loads no asyncio, no MAVLink and no ``sim_bridge`` module.
"""

from swarm_ctl.sim.closed_loop import (
    EA_THRESHOLD,
    PAPER_SWARM,
    SPEED_TOLERANCE,
    Scenario,
    SimResult,
    Summary,
    TargetMotionLike,
    VehicleModelLike,
    format_summary,
    paper_core_config,
    paper_target_velocity,
    run_paper_case,
    simulate,
    summary,
)
from swarm_ctl.sim.formation import (
    CENTRED_ERROR,
    COVERAGE_FRACTION,
    FormationMetrics,
    formation_metrics,
    random_start_scenario,
)

__all__ = [
    "CENTRED_ERROR",
    "COVERAGE_FRACTION",
    "EA_THRESHOLD",
    "PAPER_SWARM",
    "SPEED_TOLERANCE",
    "FormationMetrics",
    "Scenario",
    "SimResult",
    "Summary",
    "TargetMotionLike",
    "VehicleModelLike",
    "format_summary",
    "formation_metrics",
    "paper_core_config",
    "paper_target_velocity",
    "random_start_scenario",
    "run_paper_case",
    "simulate",
    "summary",
]
