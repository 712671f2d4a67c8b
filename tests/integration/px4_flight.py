"""Real PX4 SITL flights for the integration tests: PX4 + ``sim-bridge camera`` + ``swarm-ctl mission``.

One :class:`Px4Flight` = fresh PX4 SITL instances (each with its own home, so a shared-frame bug
shows), the camera bridge and the agents as their own processes, and the judge's recorder
(:class:`swarm_ctl.report.recorder.GcsRecorder`) on **PX4's own telemetry**: each instance's GCS
link (PX4 binds 18570+i; the recorder sends from its ephemeral port — PX4 latches the first sender of
each link for its lifetime, so every link has exactly one client: agents the API link 14580+i, the
bridge the payload link 14280+i (+ the gimbal link 13030+i as gimbal device), the recorder the GCS
link) plus the target's ground truth from the bridge.  Everything is on 127.0.0.1 and every
process is stopped in :meth:`Px4Flight.close` (also on failure).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from sim_bridge.ports import Px4Ports
from sim_bridge.px4_sitl import DEFAULT_HOME, Px4Sitl
from swarm_ctl.geometry.frames import ned_to_geodetic
from swarm_ctl.metrics import spacing
from swarm_ctl.report.recorder import GcsRecorder
from swarm_ctl.wire.px4_modes import decode_custom_mode
from tests.ports import free_udp_ports
from tests.support import wait_until

ROOT = Path(__file__).resolve().parents[2]
GIMBAL_PARAMS = {"MNT_MODE_IN": 4, "MNT_MODE_OUT": 2}
#: Faster climbs and descents so a 50 m flight fits a test (PX4's own limits, real firmware behaviour):
#: LAND descends at MPC_Z_V_AUTO_DN down to MPC_LAND_ALT1, then slows to MPC_LAND_SPEED by MPC_LAND_ALT2
#: (defaults 10 m / 5 m / 0.7 m/s: ≈ 10 s of the landing), and disarms COM_DISARM_LAND after touchdown.
FAST_PROFILE = {"MPC_TKO_SPEED": 5.0, "MPC_Z_VEL_MAX_UP": 5.0, "MPC_Z_VEL_MAX_DN": 4.0,
                "MPC_Z_V_AUTO_DN": 4.0, "MPC_LAND_ALT1": 6.0, "MPC_LAND_ALT2": 3.0, "MPC_LAND_SPEED": 1.2,
                "COM_DISARM_LAND": 1.0}
HOME_E7 = (round(DEFAULT_HOME[0] * 1e7), round(DEFAULT_HOME[1] * 1e7), round(DEFAULT_HOME[2] * 1000))
#: Vehicle homes as NED offsets (m) about the scenario home (= PX4's default home): 45 m apart.
HOME_OFFSETS_NE_M = ((0.0, 0.0), (45.0, 0.0), (22.5, 39.0))
TARGET_ID = 200
OFFBOARD = mavutil.PX4_CUSTOM_MAIN_MODE_OFFBOARD
LANDED_ON_GROUND = mavlink.MAV_LANDED_STATE_ON_GROUND


def homes_geodetic(offsets=HOME_OFFSETS_NE_M) -> list[tuple[float, float, float]]:
    out = []
    for n, e in offsets:
        lat, lon, alt = ned_to_geodetic(np.array([n, e, 0.0]), *DEFAULT_HOME)
        out.append((float(lat), float(lon), float(alt)))
    return out


# ------------------------------------------------------------------------------------------------
# reading the judge's recording while it is written
# ------------------------------------------------------------------------------------------------
class RecordingState:
    """Latest HEARTBEAT / GLOBAL_POSITION_INT per system from a growing recorder file (incremental reads)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._offset = 0
        self._partial = ""
        self.last: dict[int, dict] = {}
        self.target_start_t_s: float | None = None

    def poll(self) -> RecordingState:
        if not self.path.exists():
            return self
        with self.path.open() as fh:
            fh.seek(self._offset)
            chunk = fh.read()
            self._offset = fh.tell()
        lines = (self._partial + chunk).split("\n")
        self._partial = lines.pop()
        for line in lines:
            if not line:
                continue
            r = json.loads(line)
            sid, msg = r.get("sys"), r.get("msg")
            if msg == "HEARTBEAT" and sid != TARGET_ID and r.get("comp") == mavlink.MAV_COMP_ID_AUTOPILOT1:
                st = self.last.setdefault(sid, {})
                st["mode"] = decode_custom_mode(int(r["custom_mode"]))[0]
                st["armed"] = bool(int(r["base_mode"]) & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            elif msg == "GLOBAL_POSITION_INT":
                if sid == TARGET_ID:
                    if self.target_start_t_s is None and math.hypot(r["vx"], r["vy"]) > 50:  # cm/s
                        self.target_start_t_s = float(r["t_s"])
                else:
                    self.last.setdefault(sid, {})["rel_alt_m"] = r["relative_alt"] / 1000.0
        return self

    def all_(self, sids, pred) -> bool:
        self.poll()
        return all(pred(self.last.get(s, {})) for s in sids)


# ------------------------------------------------------------------------------------------------
# the flight
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class FlightPlan:
    mount: str = "fixed"                 # fixed | gimbal
    backend: str = "px4"                 # px4 | emulator (the same mission on `sim-bridge run`)
    altitude_m: float = 50.0
    track_s: float = 55.0                # target clock: tracking, judged over its last judge_s (form-up on
    judge_s: float = 30.0                # PX4 took 20 s from mission start, measured)
    lost_s: float = 10.0                 # then an occlusion of every camera (lost target); 0 = none
    half_length_m: float = 50.0          # figure-eight A
    speed_m_s: float = 7.4               # peak speed: lap 2π·√2·A / v = 60 s
    d_q_m: float = 100.0
    min_separation_m: float = 15.0
    homes_ne_m: tuple[tuple[float, float], ...] = HOME_OFFSETS_NE_M  # vehicle homes about DEFAULT_HOME
    target_center_ne_m: tuple[float, float] | None = None           # None: the homes' centroid
    target_heading_deg: float = 30.0
    pixel_noise_px: float = 0.0
    miss_probability: float = 0.0
    #: a point target (the detection centre is exactly the judge's projection) or the bridge's car box
    point_target: bool = True
    #: PX4 with FAST_PROFILE (tests: quick climb and landing) or all PX4 defaults (benchmarks)
    fast_profile: bool = True
    #: mission overrides ("dotted.key", value), applied last (tools/bench_follow.py --set)
    mission_set: tuple[tuple[str, object], ...] = ()
    #: per vehicle, how its agent reaches PX4: "udp" (the API link 14580+i), "serial" (PX4's mavlink
    #: on a pty at 921600 baud, as a TELEM port wired to the companion computer) or "radio" (the same
    #: at a 57600-baud telemetry radio's budget: -b 57600 -r 5760, the line paced to 5760 B/s)
    links: tuple[str, ...] = ()
    #: emulator only: a radio on every vehicle's API link (`sim-bridge run --radio SPEC`), e.g.
    #: "loss=0.15,delay_ms=80,jitter_ms=40"
    radio: str = ""
    #: emulator only: `sim-bridge run --speed`
    speed: float = 1.0
    #: every vehicle's `link_budget_bytes_s` (None: none)
    link_budget_bytes_s: float | None = None
    #: emulator only: `sim-bridge run --data-rate` (PX4's `mavlink -r`: streams scaled to fit)
    data_rate_bytes_s: float | None = None
    #: a course of the suite (its scenario, configs/courses/NAME.yaml, tools/bench_courses.py): its target
    #: section (motion, caps) and camera errors replace the figure-eight's (None: the figure-eight above)
    course: Path | None = None


#: (baud, PX4's data rate in B/s, the relay's pacing in B/s) per serial link kind
SERIAL_LINKS = {"serial": (921600, 80_000, None), "radio": (57600, 5760, 5760)}


#: Issue 10's Follow-Me protocol on real PX4 (configs/follow_bench.yaml): 3 vehicles on the ground 20 m
#: south of the target, figure-eight A = 50 m, 60 s lap, 2 px noise, 10 % misses, the car box, PX4
#: defaults; tracked long enough for the form-up (26–72 s measured on PX4) and one full lap after it.
FOLLOW_BENCH_PLAN = FlightPlan(track_s=140.0, lost_s=0.0,
                               homes_ne_m=((-20.0, 0.0), (-20.0, 10.0), (-20.0, -10.0)),
                               target_center_ne_m=(0.0, 0.0), target_heading_deg=0.0, speed_m_s=7.4048,
                               pixel_noise_px=2.0, miss_probability=0.1, point_target=False,
                               fast_profile=False)


class Px4Flight:
    """Start PX4 ×3, the recorder, the bridge and the agents; fly; stop; keep logs for the asserts."""

    def __init__(self, plan: FlightPlan, work: Path) -> None:
        self.plan = plan
        self.work = work
        self.sitl: Px4Sitl | None = None
        self.ports: list[Px4Ports] = []
        self.recorder: GcsRecorder | None = None
        self.state: RecordingState | None = None
        self.recording = work / "recording.jsonl"
        self.procs: dict[str, subprocess.Popen] = {}
        self.events: dict[str, float] = {}
        self.stop_result: subprocess.CompletedProcess | None = None
        self.mission_rc: int | None = None
        self.serial_urls: dict[int, str] = {}
        homes = np.array(plan.homes_ne_m)
        # default: the homes' centroid, ≈ 26 m from every vehicle
        self.target_start_ne_m = (homes.mean(axis=0) if plan.target_center_ne_m is None
                                  else np.array(plan.target_center_ne_m))

    # ---- files ------------------------------------------------------------------------------
    def _scenario(self) -> Path:
        p = self.plan
        sc = {
            "name": f"px4-{p.mount}",
            "home": {"lat_deg": DEFAULT_HOME[0], "lon_deg": DEFAULT_HOME[1], "alt_m": DEFAULT_HOME[2]},
            "vehicles": {"items": [{"system_id": s.system_id} for s in self.ports], "gimbal_pitch_deg": -30.0,
                         "altitude_m": p.altitude_m},
            "camera": {"pixel_noise_px": p.pixel_noise_px, "miss_probability": p.miss_probability},
            "target": {"start": "on_first_offboard",
                       "motion": {"kind": "figure_eight", "half_length_m": p.half_length_m,
                                  "speed_m_s": p.speed_m_s, "heading_deg": p.target_heading_deg,
                                  "center_ned_m": [*map(float, self.target_start_ne_m), 0.0]}},
        }
        if p.lost_s > 0:
            sc["camera"]["occlusions"] = [{"start_s": p.track_s, "end_s": p.track_s + p.lost_s}]
        if p.course is not None:  # the course's target and detection errors, about the same start
            course = yaml.safe_load(p.course.read_text())
            sc["target"] = {**course["target"], "start": "on_first_offboard"}
            sc["camera"] = {**sc["camera"], **course.get("camera", {})}
        if p.point_target:  # the camera's detection centre is then exactly the judge's projection
            sc["camera"]["box"] = {"length_m": 0.0, "width_m": 0.0, "height_m": 0.0}
        if p.backend == "emulator":  # one shared home, the vehicles where PX4's homes are, on the ground
            sc["vehicles"] = {"start_state": "ground", "gimbal": p.mount == "gimbal",
                              "gimbal_pitch_deg": -30.0, "altitude_m": p.altitude_m,
                              "items": [{"system_id": k + 1, "north_m": n, "east_m": e, "heading_deg": 0.0}
                                        for k, (n, e) in enumerate(p.homes_ne_m)]}
        path = self.work / "scenario.yaml"
        path.write_text(yaml.safe_dump(sc))
        return path

    def _mission(self) -> Path:
        p = self.plan
        m = {
            "vehicles": self._vehicle_urls(),
            "altitude_m": p.altitude_m,
            "end_action": "land",
            "camera": {"mount": p.mount, "pitch_deg": -30.0},
            "control": {"desired_distance_m": p.d_q_m},
            "swarm": {"min_separation_m": p.min_separation_m},
            # the estimator's box-centre height above the ground point: 0 for a point target
            **({"estimator": {"detection_height_m": 0.0}} if p.point_target else {}),
            "bus": {"port": free_udp_ports(1)[0]},
            "log_dir": str(self.work / "logs"),
        }
        for dotted, value in p.mission_set:
            d = m
            *head, last = dotted.split(".")
            for k in head:
                d = d.setdefault(k, {})
            d[last] = value
        path = self.work / "mission.yaml"
        path.write_text(yaml.safe_dump(m))
        return path

    def _vehicle_urls(self) -> list[dict]:
        if self.plan.backend == "emulator":
            out = [{"url": f"udpin://127.0.0.1:{self._emu_base + k}", "system_id": k + 1}
                   for k in range(len(self.ports))]
        else:
            out = [{"url": self.serial_urls.get(s.system_id, f"udpout://127.0.0.1:{s.api_local}"),
                    "system_id": s.system_id} for s in self.ports]
        if self.plan.link_budget_bytes_s is not None:
            for v in out:
                v["link_budget_bytes_s"] = self.plan.link_budget_bytes_s
        return out

    def _start_serial_links(self, env: dict) -> None:
        """For each vehicle on a serial link: a pty cable (``sim_bridge.pty_relay``), PX4's mavlink on
        one end, the agent's ``serial://`` URL on the other."""
        assert self.sitl is not None
        for s, kind in zip(self.ports, self.plan.links, strict=False):
            if kind == "udp":
                continue
            baud, rate, pace = SERIAL_LINKS[kind]
            argv = [sys.executable, "-m", "sim_bridge.pty_relay"] + (["--rate", str(pace)] if pace else [])
            relay = subprocess.Popen(argv, cwd=ROOT, env=env, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, text=True,
                                     start_new_session=True)
            self.procs[f"relay{s.system_id}"] = relay
            line = relay.stdout.readline().split()  # type: ignore[union-attr]
            if len(line) != 2:
                raise AssertionError(f"pty relay for vehicle {s.system_id} did not start: {line}")
            px4_end, agent_end = line
            self.sitl.start_serial_mavlink(s.instance, px4_end, baud=baud, rate_bytes_s=rate)
            self.serial_urls[s.system_id] = f"serial://{agent_end}:{baud}"

    # ---- lifecycle --------------------------------------------------------------------------
    def start(self) -> Px4Flight:
        if self.plan.backend == "emulator":
            return self._start_emulator()
        p = self.plan
        self.sitl = Px4Sitl(run_root=self.work / "px4")
        params = {**(FAST_PROFILE if p.fast_profile else {}),
                  **(GIMBAL_PARAMS if p.mount == "gimbal" else {})}
        self.ports = self.sitl.start(len(p.homes_ne_m), params=params, homes=homes_geodetic(p.homes_ne_m),
                                     startup_timeout_s=40.0)
        self.recorder = GcsRecorder(self.recording, px4_gcs=[("127.0.0.1", s.gcs_local) for s in self.ports])
        self.recorder.start()
        self.state = RecordingState(self.recording)
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        self._start_serial_links(env)
        inst = ",".join(str(s.instance) for s in self.ports)
        bridge = [sys.executable, "-m", "sim_bridge.cli", "camera", "--scenario", str(self._scenario()),
                  "--px4-instance", inst, "--target-out", f"udpout://127.0.0.1:{self.recorder.port}"]
        if p.mount == "gimbal":
            bridge.append("--gimbal-device")
        self._spawn("bridge", bridge, env)
        # PX4 is "Ready for takeoff" a few seconds after boot (EKF + home)
        self._spawn_agents(env)
        return self

    def _start_emulator(self) -> Px4Flight:
        """The same mission on the emulator: its GCS link (and the target on it) goes to the recorder."""
        p = self.plan
        n = len(p.homes_ne_m)
        self._emu_base = free_udp_ports(n)[0]
        self.ports = [Px4Ports(k) for k in range(n)]  # system ids 1..n (no PX4 ports are used)
        self.recorder = GcsRecorder(self.recording)
        self.recorder.start()
        self.state = RecordingState(self.recording)
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        self._spawn("emulator", [sys.executable, "-m", "sim_bridge.cli", "run", "--scenario",
                                 str(self._scenario()), "--base-port", str(self._emu_base),
                                 "--gcs-port", str(self.recorder.port), "--local-port-base", "0",
                                 "--gcs-local-port-base", "0", "--no-status", "--speed", str(p.speed)]
                    + (["--radio", p.radio] if p.radio else [])
                    + (["--data-rate", str(p.data_rate_bytes_s)] if p.data_rate_bytes_s else []), env)
        self._spawn_agents(env)
        return self

    def _spawn_agents(self, env: dict) -> None:
        """Every vehicle's agent in one mission process (named ``mission``)."""
        rt = str(self.work / "rt")
        self._spawn("mission", [sys.executable, "-m", "swarm_ctl.cli", "mission", "start", "--config",
                                str(self._mission()), "--name", "px4", "--runtime-dir", rt], env)

    def _spawn(self, name: str, argv: list[str], env: dict) -> None:
        log = open(self.work / f"{name}.log", "wb")  # noqa: SIM115 - closed with the process
        self.procs[name] = subprocess.Popen(argv, cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT,
                                            stdin=subprocess.DEVNULL, start_new_session=True)
        log.close()

    def _wait(self, what: str, pred, timeout_s: float) -> float:
        got = wait_until(lambda: pred() or self._died(), timeout_s, 0.2)
        dead = self._died()
        if not got or dead:
            raise AssertionError(f"{self.plan.mount}: timed out ({timeout_s:.0f} s) waiting for {what}"
                                 f"{'; ' + dead if dead else ''}; last {self._last()}\n{self.tail()}")
        self.events[what] = time.monotonic()
        return self.events[what]

    def _died(self) -> str:
        stopping = "stop" in self.events  # after mission stop the mission (and stop CLI) end by design
        return "; ".join(f"{n} exited with {p.returncode}" for n, p in self.procs.items()
                         if p.poll() is not None and not (stopping and n in ("mission", "stop")))

    def _last(self) -> dict:
        return self.state.last if self.state else {}

    def tail(self, n: int = 1500) -> str:
        out = []
        for name in self.procs:
            f = self.work / f"{name}.log"
            if f.exists():
                out.append(f"--- {name}.log\n{f.read_text(errors='replace')[-n:]}")
        return "\n".join(out)

    def fly(self) -> Px4Flight:
        """Take-off → OFFBOARD → track → lost target → ``mission stop`` → landed + disarmed."""
        st, p, rec = self.state, self.plan, self.recorder
        assert st is not None and rec is not None
        sids = [s.system_id for s in self.ports]
        self._wait("all armed", lambda: st.all_(sids, lambda s: s.get("armed")), 60)
        self.events["mission_start_t_s"] = rec.mark("mission_start")
        self._wait("all offboard", lambda: st.all_(sids, lambda s: s.get("mode") == OFFBOARD), 90)
        self._wait("target moving", lambda: st.poll().target_start_t_s, 20)
        self.events["target_start_t_s"] = st.target_start_t_s
        # the same instant on this process's monotonic clock
        t0 = time.monotonic() - (rec.now_s() - st.target_start_t_s)
        self.events["target start"] = t0
        wait_until(lambda: time.monotonic() >= t0 + p.track_s + p.lost_s or self._died(),
                   p.track_s + p.lost_s + 5, 0.5)
        if self._died():
            raise AssertionError(f"{self._died()}\n{self.tail()}")
        self.events["stop"] = time.monotonic()
        self.events["stop_t_s"] = rec.now_s()
        stop = subprocess.Popen(
            [sys.executable, "-m", "swarm_ctl.cli", "mission", "stop", "--name", "px4", "--runtime-dir",
             str(self.work / "rt")], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            start_new_session=True)
        self.procs["stop"] = stop
        try:
            # PX4 disarms only once its land detector fired ("Disarmed by landing"); under heavy machine
            # load SIH's land detection took up to 100 s after touchdown here, hence the long bound
            self._wait("all landed and disarmed", lambda: st.all_(
                sids, lambda s: s.get("armed") is False and abs(s.get("rel_alt_m", 99.0)) < 2.0), 180)
        finally:
            try:
                out, _ = stop.communicate(timeout=30)
            except subprocess.TimeoutExpired:
                stop.kill()
                out, _ = stop.communicate()
            self.stop_result = subprocess.CompletedProcess(stop.args, stop.returncode, out, "")
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.mission_rc = self.procs["mission"].wait(30)
        self.events["load_avg"] = os.getloadavg()[0]
        return self

    def close(self) -> None:
        for name, proc in self.procs.items():
            if proc.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGTERM)
                try:
                    proc.wait(15)
                except subprocess.TimeoutExpired:
                    with contextlib.suppress(ProcessLookupError):
                        os.killpg(proc.pid, signal.SIGKILL)
                    proc.wait(5)
            self.events.setdefault(f"{name} rc", proc.returncode)
        if self.recorder is not None:
            self.recorder.stop()
        if self.sitl is not None:
            self.sitl.close()

    def health(self) -> str:
        """Signs that the machine starved the real-time run (PX4 sensor timeouts, agents losing PX4)."""
        px4_timeouts = 0
        if self.sitl is not None:
            for f in self.sitl.run_root.glob("*/out.log"):
                px4_timeouts += f.read_text(errors="replace").count("TIMEOUT")
        mission = self.work / "mission.log"
        lost = mission.read_text(errors="replace").count("link to system") if mission.exists() else 0
        load = self.events.get("load_avg", float("nan"))
        return (f"PX4 sensor timeouts {px4_timeouts}, agent link-lost events {lost}, load average {load:.1f} "
                "(a real-time run starved of CPU is not a valid measurement)")

    def starved(self, max_late_fraction: float = 0.05) -> str | None:
        """Why this real-time run is no valid measurement of tracking, or None.

        PX4 sends its HEARTBEAT at 1 Hz; on a machine with CPU to spare (our passing runs) at most
        ≈ 1 % of the gaps on the GCS link exceed 1.5 s, on a starved one (load average 6–13 on 2
        cores) 25 % and more, with PX4 logging sensor timeouts and its position stream pausing.
        """
        from swarm_ctl.report.judge_recording import read_recording

        rows = read_recording(self.recording)
        t0 = self.events.get("mission_start_t_s", 0.0)
        worst = 0.0
        for sid in {p.system_id for p in self.ports}:
            t = np.array([r["t_s"] for r in rows if r.get("msg") == "HEARTBEAT" and r.get("sys") == sid
                          and r.get("comp") == mavlink.MAV_COMP_ID_AUTOPILOT1 and r["t_s"] >= t0])
            if t.size > 10:
                worst = max(worst, float(np.mean(np.diff(t) > 1.5)))
        if worst <= max_late_fraction:
            return None
        return (f"the machine starved this real-time run: {100 * worst:.0f} % of PX4's 1 Hz HEARTBEAT gaps "
                f"> 1.5 s (valid runs: ≤ {100 * max_late_fraction:.0f} %); {self.health()}")

    def dump(self) -> None:
        """Save the flight's events next to the recording (for a failed run's post-mortem)."""
        (self.work / "events.json").write_text(json.dumps(self.events, default=str))


