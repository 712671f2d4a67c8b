"""The link's tunables (:class:`LinkConfig`), shared by every part of :mod:`swarm_ctl.link`."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink


@dataclass(frozen=True, slots=True)
class LinkConfig:
    """Tunables of :class:`~swarm_ctl.link.vehicle_link.VehicleLink` (seconds of the event loop's clock
    unless stated).

    ``own_system_id`` None = the vehicle's system id (a companion computer of that vehicle).
    ``gimbal_manager_component_id`` receives GIMBAL_MANAGER_SET_PITCHYAW (PX4 runs the gimbal
    manager in the autopilot, component 1).
    """

    own_system_id: int | None = None
    own_component_id: int = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER
    autopilot_component_id: int = mavlink.MAV_COMP_ID_AUTOPILOT1
    camera_component_id: int = mavlink.MAV_COMP_ID_CAMERA
    gimbal_manager_component_id: int = mavlink.MAV_COMP_ID_AUTOPILOT1
    heartbeat_period_s: float = 1.0
    link_timeout_s: float = 3.0
    ack_timeout_s: float = 0.4
    ack_backoff: float = 2.0
    #: the longest wait for one attempt's ACK: on a lossy radio resends matter more than patience —
    #: 0.4, 0.8, 1.0, 1.0 … gives 6 sends in the 5 s deadline (at 30 % loss each way 2 % of commands
    #: lose all of them; with 4 sends 7 % did, measured with tools/radio_table.py: 2 of 3 vehicles
    #: once failed to arm)
    ack_timeout_max_s: float = 1.0
    command_retries: int = 8
    command_deadline_s: float = 5.0
    ack_settle_s: float = 0.1
    mode_confirm_s: float = 3.0
    arm_timeout_s: float = 10.0
    offboard_timeout_s: float = 10.0
    offboard_min_stream_s: float = 1.0
    offboard_min_rate_hz: float = 2.0
    retry_delay_s: float = 0.25
    #: PX4 is ready to arm ≈ 4 s after boot: a 1 s step overshot that by up to 1 s (measured on SITL)
    retry_delay_max_s: float = 0.5
    home_request_period_s: float = 1.0
    subscription_queue_size: int = 64
    #: MAVLink 2 signing key of this link (32 bytes; never shown in repr). Set = signing *required*:
    #: SETUP_SIGNING is sent to the autopilot, everything we send is signed, and every received frame
    #: must carry a valid signature with a newer timestamp (others are dropped and counted).
    signing_key: bytes | None = field(default=None, repr=False)
    signing_link_id: int = 1
    #: refuse the link (SigningError) after this many unsigned autopilot HEARTBEATs and no signed one
    signing_refuse_after: int = 3

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name.endswith("_id"):
                if v is not None and not 0 <= v <= 255:
                    raise ValueError(f"LinkConfig.{f.name} must be in 0..255, got {v!r}")
            elif isinstance(v, float) and not (math.isfinite(v) and v > 0):
                raise ValueError(f"LinkConfig.{f.name} must be finite and > 0, got {v!r}")
        if self.signing_key is not None and len(self.signing_key) != 32:
            raise ValueError("LinkConfig.signing_key must be 32 bytes")
        if self.command_retries < 0 or self.subscription_queue_size < 1:
            raise ValueError("LinkConfig.command_retries must be >= 0 and subscription_queue_size >= 1")
        if not self.ack_timeout_max_s >= self.ack_timeout_s:
            raise ValueError("LinkConfig.ack_timeout_max_s must be >= ack_timeout_s")
        if self.ack_backoff < 1.0:
            raise ValueError(f"LinkConfig.ack_backoff must be >= 1, got {self.ack_backoff!r}")
