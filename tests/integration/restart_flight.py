"""An agent killed in flight and started again (issue 21, part 3), judged from the vehicles' own telemetry.

:class:`RestartFlight` is a :class:`~tests.integration.px4_flight.Px4Flight` (real PX4 SITL or the
emulator, the camera, the judge's recorder on the vehicles' GCS telemetry) whose vehicles each have
their **own** agent process (``swarm-ctl mission start --name vN`` with a one-vehicle mission file,
as N companion computers run them; one shared bus). On PX4 each agent's link is
``udpout://127.0.0.1:14580+i?bind=P`` — a fixed local port, so the restarted agent is the peer PX4
already answers. :meth:`RestartFlight.kill_and_restart` sends SIGKILL to one agent in flight, lets
the vehicle's own failsafe fly it, starts the same command again and waits until it has rejoined.

Judged from the recording (never from the agents' logs): :func:`unattended` — while no agent ran,
did the vehicle leave OFFBOARD and hold or descend near where it was (no fly-off, still armed);
:func:`rejoin_problems` — is it in OFFBOARD again, the target centred in its camera (the truth
projected through the vehicle's own attitude), at the ring's slant range.
"""

from __future__ import annotations

import math
import os
import signal
import sys
import time
from dataclasses import dataclass

import numpy as np
import yaml

from swarm_ctl.geometry.camera import PinholeCamera
from swarm_ctl.geometry.frames import geodetic_to_ned
from swarm_ctl.report.judge import CameraMount, camera_rotations, centring_error, project_truth
from swarm_ctl.report.judge_recording import read_recording, track_from_recording
from swarm_ctl.wire.px4_modes import decode_custom_mode, mode_name
from tests.integration.px4_flight import OFFBOARD, FlightPlan, Px4Flight
from tests.ports import free_udp_ports

#: a rejoined vehicle: OFFBOARD, and over the last REJOIN_WINDOW_S (wall) centring ≤ this and the slant
#: range within REJOIN_RANGE_M of d_q
REJOIN_CENTRING = 0.1
REJOIN_RANGE_M = 15.0
REJOIN_WINDOW_S = 2.0
#: while no agent runs, the vehicle stays within this of where it was when its agent died (PX4 flies the
#: last velocity setpoint for COM_OF_LOSS_T, then brakes: 17 m measured) and climbs at most this
NO_FLY_OFF_M = 25.0
MAX_CLIMB_M = 5.0
#: ... and, from SETTLE_S after its agent died, it holds or descends: horizontal speed and climb rate below
SETTLE_S = 5.0
SETTLED_SPEED_M_S = 1.0
SETTLED_CLIMB_M_S = 0.3

#: a short flight: 30 m with d_q = 60 m (a −30° camera centres the target at d_q·sin 30° = 30 m), a slow
#: figure-eight (3 m/s) starting at the homes' centroid; no occlusion
RESTART_PLAN = FlightPlan(altitude_m=30.0, d_q_m=60.0, half_length_m=40.0, speed_m_s=3.0, lost_s=0.0,
                          homes_ne_m=((0.0, 0.0), (45.0, 0.0)))


@dataclass
class Unattended:
    """The vehicle from its agent's death to the restart (recorder seconds, metres)."""

    modes: list[str]
    left_offboard_after_s: float | None
    max_horizontal_m: float
    max_climb_m: float
    min_rel_alt_m: float
    armed_throughout: bool
    #: from SETTLE_S after the kill to the restart: fastest horizontal speed, fastest climb (m/s)
    settled_speed_m_s: float
    settled_climb_m_s: float

    def problems(self) -> list[str]:
        """Why this is not "holds or lands near where it was" (empty: it is)."""
        out = []
        if self.left_offboard_after_s is None:
            out.append("never left OFFBOARD")
        if not self.armed_throughout or self.min_rel_alt_m <= 5.0:
            out.append(f"not airborne and armed throughout (lowest {self.min_rel_alt_m:.1f} m)")
        if self.max_horizontal_m > NO_FLY_OFF_M or self.max_climb_m > MAX_CLIMB_M:
            out.append(f"flew {self.max_horizontal_m:.0f} m away / climbed {self.max_climb_m:.1f} m")
        if self.settled_speed_m_s > SETTLED_SPEED_M_S or self.settled_climb_m_s > SETTLED_CLIMB_M_S:
            out.append(f"still moving {SETTLE_S:g} s after: {self.settled_speed_m_s:.1f} m/s horizontal, "
                       f"{self.settled_climb_m_s:.1f} m/s up")
        return out


