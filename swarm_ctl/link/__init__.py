"""The agent's link to its vehicle over MAVLink 2 (endpoints live in :mod:`swarm_ctl.wire`).

Public API: :func:`open_vehicle_link` (the backend factory), :class:`VehicleLink`,
:class:`VehicleState` and :class:`LinkConfig`. Modules (docs/LINK.md):

* :mod:`.vehicle_link` — :class:`VehicleLink`, the link as one object composed of the parts below;
* :mod:`.core` — connection, our HEARTBEAT, sending, receive dispatch, readiness, duplicate ids;
* :mod:`.command` — COMMAND_LONG ↔ COMMAND_ACK matching, retries, backoff, double-ACK settle;
* :mod:`.action` — arm/disarm, takeoff, land, RTL, hold, mode changes confirmed by HEARTBEAT;
* :mod:`.offboard` — the velocity setpoint stream, NaN refusal, the checked OFFBOARD switch;
* :mod:`.gimbal` — gimbal manager setpoints;
* :mod:`.telemetry` — the :class:`VehicleState` mirror, ``wait_for``, message interval requests;
* :mod:`.subscriptions` — message subscriptions and callbacks;
* :mod:`.signing` — required MAVLink signing on the link (provisioning, check, refusal);
* :mod:`.config` — :class:`LinkConfig`;
* :mod:`.codec` — pure MAVLink message builders and decoders;
* :mod:`.mavsdk_backend` — the same link over MAVSDK (``--link mavsdk``; the only module that
  imports ``mavsdk``, and only once that backend is chosen).
"""

from __future__ import annotations

from swarm_ctl.link.config import LinkConfig
from swarm_ctl.link.telemetry import VehicleState
from swarm_ctl.link.vehicle_link import VehicleLink

__all__ = ["LinkConfig", "VehicleLink", "VehicleState", "open_vehicle_link"]


def open_vehicle_link(url: str, target_system: int, *, backend: str = "pymavlink", **kwargs) -> VehicleLink:
    """A not-yet-started link of the chosen ``backend`` (``"pymavlink"`` default, or ``"mavsdk"``)."""
    if backend == "pymavlink":
        return VehicleLink(url, target_system, **kwargs)
    if backend == "mavsdk":
        from swarm_ctl.link.mavsdk_backend import MavsdkVehicleLink  # MAVSDK only when chosen

        return MavsdkVehicleLink(url, target_system, **kwargs)
    raise ValueError(f"link backend must be 'pymavlink' or 'mavsdk', got {backend!r}")