def flown(plan: FlightPlan, work: Path):
    """Start, fly and (always) stop one flight: ``yield from flown(PLAN, dir)`` in a module fixture."""
    f = Px4Flight(plan, work)
    try:
        f.start().fly()
        yield f
    finally:
        f.close()
        f.dump()


# ------------------------------------------------------------------------------------------------
# what the judge says about a flight (the tests assert on it; tools/fly_px4.py prints it)
# ------------------------------------------------------------------------------------------------
def judged(f: Px4Flight):
    """:func:`swarm_ctl.report.judge_recording.judge_recording` over the last ``judge_s`` before the
    occlusion."""
    from swarm_ctl.report.judge import CameraMount
    from swarm_ctl.report.judge_recording import judge_recording

    p = f.plan
    t_target = f.events["target_start_t_s"] - f.events["mission_start_t_s"]  # judge's t = 0: mission start
    return judge_recording(f.recording, mount=CameraMount(p.mount, -30.0), desired_distance_m=p.d_q_m,
                           lap_s=p.judge_s, window_start_s=t_target + p.track_s - p.judge_s)


def lifecycle_problems(f: Px4Flight) -> list[str]:
    """What is wrong with the flight's lifecycle, judged from PX4's own GCS telemetry: each vehicle at
    the mission altitude, in OFFBOARD, and after ``mission stop`` disarmed on the ground."""
    from swarm_ctl.report.judge_recording import read_recording

    p, rows, out = f.plan, read_recording(f.recording), []
    if f.stop_result is None or f.stop_result.returncode != 0:
        out.append("mission stop failed: " + (f.stop_result.stdout if f.stop_result else "not run"))
    if f.mission_rc != 0:
        out.append(f"mission exited with {f.mission_rc}")
    stop_t = f.events.get("stop_t_s", math.inf)
    for s in f.ports:
        sid = s.system_id
        hb = [r for r in rows if r.get("sys") == sid and r.get("msg") == "HEARTBEAT" and r.get("type") == 2]
        gp = [r for r in rows if r.get("sys") == sid and r.get("msg") == "GLOBAL_POSITION_INT"]
        top_m = max((r["relative_alt"] for r in gp), default=0) / 1000.0
        if top_m < 0.85 * p.altitude_m:
            out.append(f"vehicle {sid} never at the mission altitude ({top_m:.1f} m)")
        if not any((r["custom_mode"] >> 16) & 0xFF == OFFBOARD for r in hb):
            out.append(f"vehicle {sid} never in OFFBOARD")
        after = [r for r in hb if r["t_s"] > stop_t]
        if not after or after[-1]["base_mode"] & 128:
            out.append(f"vehicle {sid} still armed after mission stop")
        # PX4 disarms by itself only after its land detector fired; the EKF altitude then reads ±1–2 m
        if not gp or abs(gp[-1]["relative_alt"]) / 1000.0 >= 2.0:
            out.append(f"vehicle {sid} not on the ground: {gp[-1] if gp else None}")
    return out


