"""A swarm deployed as in the field, in network namespaces (helpers, no tests): issue 21, part 4.

Topology (one :class:`tests.netns.NetnsLab`; LAN 10.231.0.0/24 on a bridge in the lab's ``-lan``
namespace, addresses in the order the hosts join)::

    gcs  10.231.0.2  the operator's laptop: the mission key is made here (`swarm-ctl keygen`) and
                     copied to every companion with the mission file; `swarm-ctl ground start |
                     status | stop` over the signed bus (see OPERATOR); watches the bus
    cc1  10.231.0.3  companion computer of vehicle 1: `swarm-ctl agent run --vehicle 1` (the
    cc2  10.231.0.4  on-board service) with the one mission file every machine carries, its own
    cc3  10.231.0.5  runtime dir, the bus on lan0 (multicast 239.255.146.x, `--bus-interface` its
                     LAN address, signed with the mission key); it waits for the ground's start
    sky  (no LAN)    the vehicles: `sim-bridge run` and `swarm-ctl judge record` on the sky's
                     loopback (the emulator's GCS link: the vehicles' and the target's ground
                     truth, which the judge reads)

Each agent reaches its vehicle over its own link (``DeployPlan.vehicle_link``): ``serial`` — the
vehicle's API link is a pty (`sim-bridge run --api-link serial`), the companion's cable to its
flight controller's TELEM port (ptys are files: they cross namespaces); ``udp`` — a point-to-point
veth cc<k> ↔ sky (10.231.128.4(k-1)+1/30 ↔ +2), the emulator bound to the sky's addresses, the agent
on ``udpout://<sky end>:<vehicle's port>`` (an Ethernet-wired flight controller, or mavlink-router
on it). Nothing but the bus crosses the LAN. The
ground truth is judged from the recording (:class:`tests.integration.px4_flight.RecordingState` for
modes / armed / altitude, :mod:`swarm_ctl.report.judge` for per-vehicle centring and range).
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from swarm_ctl.geometry.camera import PinholeCamera
from swarm_ctl.report.judge import (
    CameraMount,
    camera_rotations,
    centring_error,
    project_truth,
    slant_range_error_m,
)
from swarm_ctl.report.judge_recording import mission_start_s, read_recording, track_from_recording
from tests.integration.px4_flight import RecordingState
from tests.integration.test_agent_harness import ROOT, write_scenario
from tests.netns import Host, NetnsLab, sweep_stale
from tests.ports import free_udp_ports
from tests.support import wait_until

PY = sys.executable
N_VEHICLES = 3
CENTRED_MAX = 0.05   # the judge's "target centred" (max image error, normalised)
RANGE_TOL_M = 10.0   # |slant range − d_q|


@dataclass(frozen=True)
class DeployPlan:
    speed: float = 2.0           # sim-bridge --speed (the agents fly vehicle time)
    altitude_m: float = 20.0
    d_q_m: float = 35.0
    target_speed_m_s: float = 1.0
    bus_mode: str = "multicast"  # or "broadcast" (to the LAN's broadcast address)
    vehicle_link: str = "serial"  # or "udp" (a point-to-point cable per companion, see above)


class FieldDeployment:
    """Build the topology above, boot the vehicles, boot / kill companions; :meth:`close` ends all."""

    def __init__(self, work: Path, plan: DeployPlan = DeployPlan()) -> None:
        self.work, self.plan = work, plan
        self.lab = NetnsLab()
        self.bus_port, self.rec_port = free_udp_ports(2)
        self.group = f"239.255.146.{self.bus_port % 250 + 1}"
        self.recording = work / "sky" / "recording.jsonl"
        self.state = RecordingState(self.recording)
        self.gcs: Host | None = None
        self.sky: Host | None = None
        self.cc: dict[int, Host] = {}
        self.agents: dict[int, subprocess.Popen] = {}
        self.emulator: subprocess.Popen | None = None
        self.env = {**os.environ, "PYTHONUNBUFFERED": "1"}

    # ---- the machines ----------------------------------------------------------------------
    def start(self) -> FieldDeployment:
        sweep_stale()
        for d in ("sky", "gcs", *(f"cc{k}" for k in self.sids)):
            (self.work / d).mkdir(parents=True, exist_ok=True)
        self.gcs = self.lab.host("gcs")
        self.cc = {k: self.lab.host(f"cc{k}") for k in self.sids}
        self.sky = self.lab.host("sky", lan=False)
        #: udp: per vehicle, the sky's end of its companion's cable
        self.sky_addr = {k: self.lab.link(self.cc[k], self.sky)[1] for k in self.sids
                         } if self.plan.vehicle_link == "udp" else {}
        self.api_port = free_udp_ports(N_VEHICLES)[0]  # udp: vehicle k binds api_port + k - 1
        self._distribute_key()
        self._boot_vehicles()
        self._write_mission()
        return self

    @property
    def sids(self) -> list[int]:
        return list(range(1, N_VEHICLES + 1))

    def _distribute_key(self) -> None:
        """`swarm-ctl keygen` on the operator's machine, then a copy (0600) on every companion."""
        key = self.work / "gcs" / "mission.key"
        r = self.lab.run(self.gcs, [PY, "-m", "swarm_ctl.cli", "keygen", str(key)], timeout=30,
                         env=self.env, cwd=ROOT)
        if r.returncode != 0:
            raise AssertionError(f"keygen failed: {r.stdout}{r.stderr}")
        m = re.search(r"key id ([0-9a-f]{8})", r.stdout)
        if m is None:
            raise AssertionError(f"keygen printed no key id: {r.stdout}")
        self.key_id = m.group(1)
        for k in self.sids:
            fd = os.open(self.work / f"cc{k}" / "mission.key", os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
            with os.fdopen(fd, "w") as fh:
                fh.write(key.read_text())

    def _boot_vehicles(self) -> None:
        sky = self.work / "sky"
        (sky / "fc").mkdir(exist_ok=True)
        scen = write_scenario(sky / "scenario.yaml", n=N_VEHICLES, altitude_m=self.plan.altitude_m,
                              target_speed_m_s=self.plan.target_speed_m_s)
        speed = str(self.plan.speed)
        self.lab.popen(self.sky, [PY, "-m", "swarm_ctl.cli", "judge", "record", str(self.recording),
                                  "--listen", f"127.0.0.1:{self.rec_port}", "--time-scale", speed],
                       log=sky / "recorder.log", env=self.env, cwd=ROOT)
        if not wait_until(lambda: self.recording.exists(), 20):
            raise AssertionError(f"the recorder did not start\n{self.tail('sky/recorder')}")
        if self.plan.vehicle_link == "serial":
            link = ["--api-link", "serial", "--serial-dir", str(sky / "fc"), "--local-port-base", "0"]
        else:  # every address of the sky namespace: its loopback and the companions' cables
            link = ["--api-link", "udp", "--bind-host", "0.0.0.0", "--local-port-base", str(self.api_port),
                    "--base-port", str(free_udp_ports(N_VEHICLES)[0])]  # (its default remote: unused)
        self.emulator = self.lab.popen(
            self.sky, [PY, "-m", "sim_bridge.cli", "run", "--scenario", str(scen), "--speed", speed, *link,
                       "--gcs-port", str(self.rec_port), "--gcs-local-port-base", "0", "--no-status"],
            log=sky / "emulator.log", env=self.env, cwd=ROOT)
        # up when every vehicle's HEARTBEAT is on the ground truth (its links are open by then)
        self.wait_truth("the vehicles' HEARTBEATs",
                        lambda last: all("mode" in last.get(k, {}) for k in self.sids), 30)

    def serial_path(self, k: int) -> Path:
        return self.work / "sky" / "fc" / f"vehicle{k}"

    def bus_section(self, host: Host, key_file: Path | None) -> dict:
        if self.plan.bus_mode == "multicast":
            bus = {"mode": "multicast", "group": self.group, "interface": host.addr}
        else:
            bus = {"mode": "broadcast", "broadcast_address": self.lab.broadcast_address}
        bus["port"] = self.bus_port
        if key_file is not None:
            bus["signing"] = {"key_file": str(key_file)}
        return bus

    def _write_mission(self) -> None:
        """The swarm's one mission file, a copy on every machine (the operator's and each companion's):
        every vehicle with its link, the bus (each machine passes its own ``--bus-interface`` and key
        path), ``start: ground``."""
        def url(k: int) -> str:
            return (f"serial://{self.serial_path(k)}:921600" if self.plan.vehicle_link == "serial"
                    else f"udpout://{self.sky_addr[k]}:{self.api_port + k - 1}")

        bus = self.bus_section(self.gcs, None)
        bus.pop("interface", None)
        m = {"vehicles": [{"url": url(k), "system_id": k} for k in self.sids],
             "altitude_m": self.plan.altitude_m, "end_action": "land", "start": "ground",
             "control": {"desired_distance_m": self.plan.d_q_m},
             "swarm": {"spacing_m": 40.0, "min_separation_m": 8.0, "k_gain": 2.0},
             "geofence": {"min_altitude_m": 3.0, "max_altitude_m": 60.0},
             "bus": bus, "deadlines": {"connect_s": 10.0, "takeoff_s": 60.0, "stop_s": 60.0}}
        for d in [self.work / "gcs", *(self.work / f"cc{k}" for k in self.sids)]:
            (d / "mission.yaml").write_text(yaml.safe_dump(m))

    # ---- a companion computer's agent --------------------------------------------------------
    def companion_boot(self, k: int) -> subprocess.Popen:
        """Vehicle k's companion boots its on-board service (``swarm-ctl agent run --vehicle k``) in
        cc<k>: it connects, joins the bus and waits for the ground's start — or, its vehicle armed in
        the air (a reboot in flight), takes the vehicle back at once."""
        d = self.work / f"cc{k}"
        argv = [PY, "-m", "swarm_ctl.cli", "agent", "run", "--config", str(d / "mission.yaml"),
                "--vehicle", str(k), "--name", f"v{k}", "--runtime-dir", str(d / "rt"),
                "--log-dir", str(d / "logs"), "--bus-interface", self.cc[k].addr,
                "--bus-key-file", str(d / "mission.key")]
        self.agents[k] = self.lab.popen(self.cc[k], argv, log=d / "agent.log", env=self.env, cwd=ROOT)
        return self.agents[k]

    def companion_crash(self, k: int) -> None:
        """``kill -9`` vehicle k's agent (a companion computer that loses power / reboots)."""
        proc = self.agents[k]
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)

    def died(self) -> str:
        dead = [f"agent v{k} exited with {p.returncode}" for k, p in self.agents.items()
                if p.poll() is not None and p.returncode != 0 and p.returncode != -signal.SIGKILL]
        if self.emulator is not None and self.emulator.poll() is not None:
            dead.append(f"the emulator exited with {self.emulator.returncode}")
        return "; ".join(dead)

    # ---- ground truth ------------------------------------------------------------------------
    def recorder_now_s(self) -> float:
        """The recording's clock now (its newest row: the emulator streams at ≥ 50 Hz)."""
        last = 0.0
        with self.recording.open("rb") as fh:
            fh.seek(max(0, self.recording.stat().st_size - 4096))
            for line in fh.read().splitlines()[1:]:
                try:
                    last = max(last, float(json.loads(line).get("t_s", 0.0)))
                except ValueError:
                    continue
        return last

    def wait_truth(self, what: str, pred, timeout_s: float) -> float:
        """Wait for ``pred(vehicle states)`` (RecordingState.last) on the ground truth; recorder time."""
        got = wait_until(lambda: pred(self.state.poll().last) or self.died(), timeout_s, 0.2)
        if not got or self.died():
            raise AssertionError(f"timed out ({timeout_s:.0f} s) waiting for {what}; {self.died()}; "
                                 f"last {self.state.last}\n{self.tails()}")
        return self.recorder_now_s()

    def tail(self, name: str, n: int = 1500) -> str:
        f = self.work / f"{name}.log"
        return f"--- {name}.log\n{f.read_text(errors='replace')[-n:]}" if f.exists() else ""

    def tails(self) -> str:
        return "\n".join(self.tail(n) for n in ("sky/emulator", *(f"cc{k}/agent" for k in self.sids)))

    def close(self) -> None:
        self.lab.close()


