"""The vehicle link to the emulator over the links a real drone has: TCP (a MAVLink router's server)
and a serial line (the emulator as the device end of a pty, like a flight controller's TELEM port),
with pymavlink's and MAVSDK's clients; and `sim-bridge run --api-link serial` as a user starts it."""

from __future__ import annotations

import asyncio
import os
import signal
import subprocess
import sys

import numpy as np
import pytest

from sim_bridge.ports import PortPlan
from sim_bridge.runner import RunnerConfig, SimRunner
from sim_bridge.scenario import Scenario, VehiclesConfig, VehicleSpec
from swarm_ctl.link import VehicleLink, open_vehicle_link
from swarm_ctl.wire.px4_modes import FlightMode
from tests.support import run_async

SPEED = 4.0


def _runner(api_link: str, **ports) -> SimRunner:
    sc = Scenario(vehicles=VehiclesConfig(items=(VehicleSpec(system_id=1, start_state="ground"),)))
    return SimRunner(RunnerConfig(scenario=sc, speed=SPEED, ports=PortPlan(
        base_port=1, gcs_port=0, local_port_base=0, gcs_local_port_base=0, api_link=api_link, **ports)))


async def _fly(link: VehicleLink) -> None:
    """arm → take off → stream setpoints → OFFBOARD → it moves → land → disarmed."""
    st = await link.wait_ready(timeout_s=15.0)
    assert st.on_ground and st.armed is False
    await link.arm()
    await link.takeoff(5.0)
    await link.wait_for(lambda s: (s.altitude_above_home_m or 0.0) > 4.5, 20.0, "5 m above home")

    async def stream() -> None:
        while True:
            link.send_velocity_ned(np.array([2.0, 0.0, 0.0]), 0.0)
            await asyncio.sleep(0.05)

    task = asyncio.create_task(stream())
    try:
        await asyncio.sleep(1.3)  # the link itself refuses OFFBOARD before 1 s of stream
        await link.start_offboard()
        assert link.state.mode is FlightMode.OFFBOARD
        n0 = link.state.pos_ned_m[0]
        await link.wait_for(lambda s: s.pos_ned_m[0] > n0 + 3.0, 15.0, "3 m north in OFFBOARD")
    finally:
        task.cancel()
    await link.land()
    await link.wait_for(lambda s: s.armed is False, 40.0, "landed and disarmed")


@run_async(90)
async def test_pymavlink_link_flies_the_emulator_over_tcp():
    runner = _runner("tcp", tcp_base_port=0)
    async with runner:
        (url,) = runner.api_urls
        assert url.startswith("tcpout://127.0.0.1:")
        async with VehicleLink(url, 1) as link:
            await _fly(link)
            assert link.endpoint.link.connects == 1


@run_async(90)
async def test_pymavlink_link_flies_the_emulator_over_serial(tmp_path):
    runner = _runner("serial", serial_dir=str(tmp_path))
    async with runner:
        assert runner.api_urls == [f"serial://{tmp_path}/vehicle1:921600"]
        async with VehicleLink(runner.api_urls[0], 1) as link:
            await _fly(link)
            assert not link.endpoint.faults.get("garbage")


@pytest.mark.parametrize("api_link", ["tcp", "serial"])
@run_async(90)
async def test_mavsdk_link_reaches_the_emulator(api_link, tmp_path):
    where = {"tcp_base_port": 0} if api_link == "tcp" else {"serial_dir": str(tmp_path)}
    runner = _runner(api_link, **where)
    async with runner:
        link = open_vehicle_link(runner.api_urls[0], 1, backend="mavsdk")
        async with link:
            st = await link.wait_ready(timeout_s=20.0)
            assert st.home is not None and st.armed is False
            await link.arm()
            assert link.state.armed
            await link.disarm()


def test_sim_bridge_run_names_its_serial_devices(tmp_path):
    proc = subprocess.Popen(
        [sys.executable, "-m", "sim_bridge.cli", "run", "--vehicles", "2", "--api-link", "serial",
         "--serial-dir", str(tmp_path), "--gcs-port", "0", "--no-status", "--duration", "30"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        lines = [proc.stdout.readline().strip() for _ in range(2)]
        assert lines == [f"sim-bridge: vehicle {i}: serial://{tmp_path}/vehicle{i}:921600" for i in (1, 2)]
        assert all(os.path.realpath(tmp_path / f"vehicle{i}").startswith("/dev/pts/") for i in (1, 2))
    finally:
        os.killpg(proc.pid, signal.SIGINT)
        proc.wait(20)
    assert not (tmp_path / "vehicle1").exists()  # its links go with it


@pytest.mark.parametrize("bad", ["--api-link=usb", "--tcp-base-port=70000"])
def test_sim_bridge_run_refuses_a_bad_link_option(bad):
    res = subprocess.run([sys.executable, "-m", "sim_bridge.cli", "run", bad, "--api-link", "tcp",
                          "--duration", "1"] if "tcp-base" in bad else
                         [sys.executable, "-m", "sim_bridge.cli", "run", bad, "--duration", "1"],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode != 0
    assert ("api-link" in res.stderr) or ("tcp_base_port" in res.stderr)
