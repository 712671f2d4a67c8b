"""The ground target as its own MAVLink system (id 200, MAV_TYPE_GROUND_ROVER) on the emulator's GCS link:
HEARTBEAT 1 Hz, LOCAL_POSITION_NED and GLOBAL_POSITION_INT at the runner's ``target_rate_hz``."""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink2

from sim_bridge.mavlink.snapshot import GeoCache
from sim_bridge.world.target import TargetState
from swarm_ctl.wire.udp import MavlinkEndpoint

M = mavlink2


class TargetSystem:
    """What the target system sends; the heartbeat schedule and the geodetic cache of its fixes."""

    def __init__(self, home_lat_deg: float, home_lon_deg: float, home_alt_m: float) -> None:
        self._next_hb = 0.0
        self._geo = GeoCache(home_lat_deg, home_lon_deg, home_alt_m)
        self._fixes = 0

    def send(self, ep: MavlinkEndpoint, sid: int, st: TargetState, t: float) -> None:
        """Send the target state ``st`` at simulated time ``t`` as system ``sid`` on ``ep``."""
        comp = M.MAV_COMP_ID_AUTOPILOT1
        if t >= self._next_hb:
            self._next_hb = max(self._next_hb + 1.0, t)
            ep.send(
                M.MAVLink_heartbeat_message(
                    M.MAV_TYPE_GROUND_ROVER, M.MAV_AUTOPILOT_GENERIC, 0, 0, M.MAV_STATE_ACTIVE, 3
                ),
                sid,
                comp,
            )
        p, vel = st.pos_ned_m, st.vel_ned_m_s
        tb = int(t * 1000) & 0xFFFFFFFF
        ep.send(
            M.MAVLink_local_position_ned_message(
                tb, float(p[0]), float(p[1]), float(p[2]), float(vel[0]), float(vel[1]), float(vel[2])
            ),
            sid,
            comp,
        )
        self._fixes += 1
        tg = self._geo  # linearised between exact anchors, like the vehicles' positions
        tg.update(self._fixes, p)
        hdg = int(round(math.degrees(st.heading_rad) * 100)) % 36000
        ep.send(
            M.MAVLink_global_position_int_message(
                tb,
                tg.lat_e7[0],
                tg.lon_e7[0],
                tg.alt_mm[0],
                int(round(-p[2] * 1000)),
                int(vel[0] * 100),
                int(vel[1] * 100),
                int(vel[2] * 100),
                hdg,
            ),
            sid,
            comp,
        )

    # ---- reporting ----------------------------------------------------------------------------