# ------------------------------------------------------------------------------------------------
# OPERATOR — the ground station in its own namespace: `swarm-ctl ground …` over the signed bus, with
# the mission file and key every machine carries (nothing reaches a companion any other way)
# ------------------------------------------------------------------------------------------------
def ground(dep: FieldDeployment, *args: str, timeout_s: float = 60.0) -> dict:
    """``swarm-ctl ground ARGS --json`` run in the operator's namespace; its JSON answer."""
    g = dep.work / "gcs"
    r = dep.lab.run(dep.gcs, [PY, "-m", "swarm_ctl.cli", "ground", *args, "--config", str(g / "mission.yaml"),
                              "--bus-interface", dep.gcs.addr, "--bus-key-file", str(g / "mission.key"),
                              "--json"], timeout=timeout_s, env=dep.env, cwd=ROOT)
    try:
        out = json.loads(r.stdout)
    except ValueError:
        raise AssertionError(f"ground {args}: exit {r.returncode}\n{r.stdout}\n{r.stderr}") from None
    out["returncode"] = r.returncode
    return out


def operator_start_all(dep: FieldDeployment) -> dict:
    """The companions boot their services (they wait), then the operator starts the mission."""
    for k in dep.sids:
        dep.companion_boot(k)
    waiting = lambda: all(v.get("heard") and v.get("phase") == "waiting"  # noqa: E731
                          for v in ground(dep, "status")["vehicles"].values())
    if not wait_until(waiting, 40, 0.5):
        raise AssertionError(f"the agents never all waited for the start: {ground(dep, 'status')}\n"
                             f"{dep.tails()}")
    res = ground(dep, "start")
    if res["returncode"] != 0 or not res["ok"]:
        raise AssertionError(f"ground start: {res}\n{dep.tails()}")
    return res


