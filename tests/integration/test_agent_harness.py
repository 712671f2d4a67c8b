"""Shared helpers (no tests) of the agent integration tests: emulator subprocess, MAVLink tap, configs.

The emulator (``sim-bridge run``) runs in its own process on free loopback ports with ``--speed``;
the agent runs in the test's event loop. :class:`Tap` sits between them on the wire (one UDP socket:
emulator -> agent and agent -> emulator), decodes the agent's messages with pymavlink, and can cut
the link or drop message ids (e.g. the camera's detections) on purpose.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink2

ROOT = Path(__file__).resolve().parents[2]
SIM_SPEED = 6.0
#: gimbal setpoints the agent may send (it sends GIMBAL_MANAGER_SET_ATTITUDE: PX4 ignores SET_PITCHYAW)
GIMBAL_SETPOINT_IDS = frozenset({mavlink2.MAVLINK_MSG_ID_GIMBAL_MANAGER_SET_ATTITUDE,
                                 mavlink2.MAVLINK_MSG_ID_GIMBAL_MANAGER_SET_PITCHYAW})


def write_scenario(path: Path, *, n: int, start_state: str = "ground", altitude_m: float = 10.0,
                   spacing_m: float = 30.0, target_speed_m_s: float = 1.0,
                   camera_rate_hz: float = 10.0, gimbal: bool = True, pitch_deg: float = -30.0) -> Path:
    items = "\n".join(f"    - {{system_id: {i + 1}, north_m: {-10.0 * i}, "
                      f"east_m: {spacing_m * (i - (n - 1) / 2)}, heading_deg: 0.0}}" for i in range(n))
    path.write_text(f"""name: agent_test
seed: 3
vehicles:
  start_state: {start_state}
  altitude_m: {altitude_m}
  gimbal_pitch_deg: {pitch_deg}
  gimbal: {str(gimbal).lower()}
  items:
{items}
camera:
  rate_hz: {camera_rate_hz}
  pixel_noise_px: 0.5
target:
  motion: {{kind: line, start_ned_m: [35.0, 0.0, 0.0], heading_deg: 0.0, speed_m_s: {target_speed_m_s}}}
  start: on_first_offboard