class RestartFlight(Px4Flight):
    """One agent process per vehicle; kill one with SIGKILL in flight, start it again."""

    def __init__(self, plan: FlightPlan, work) -> None:
        super().__init__(plan, work)
        self._agent_argv: dict[int, list[str]] = {}
        self._restarts: dict[int, int] = {}

    def _vehicle_urls(self) -> list[dict]:
        urls = super()._vehicle_urls()
        if self.plan.backend == "px4":  # a fixed local port per vehicle link (PX4 latches its first peer)
            binds = free_udp_ports(len(urls))
            for u, port in zip(urls, binds, strict=True):
                u["url"] += f"?bind={port}"
        return urls

    def _spawn_agents(self, env: dict) -> None:
        mission = yaml.safe_load(self._mission().read_text())
        for v in mission["vehicles"]:
            sid = v["system_id"]
            path = self.work / f"mission-v{sid}.yaml"
            path.write_text(yaml.safe_dump({**mission, "vehicles": [v]}))
            self._agent_argv[sid] = [sys.executable, "-m", "swarm_ctl.cli", "mission", "start", "--config",
                                     str(path), "--name", f"v{sid}", "--runtime-dir", str(self.work / "rt")]
            self._spawn(f"agent{sid}", self._agent_argv[sid], env)

    def agent_name(self, sid: int) -> str:
        n = self._restarts.get(sid, 0)
        return f"agent{sid}" + (f"-restart{n}" if n else "")

    def kill_agent(self, sid: int) -> float:
        """SIGKILL to vehicle ``sid``'s agent (no end action, no goodbye); the recorder's time of it."""
        proc = self.procs.pop(self.agent_name(sid))
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(10)
        self.events[f"kill {sid}"] = time.monotonic()
        assert self.recorder is not None
        return self.recorder.mark(f"kill {sid}")

    def restart_agent(self, sid: int) -> float:
        """The same command again (a rebooted companion computer's service); the recorder's time of it."""
        self._restarts[sid] = self._restarts.get(sid, 0) + 1
        self._spawn(self.agent_name(sid), self._agent_argv[sid], {**os.environ, "PYTHONUNBUFFERED": "1"})
        assert self.recorder is not None
        return self.recorder.mark(f"restart {sid}")

    def form_up(self) -> None:
        """Armed → OFFBOARD → the target moving → every vehicle rejoined-state (centred, at range)."""
        st, rec = self.state, self.recorder
        assert st is not None and rec is not None
        sids = [s.system_id for s in self.ports]
        self._wait("all armed", lambda: st.all_(sids, lambda s: s.get("armed")), 60)
        self.events["mission_start_t_s"] = rec.mark("mission_start")
        self._wait("all offboard", lambda: st.all_(sids, lambda s: s.get("mode") == OFFBOARD), 90)
        self._wait("target moving", lambda: st.poll().target_start_t_s, 30)
        self._wait("all formed up", lambda: all(not rejoin_problems(self, s) for s in sids),
                   90 / self.plan.speed)

    def wait_rejoined(self, sid: int, timeout_s: float) -> float:
        """Wall seconds until vehicle ``sid`` is rejoined (:func:`rejoin_problems` empty)."""
        t0 = time.monotonic()
        self._wait(f"vehicle {sid} rejoined", lambda: not rejoin_problems(self, sid), timeout_s)
        self.events["load_avg"] = os.getloadavg()[0]
        return time.monotonic() - t0

    def agent_log(self, sid: int) -> str:
        f = self.work / f"{self.agent_name(sid)}.log"
        return f.read_text(errors="replace") if f.exists() else ""


# ------------------------------------------------------------------------------------------------
# judged from the vehicles' telemetry (the recording)
# ------------------------------------------------------------------------------------------------
def _rows(rows, sid: int, msg: str, t0: float, t1: float) -> list[dict]:
    return [r for r in rows if r.get("sys") == sid and r.get("msg") == msg and t0 <= r["t_s"] <= t1]


