"""Messages the camera bridge sends as its own systems: the target's telemetry, the camera's and the
gimbal device's HEARTBEAT."""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink

from sim_bridge.scenario import Scenario
from sim_bridge.world.target import TargetState
from swarm_ctl.geometry.frames import ned_to_global_position_int


def target_messages(
    state: TargetState, scenario: Scenario, time_boot_ms: int, heartbeat: bool
) -> list[mavlink.MAVLink_message]:
    """The target's own telemetry: [HEARTBEAT], LOCAL_POSITION_NED, GLOBAL_POSITION_INT (NED about home).

    Send them as (``scenario.target.system_id``, component 1).  GLOBAL_POSITION_INT ``hdg`` is the
    heading in cdeg (0..35999), ``relative_alt`` mm above home.
    """
    h = scenario.home
    home_e7 = (int(round(h.lat_deg * 1e7)), int(round(h.lon_deg * 1e7)), int(round(h.alt_m * 1000)))
    p, v = state.pos_ned_m, state.vel_ned_m_s
    lat, lon, alt_mm = ned_to_global_position_int(p, *home_e7)
    hdg = int(round(math.degrees(state.heading_rad) * 100)) % 36000
    out: list[mavlink.MAVLink_message] = []
    if heartbeat:
        out.append(
            mavlink.MAVLink_heartbeat_message(
                mavlink.MAV_TYPE_GROUND_ROVER,
                mavlink.MAV_AUTOPILOT_GENERIC,
                0,
                0,
                mavlink.MAV_STATE_ACTIVE,
                3,
            )
        )
    out.append(
        mavlink.MAVLink_local_position_ned_message(
            time_boot_ms, float(p[0]), float(p[1]), float(p[2]), float(v[0]), float(v[1]), float(v[2])
        )
    )
    out.append(
        mavlink.MAVLink_global_position_int_message(
            time_boot_ms,
            lat,
            lon,
            alt_mm,
            int(round(-p[2] * 1000)),
            int(round(v[0] * 100)),
            int(round(v[1] * 100)),
            int(round(v[2] * 100)),
            hdg,
        )
    )
    return out



def camera_heartbeat() -> mavlink.MAVLink_heartbeat_message:
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_CAMERA, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE, 3)


def gimbal_heartbeat() -> mavlink.MAVLink_heartbeat_message:
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_GIMBAL, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE, 3)