""")
    return path


def mission_yaml(path: Path, ports: list[int], *, log_dir: Path, bus_port: int, altitude_m: float = 10.0,
                 end_action: str = "land", extra: str = "", control: str = "") -> Path:
    vehicles = "\n".join(f"  - {{url: 'udpin://127.0.0.1:{p}', system_id: {i + 1}}}"
                         for i, p in enumerate(ports))
    path.write_text(f"""vehicles:
{vehicles}
altitude_m: {altitude_m}
end_action: {end_action}
control: {{desired_distance_m: 35.0{", " + control if control else ""}}}
swarm: {{spacing_m: 40.0, min_separation_m: 8.0, k_gain: 2.0}}
geofence: {{min_altitude_m: 3.0, max_altitude_m: 60.0}}
log_dir: {log_dir}
bus: {{port: {bus_port}, group: 239.255.146.{bus_port % 250 + 1}}}
deadlines: {{connect_s: 10.0, takeoff_s: 60.0, stop_s: 60.0}}
{extra}
""")
    return path


@contextlib.contextmanager
def emulator(scenario: Path, base_port: int, n: int, speed: float = SIM_SPEED, gcs_port: int = 0,
             extra_args: tuple[str, ...] = ()):
    """``sim-bridge run`` in a subprocess sending vehicle i to 127.0.0.1:base_port+i (and, with
    ``gcs_port``, every vehicle's and the target's GCS telemetry — the ground truth — to that port);
    stopped at exit."""
    cmd = [sys.executable, "-m", "sim_bridge.cli", "run", "--scenario", str(scenario), "--vehicles", str(n),
           "--speed", str(speed), "--base-port", str(base_port), "--gcs-port", str(gcs_port),
           "--local-port-base", "0",
           "--gcs-local-port-base", "0", "--no-status", *extra_args]
    # output to a file, never an undrained pipe (a full pipe would block the emulator)
    log_path = Path(scenario).with_suffix(".emulator.log")
    logf = open(log_path, "wb")  # noqa: SIM115 - closed below
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=logf, stderr=subprocess.STDOUT,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    proc.log_path = log_path  # type: ignore[attr-defined]
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        logf.close()


@dataclass
class Tap:
    """UDP man-in-the-middle: the emulator talks to ``port``; it forwards to the agent at ``agent_port``."""

    port: int
    agent_port: int
    cut: bool = False
    drop_ids: set[int] = field(default_factory=set)
    setpoints: list[tuple[float, int, int, tuple[float, float, float]]] = field(default_factory=list)
    #: the horizontal acceleration feed-forward of each setpoint: (afx, afy), (0, 0) when ignored
    setpoint_accels: list[tuple[float, float]] = field(default_factory=list)
    gimbal: int = 0
    #: (monotonic s, command id) of every COMMAND_LONG the agent sent
    commands: list[tuple[float, int]] = field(default_factory=list)
    #: command id -> how many more of the agent's COMMAND_LONGs with it to swallow (a lossy uplink)
    drop_commands: dict[int, int] = field(default_factory=dict)
    #: set to a list to record the emulator's LOCAL_POSITION_NED (its ground truth without GPS noise):
    #: (monotonic s, time_boot_ms, (x, y, z))
    truth: list | None = None
    #: set to a list to record the id of every message the emulator sends the agent: (monotonic s, id)
    emu_ids: list | None = None
    _emu: tuple[str, int] | None = None
    _transport: asyncio.DatagramTransport | None = None

    async def open(self) -> Tap:
        tap = self
        parse_agent = mavlink2.MAVLink(None)
        parse_agent.robust_parsing = True
        parse_emu = mavlink2.MAVLink(None)
        parse_emu.robust_parsing = True

        class P(asyncio.DatagramProtocol):
            def datagram_received(self, data, addr):
                if tap.cut:
                    return
                if addr[1] == tap.agent_port:
                    now = time.monotonic()
                    swallow = False
                    for m in parse_agent.parse_buffer(data) or []:
                        if m.get_msgId() == mavlink2.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED:
                            tap.setpoints.append((now, m.type_mask, m.coordinate_frame, (m.vx, m.vy, m.vz)))
                            tap.setpoint_accels.append((m.afx, m.afy))
                        elif m.get_msgId() in GIMBAL_SETPOINT_IDS:
                            tap.gimbal += 1
                        elif m.get_msgId() == mavlink2.MAVLINK_MSG_ID_COMMAND_LONG:
                            tap.commands.append((now, m.command))
                            if tap.drop_commands.get(m.command, 0) > 0:
                                tap.drop_commands[m.command] -= 1
                                swallow = True
                    if tap._emu is not None and not swallow:
                        tap._transport.sendto(data, tap._emu)
                else:
                    tap._emu = addr
                    if tap.drop_ids or tap.truth is not None or tap.emu_ids is not None:
                        msgs = parse_emu.parse_buffer(data) or []
                        if tap.emu_ids is not None:
                            now = time.monotonic()
                            tap.emu_ids.extend((now, m.get_msgId()) for m in msgs)
                        if tap.truth is not None:
                            tap.truth.extend((time.monotonic(), m.time_boot_ms, (m.x, m.y, m.z)) for m in msgs
                                             if m.get_msgId() == mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
                        if any(m.get_msgId() in tap.drop_ids for m in msgs):
                            # a datagram may carry several frames: forward the others, byte for byte
                            data = b"".join(bytes(m.get_msgbuf()) for m in msgs
                                            if m.get_msgId() not in tap.drop_ids)
                            if not data:
                                return
                    tap._transport.sendto(data, ("127.0.0.1", tap.agent_port))

        self._transport, _ = await asyncio.get_running_loop().create_datagram_endpoint(
            P, local_addr=("127.0.0.1", self.port))
        return self

    def close(self) -> None:
        if self._transport is not None:
            self._transport.close()


async def wait_until(pred, timeout_s: float, what: str, poll_s: float = 0.05):
    """Wait for ``pred()`` with a deadline (an event-style poll of in-process state)."""
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s:.0f} s waiting for {what}")
        await asyncio.sleep(poll_s)
