"""The agent's status snapshot: what ``swarm-ctl mission status`` shows of one vehicle (JSON-ready)."""

from __future__ import annotations

from typing import Any

import numpy as np

from swarm_ctl.errors import LinkError


def _r(a, nd: int = 2) -> list[float]:
    return [round(float(x), nd) for x in np.asarray(a, float)]


def wire_summary(link, streams) -> dict[str, Any] | None:
    """The link's bytes/s, needed streams' rates (and which the link cannot carry), connection;
    ``None`` before the link starts or for a backend without the counters."""
    try:
        out = link.health_summary()
    except (LinkError, AttributeError):
        return None
    budget = streams.summary()
    if budget is not None and out is not None:
        out["budget"] = budget
    return out


def agent_status(agent) -> dict[str, Any]:
    """A JSON-ready snapshot of a :class:`~swarm_ctl.agent.agent.VehicleAgent`: lifecycle phase and
    control mode, the link and the vehicle's state, the target estimate, failsafe events, counters,
    loop timing, the wire and the ground."""
    st = agent.link.state
    link = "ok" if agent.link_ok() else ("never" if st.heartbeat_s is None else "lost")
    est = None
    perception = agent.perception
    if perception.have_estimate:
        ukf = perception.ukf
        est = {"pos_ned_m": _r(ukf.pos_ned_m), "vel_ned_m_s": _r(ukf.vel_ned_m_s),
               "cov_trace": round(float(ukf.trace_P), 3), "frozen": perception.frozen,
               "confirmed_pos_ned_m": None if perception.confirmed_pos_ned_m is None
               else _r(perception.confirmed_pos_ned_m),
               "late_updates": agent.stats.late_updates,
               "rewound_ms_max": round(1e3 * agent.stats.rewound_s_max, 1)}
    return {
        "name": agent.name, "system_id": agent.vehicle.system_id, "url": agent.vehicle.url,
        "phase": agent.phase.value, "control_mode": agent.decision.mode.value, "link": link,
        "camera_mount": agent.mount.kind,
        "flight_mode": st.mode_name, "armed": st.armed, "landed_state": st.landed_state,
        "pos_ned_m": None if st.pos_ned_m is None else _r(st.pos_ned_m),
        "altitude_m": None if st.altitude_above_home_m is None else round(st.altitude_above_home_m, 2),
        "battery_pct": st.battery_remaining_pct, "e_a": agent.last_errors["e_a"],
        "neighbours": agent.neighbour_ids, "target": est,
        "failsafe_events": agent.failsafe.history[-5:], "error": agent.error, "end_result": agent.end_result,
        "setpoints": agent.stats.setpoints, "detections": agent.stats.detections,
        "loop": agent.loop_summary(), "wire": wire_summary(agent.link, agent.streams),
        "vehicle_failsafe": agent.vehicle_failsafe,
        "ground": agent.ground.status(),
    }