def operator_status(dep: FieldDeployment) -> dict[int, dict]:
    """Per vehicle, its agent's report heard by the ground (``ground status --json``), with the bus as
    the ground sees it (signing, the key id) and the agent's own bus rejections."""
    st = ground(dep, "status")
    out = {}
    for sid, v in st["vehicles"].items():
        bus = {"signed": st["bus"].get("signed"), "key_id": st["bus"].get("key_id"),
               "rejected": (v.get("rejected") or {}).get("bus")}
        out[int(sid)] = {**v, "bus": bus}
    return out


def operator_stop_all(dep: FieldDeployment, timeout_s: float = 60.0) -> dict:
    """``ground stop``: every agent's end action (land); per vehicle its answer."""
    return ground(dep, "stop", timeout_s=timeout_s)


def operator_bus_view(dep: FieldDeployment, seconds: float = 3.0) -> dict:
    """What the operator's machine hears on the LAN: the product's bus socket with the mission key
    (``tests.integration.bus_watch``): frames accepted per system id, rejections, sender addresses."""
    bus = dep.bus_section(dep.gcs, dep.work / "gcs" / "mission.key")
    r = dep.lab.run(dep.gcs, [PY, "-m", "tests.integration.bus_watch", "listen", json.dumps(bus),
                              "--seconds", str(seconds)], timeout=seconds + 30, env=dep.env, cwd=ROOT)
    if r.returncode != 0:
        raise AssertionError(f"bus watch failed: {r.stderr}")
    return json.loads(r.stdout.strip().splitlines()[-1])


