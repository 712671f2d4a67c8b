"""The swarm bus: agents share position, velocity, target estimate and status with their neighbours.

Standard MAVLink 2 messages over UDP multicast (loopback by default) or broadcast, optionally
MAVLink 2-signed with the mission key; each vehicle's own geodetic origin makes positions shared
across local frames. Modules (one concern each):

* :mod:`.table`     the neighbour table (pure): peer states in our NED frame, staleness, range γ
* :mod:`.codec`     own state ↔ GLOBAL_POSITION_INT / FOLLOW_TARGET / CAMERA_TRACKING_GEO_STATUS /
                    HEARTBEAT ↔ the table (pure; the wire format is documented there)
* :mod:`.hub`       the process's bus socket: parsing, signature and replay checks, rejection counters
* :mod:`.endpoint`  one agent's endpoint: publication, own echoes, duplicate system ids

The geodetic conversion is :class:`swarm_ctl.geometry.frames.LocalGeodetic`. The agent uses the
public API below.
"""

from swarm_ctl.bus.codec import OwnState
from swarm_ctl.bus.endpoint import SwarmBus
from swarm_ctl.bus.hub import BusHub
from swarm_ctl.bus.table import PeerState, RayShare, TargetShare

__all__ = ["BusHub", "OwnState", "PeerState", "RayShare", "SwarmBus", "TargetShare"]
