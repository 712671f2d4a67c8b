"""What the vehicle does by itself while no agent streams setpoints, checked at agent start.

When the agent dies (its companion computer reboots, the process is killed) the setpoints stop and
PX4's own offboard-loss failsafe flies the vehicle until an agent is back (docs/PX4.md, "Offboard
loss"). Two parameters set it:

* ``COM_OF_LOSS_T`` (s, default 1.0): how long PX4 keeps flying the **last setpoint** — for the
  agent a velocity — before the failsafe. Long values carry the vehicle ``v · COM_OF_LOSS_T`` away.
* ``COM_OBL_RC_ACT`` (default 0 Position): the action then (:class:`OffboardLossAction`). Land and
  Hold keep the vehicle where it is; Position holds it with an RC at neutral and, without RC, takes
  PX4's manual-control-loss fallback (measured on PX4 SITL: descends at ≈ 0.7 m/s and lands);
  Return flies every vehicle of the swarm home at RTL_RETURN_ALT (one altitude for all);
  Altitude and Stabilized do not hold the position (with an RC at neutral the vehicle drifts with the
  wind: it can fly off); Terminate and Disarm drop it.

:func:`offboard_loss_warnings` is the pure judgement; :func:`check_vehicle_failsafe` reads the
parameters over the link (PARAM_REQUEST_READ) and logs one warning per unsafe value.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from typing import Any, Protocol

from swarm_ctl.wire.px4_modes import OffboardLossAction
from swarm_ctl.wire.url import UdpUrl, parse_url

log = logging.getLogger(__name__)

#: the parameters that set the vehicle's behaviour without an agent (PX4 names)
FAILSAFE_PARAMS = ("COM_OF_LOSS_T", "COM_OBL_RC_ACT")
#: longest COM_OF_LOSS_T taken as safe: the last velocity setpoint is flown that long
MAX_OFFBOARD_LOSS_TIMEOUT_S = 3.0

#: what each COM_OBL_RC_ACT does to a vehicle left alone, and whether that is safe for the swarm
_ACTION_TEXT: dict[OffboardLossAction, tuple[bool, str]] = {
    OffboardLossAction.POSITION: (True, "Position: holds with an RC at neutral; without RC PX4's RC-loss "
                                        "fallback descends and lands"),
    OffboardLossAction.ALTITUDE: (False, "Altitude: no position hold, the vehicle drifts with the wind "
                                         "(can fly off)"),
    OffboardLossAction.STABILIZED: (False, "Stabilized: no position or altitude hold (can fly off)"),
    OffboardLossAction.RETURN: (True, "Return: flies home at RTL_RETURN_ALT and lands (every vehicle of "
                                      "the swarm at the same altitude)"),
    OffboardLossAction.LAND: (True, "Land: lands where it is"),
    OffboardLossAction.HOLD: (True, "Hold: hovers where it is"),
    OffboardLossAction.TERMINATE: (False, "Terminate: motors off, the vehicle falls"),
    OffboardLossAction.DISARM: (False, "Disarm: motors off, the vehicle falls"),
}


def offboard_loss_summary(params: Mapping[str, float]) -> str:
    """One line: what PX4 does when the agent's setpoints stop (from the values read)."""
    t = params.get("COM_OF_LOSS_T")
    act = params.get("COM_OBL_RC_ACT")
    when = f"after COM_OF_LOSS_T = {t:g} s" if t is not None else "after COM_OF_LOSS_T (not read)"
    try:
        what = _ACTION_TEXT[OffboardLossAction(int(act))][1] if act is not None else "not read"
    except ValueError:
        what = "unknown action"
    return f"offboard loss {when}: COM_OBL_RC_ACT = {act if act is None else int(act)} ({what})"


def offboard_loss_warnings(params: Mapping[str, float], *, max_speed_xy_m_s: float) -> list[str]:
    """Why the vehicle might not be safe while no agent runs (empty: it holds or lands).

    ``params`` holds what the vehicle reported (a name missing = not answered);
    ``max_speed_xy_m_s`` bounds the last velocity setpoint flown for COM_OF_LOSS_T.
    """
    out: list[str] = []
    t = params.get("COM_OF_LOSS_T")
    if t is None:
        out.append("COM_OF_LOSS_T not reported: the offboard-loss timeout is unknown")
    elif t > MAX_OFFBOARD_LOSS_TIMEOUT_S:
        out.append(f"COM_OF_LOSS_T = {t:g} s: PX4 flies the last velocity setpoint that long before its "
                   f"failsafe (up to {t * max_speed_xy_m_s:.0f} m at {max_speed_xy_m_s:g} m/s); "
                   f"≤ {MAX_OFFBOARD_LOSS_TIMEOUT_S:g} s is safe")
    act = params.get("COM_OBL_RC_ACT")
    if act is None:
        out.append("COM_OBL_RC_ACT not reported: the offboard-loss action is unknown")
        return out
    try:
        safe, text = _ACTION_TEXT[OffboardLossAction(int(act))]
    except ValueError:
        safe, text = False, "not a known action"
    if not safe:
        out.append(f"COM_OBL_RC_ACT = {int(act)} ({text}): set 5 (Hold) or 4 (Land) so a vehicle whose "
                   "agent stops holds or lands")
    return out


def restart_hint(url: str) -> str | None:
    """Why a restarted agent on ``url`` may not be answered (None: it will be): a ``udpout`` link from an
    ephemeral port is a new peer after every restart, and PX4 answers only the first peer of each UDP link."""
    u = parse_url(url)
    if isinstance(u, UdpUrl) and u.mode == "udpout" and u.bind_port is None:
        return (f"{url} sends from an ephemeral port: PX4 answers only the first sender of each UDP link, "
                f"so an agent restarted on it is not answered; send from a fixed port "
                f"({url}?bind=PORT) or listen where PX4 sends (udpin://)")
    return None


class _ParamReader(Protocol):
    async def read_params(self, names, *, timeout_s: float = ...) -> dict[str, float]: ...


async def check_vehicle_failsafe(link: _ParamReader, name: str, *, max_speed_xy_m_s: float,
                                 timeout_s: float = 3.0) -> dict[str, Any]:
    """Read :data:`FAILSAFE_PARAMS`, log the summary and each warning; the result for ``mission status``:
    ``{"params": {...}, "summary": str, "warnings": [...]}``."""
    params = await link.read_params(FAILSAFE_PARAMS, timeout_s=timeout_s)
    summary = offboard_loss_summary(params)
    warnings = offboard_loss_warnings(params, max_speed_xy_m_s=max_speed_xy_m_s)
    log.info("%s: vehicle failsafe: %s", name, summary)
    for w in warnings:
        log.warning("%s: UNSAFE VEHICLE FAILSAFE while no agent runs: %s", name, w)
    return {"params": dict(params), "summary": summary, "warnings": warnings}