# ------------------------------------------------------------------------------------------------
# the judge on the recording: per-vehicle "in formation" (centred + at range) over vehicle time
# ------------------------------------------------------------------------------------------------
@dataclass
class Formation:
    """Ground truth on the judge's grid: ``t_s`` vehicle seconds since mission start; per vehicle
    (columns in system-id order) the centring error and range error, and whether it is in formation."""

    t_s: np.ndarray
    centring: np.ndarray
    range_err_m: np.ndarray
    t0_rec_s: float     # the recording's time of the judge's t = 0
    time_scale: float

    @property
    def ok(self) -> np.ndarray:
        return (self.centring < CENTRED_MAX) & (self.range_err_m <= RANGE_TOL_M)

    def t_vehicle(self, t_rec_s: float) -> float:
        """A recorder time as the judge's (vehicle) time."""
        return (t_rec_s - self.t0_rec_s) * self.time_scale


def formation(dep: FieldDeployment) -> Formation:
    track = track_from_recording(dep.recording, vehicle_ids=dep.sids)
    cam = PinholeCamera()
    uv, in_front, _ = project_truth(track, camera_rotations(track, CameraMount("gimbal", -30.0)), cam)
    rows = read_recording(dep.recording)
    return Formation(track.t_s, centring_error(uv, in_front, cam),
                     slant_range_error_m(track.pos_ned_m, track.target_pos_ned_m, dep.plan.d_q_m),
                     mission_start_s(rows, dep.sids), dep.plan.speed)


def mode_series(dep: FieldDeployment, k: int) -> list[tuple[float, int, bool]]:
    """Vehicle k's (recorder time, PX4 main mode, armed) from its own HEARTBEATs."""
    from swarm_ctl.wire.px4_modes import decode_custom_mode

    return [(r["t_s"], decode_custom_mode(int(r["custom_mode"]))[0], bool(int(r["base_mode"]) & 128))
            for r in read_recording(dep.recording)
            if r.get("msg") == "HEARTBEAT" and r.get("sys") == k and r.get("comp") == 1]


def positions(dep: FieldDeployment, k: int) -> np.ndarray:
    """Vehicle k's (recorder time, lat°, lon°, relative altitude m) from GLOBAL_POSITION_INT."""
    return np.array([(r["t_s"], r["lat"] / 1e7, r["lon"] / 1e7, r["relative_alt"] / 1000.0)
                     for r in read_recording(dep.recording)
                     if r.get("msg") == "GLOBAL_POSITION_INT" and r.get("sys") == k])
