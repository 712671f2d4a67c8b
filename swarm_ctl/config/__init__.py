"""Typed, validated configuration: one schema, defaults = the paper's Table 1.

Units are in the key names (``_m``, ``_m_s``, ``_deg``, ``_hz``); degrees appear only here and in
display — :meth:`ControlConfig` users convert with the ``*_rad`` properties.  Errors raised by
:func:`load_yaml` / :func:`validate` are :class:`~swarm_ctl.errors.ConfigError` naming the dotted field.

Sections (edit with small targeted changes; every section is frozen and forbids unknown keys):

* ``camera``     pinhole intrinsics (Table 1)
* ``control``    IBVS gain λ, desired range d_q, Δt, task mode, secondary tasks
* ``swarm``      predator–prey gain k, spacing d_U, neighbour range γ, minimum separation
* ``limits``     speed / rate limits applied by saturation
* ``estimator``  UKF noise and gating parameters

and a mission's (the agent's) on top: vehicles, failsafe, geofence, bus, detection, deadlines.

Modules:

* :mod:`.base`     :class:`~swarm_ctl.config.base.Section`, the base of every section
* :mod:`.core`     the pure core's sections and :class:`CoreConfig`
* :mod:`.mission`  the mission's sections, :data:`MISSION_SECTION_DEFAULTS` and :class:`MissionConfig`
* :mod:`.load`     :func:`validate` and :func:`load_yaml`

The public schema is importable from the package (``from swarm_ctl.config import MissionConfig``).
"""

from swarm_ctl.config.core import (
    CameraConfig,
    ControlConfig,
    CoreConfig,
    EstimatorConfig,
    LimitsConfig,
    SwarmConfig,
)
from swarm_ctl.config.load import load_yaml, validate
from swarm_ctl.config.mission import (
    ENDPOINT_SCHEMES,
    MISSION_SECTION_DEFAULTS,
    BusSigningConfig,
    DeadlinesConfig,
    DetectionConfig,
    FailsafeAction,
    FailsafeConfig,
    GeofenceConfig,
    MissionConfig,
    SwarmBusConfig,
    VehicleEndpointConfig,
    sitl_vehicles,
)

__all__ = [
    "ENDPOINT_SCHEMES", "MISSION_SECTION_DEFAULTS", "BusSigningConfig", "CameraConfig", "ControlConfig",
    "CoreConfig", "DeadlinesConfig", "DetectionConfig", "EstimatorConfig", "FailsafeAction",
    "FailsafeConfig", "GeofenceConfig", "LimitsConfig", "MissionConfig", "SwarmBusConfig", "SwarmConfig",
    "VehicleEndpointConfig", "load_yaml", "sitl_vehicles", "validate",
]