def min_separation_m(f: Px4Flight) -> float:
    """Closest approach of any two vehicles after mission start (judge's track: PX4's GLOBAL_POSITION_INT)."""
    from swarm_ctl.report.judge_recording import track_from_recording

    tr = track_from_recording(f.recording)
    return float(spacing(tr.pos_ned_m[tr.t_s >= 0]).min_m.min())


def lost_target_max_distance_m(f: Px4Flight) -> tuple[float, int]:
    """Max distance of any vehicle from the target's last seen position during the occlusion (and samples)."""
    from swarm_ctl.report.judge_recording import track_from_recording

    p, tr = f.plan, track_from_recording(f.recording)
    t_lost = f.events["target_start_t_s"] - f.events["mission_start_t_s"] + p.track_s
    k0 = int(np.searchsorted(tr.t_s, t_lost))
    last = tr.target_pos_ned_m[k0 - 1]  # the cameras' last view of the target
    during = (tr.t_s >= t_lost) & (tr.t_s < t_lost + p.lost_s)
    return float(np.linalg.norm(tr.pos_ned_m[during] - last, axis=-1).max()), int(during.sum())


def summary(f: Px4Flight) -> dict:
    res = judged(f)
    d, _ = lost_target_max_distance_m(f)
    return {"backend": f.plan.backend, "mount": f.plan.mount, "centring_p95": res.centring_p95,
            "centring_worst_p95": res.centring_worst_p95, "range_err_p95_m": res.range_err_p95_m,
            "coverage_fraction": res.coverage_fraction, "coverage_min_deg": res.coverage_min_deg,
            "in_view_fraction": res.in_view_fraction, "min_separation_m": min_separation_m(f),
            "lost_max_distance_m": d, "lost_limit_m": 2 * f.plan.d_q_m}
