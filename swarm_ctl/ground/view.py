"""The agents' status reports and command outcomes as JSON-ready dicts and text lines (pure)."""

from __future__ import annotations

from typing import Any

from swarm_ctl.agent.lifecycle import Phase
from swarm_ctl.agent.safety import Mode
from swarm_ctl.bus.ground import result_name
from swarm_ctl.bus.status import AgentReport
from swarm_ctl.wire.px4_modes import mode_name

_PHASES = list(Phase)
_MODES = list(Mode)


def _name(items: list, code: int) -> str:
    return items[code].value if 0 <= code < len(items) else f"code {code}"


def report_dict(r: AgentReport, now_s: float) -> dict[str, Any]:
    """One agent's report for ``ground status --json`` (``heard_s_ago``: since its last HEARTBEAT)."""
    return {
        "phase": _name(_PHASES, r.phase_code), "control_mode": _name(_MODES, r.control_mode_code),
        "flight_mode": "UNKNOWN" if r.vehicle_custom_mode is None else mode_name(r.vehicle_custom_mode),
        "armed": r.armed, "link": "ok" if r.vehicle_link_ok else "lost", "failed": r.failed,
        "target_lock": r.sees_target, "waiting_start": r.waiting_start, "ground_lost": r.ground_lost,
        "neighbours": r.neighbours, "battery_pct": r.battery_pct,
        "position_lla": None if r.lat_deg is None else [round(r.lat_deg, 7), round(r.lon_deg, 7),
                                                        round(r.alt_amsl_m, 1)],
        "rejected": {"bus": r.bus_rejected, "ground_commands": r.ground_rejected,
                     "unsigned": r.unsigned_rejected, "bad_signature": r.bad_signature_rejected,
                     "replay": r.replay_rejected},
        "heard_s_ago": None if r.heartbeat_t_s is None else round(now_s - r.heartbeat_t_s, 1),
    }


def status_dict(reports: dict[int, AgentReport], expected: list[int], now_s: float,
                bus: dict[str, Any]) -> dict[str, Any]:
    """``ground status --json``: every expected vehicle (``heard`` false when silent), any other agent
    heard, and the ground's own bus report (signing, rejections, refused senders)."""
    heard = {sid: r for sid, r in reports.items() if r.heartbeat_t_s is not None}
    vehicles = {}
    for sid in sorted(set(expected) | set(heard)):
        r = heard.get(sid)
        entry: dict[str, Any] = {"system_id": sid, "heard": r is not None, "in_mission": sid in expected}
        if r is not None:
            entry.update(report_dict(r, now_s))
        vehicles[str(sid)] = entry
    return {"ok": all(s in heard for s in expected), "vehicles": vehicles, "bus": bus}


def status_lines(st: dict[str, Any]) -> list[str]:
    """``ground status`` as text, one line per vehicle and the bus's."""
    out = []
    for v in st["vehicles"].values():
        sid = v["system_id"]
        if not v["heard"]:
            out.append(f"vehicle {sid:<3} NOT HEARD (no agent report on the bus)")
            continue
        rej = v["rejected"]
        bat = "-" if v["battery_pct"] is None else f"{v['battery_pct']:.0f}%"
        line = (f"vehicle {sid:<3} phase {v['phase']:<10} control {v['control_mode']:<17} "
                f"mode {v['flight_mode']:<10} armed {'yes' if v['armed'] else 'no ':<3} link {v['link']:<4} "
                f"target {'locked' if v['target_lock'] else '-':<6} neighbours {v['neighbours']:<2} "
                f"battery {bat:<4} rejected bus {rej['bus']} ground {rej['ground_commands']} "
                f"(unsigned {rej['unsigned']}, bad signature {rej['bad_signature']}, replay {rej['replay']}) "
                f"heard {v['heard_s_ago']:.1f} s ago")
        flags = [f for f, on in (("FAILED", v["failed"]), ("waiting for start", v["waiting_start"]),
                                 ("GROUND LOST", v["ground_lost"]),
                                 ("not in the mission file", not v["in_mission"])) if on]
        out.append(line + ("; " + ", ".join(flags) if flags else ""))
    out.append(bus_line(st["bus"]))
    return out


def bus_line(b: dict[str, Any]) -> str:
    """The ground's bus: signing, accepted / rejected frames by reason, and every refused sender."""
    sign = f"signed (key id {b['key_id']})" if b.get("signed") else "UNSIGNED"
    why = ", ".join(f"{k} {n}" for k, n in (b.get("rejected_by_reason") or {}).items())
    line = f"ground bus {sign}: accepted {b.get('accepted', 0)}, rejected {b.get('rejected', 0)}" + \
        (f" ({why})" if why else "")
    refused = b.get("refused_systems") or {}
    if refused:
        line += "; REFUSED senders: " + "; ".join(
            f"system {sid} ({', '.join(f'{k} {n}' for k, n in c.items())})" for sid, c in refused.items())
    return line


def outcome_dict(action: str, outcomes: dict, timeout_s: float) -> dict[str, Any]:
    """``ground <action> --json``: per vehicle the result, or that it never acknowledged."""
    vehicles = {}
    for sid, o in sorted(outcomes.items()):
        if o.result is None:
            vehicles[str(sid)] = {"result": None, "attempts": o.attempts,
                                  "error": f"no acknowledgement from vehicle {sid} within {timeout_s:g} s "
                                           f"({o.attempts} attempt(s))"}
        else:
            vehicles[str(sid)] = {"result": result_name(o.result), "attempts": o.attempts}
    ok = all(v["result"] == "ACCEPTED" for v in vehicles.values())
    return {"ok": ok, "action": action, "vehicles": vehicles}


def outcome_lines(res: dict[str, Any]) -> list[str]:
    out = [f"vehicle {sid}: {v['error'] if v['result'] is None else v['result']}"
           for sid, v in res["vehicles"].items()]
    n_ok = sum(v["result"] == "ACCEPTED" for v in res["vehicles"].values())
    out.append(f"{res['action']}: {n_ok} of {len(res['vehicles'])} vehicle(s) accepted")
    return out