def unattended(f: RestartFlight, sid: int, t_kill_s: float, t_restart_s: float,
               settle_s: float = SETTLE_S) -> Unattended:
    """What vehicle ``sid`` did between its agent's SIGKILL and the restart (recorder times;
    ``settle_s`` in recorder seconds)."""
    rows = read_recording(f.recording)
    hb = [r for r in _rows(rows, sid, "HEARTBEAT", t_kill_s, t_restart_s) if r.get("type") == 2]
    gp = _rows(rows, sid, "GLOBAL_POSITION_INT", t_kill_s - 0.5, t_restart_s)
    if not hb or len(gp) < 2:
        raise AssertionError(f"vehicle {sid}: no telemetry while its agent was down ({len(hb)} HEARTBEATs, "
                             f"{len(gp)} positions)")
    left = next((r["t_s"] - t_kill_s for r in hb if decode_custom_mode(int(r["custom_mode"]))[0] != OFFBOARD),
                None)
    lla = np.array([[r["lat"] / 1e7, r["lon"] / 1e7, r["alt"] / 1e3] for r in gp])
    ned = geodetic_to_ned(lla[:, 0], lla[:, 1], lla[:, 2], *lla[0])
    rel = np.array([r["relative_alt"] / 1e3 for r in gp])
    late = [r for r in gp if r["t_s"] >= t_kill_s + settle_s]
    if not late:
        raise AssertionError(f"vehicle {sid}: the agent was down less than {settle_s:g} s")
    modes = []
    for r in hb:
        m = mode_name(int(r["custom_mode"]))
        if not modes or modes[-1] != m:
            modes.append(m)
    return Unattended(modes=modes, left_offboard_after_s=left,
                      max_horizontal_m=float(np.hypot(ned[:, 0], ned[:, 1]).max()),
                      max_climb_m=float(rel.max() - rel[0]), min_rel_alt_m=float(rel.min()),
                      armed_throughout=all(int(r["base_mode"]) & 128 for r in hb),
                      settled_speed_m_s=max(math.hypot(r["vx"], r["vy"]) for r in late) / 100.0,
                      settled_climb_m_s=max(-r["vz"] for r in late) / 100.0)


def rejoin_problems(f: RestartFlight, sid: int) -> list[str]:
    """Why vehicle ``sid`` is not (yet) back in the formation: not OFFBOARD, target not centred, not at
    the ring's slant range — over the last :data:`REJOIN_WINDOW_S` of the recording."""
    assert f.state is not None
    if f.state.poll().last.get(sid, {}).get("mode") != OFFBOARD:
        return ["not in OFFBOARD"]
    if f.state.target_start_t_s is None:
        return ["the target has not started"]
    try:
        track = track_from_recording(f.recording, [s.system_id for s in f.ports])
    except Exception as exc:  # noqa: BLE001 - too little telemetry yet
        return [f"no track yet: {exc}"]
    k = track.system_ids.index(sid)
    recent = track.t_s >= track.t_s[-1] - REJOIN_WINDOW_S
    camera = PinholeCamera()
    uv, in_front, _ = project_truth(track, camera_rotations(track, CameraMount(f.plan.mount, -30.0)), camera)
    c = centring_error(uv, in_front, camera)[recent, k]
    rng = np.linalg.norm(track.target_pos_ned_m[recent] - track.pos_ned_m[recent, k], axis=-1)
    out = []
    if not np.all(c <= REJOIN_CENTRING):
        out.append(f"centring up to {float(np.max(c)):.2f} > {REJOIN_CENTRING}")
    if not np.all(np.abs(rng - f.plan.d_q_m) <= REJOIN_RANGE_M):
        out.append(f"slant range {float(rng.min()):.0f}–{float(rng.max()):.0f} m, not {f.plan.d_q_m:.0f} "
                   f"± {REJOIN_RANGE_M:.0f} m")
    return out


def first_offboard_after(f: RestartFlight, sid: int, t_s: float) -> float | None:
    """Recorder seconds from ``t_s`` to vehicle ``sid``'s first OFFBOARD HEARTBEAT after it."""
    for r in read_recording(f.recording):
        if (r.get("sys") == sid and r.get("msg") == "HEARTBEAT" and r.get("type") == 2 and r["t_s"] > t_s
                and decode_custom_mode(int(r["custom_mode"]))[0] == OFFBOARD):
            return r["t_s"] - t_s
    return None

