"""Fuzz: random bytes, mutated frames and well-formed messages with hostile field values at every
port of the emulator for a bounded time; afterwards it still serves a MAVSDK client, it counted the
faults, and it logged each kind of fault a bounded number of times (never once per packet).
"""

from __future__ import annotations

import asyncio
import logging
import math
import socket

import numpy as np
import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync, ActionError, ActionResult
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from pymavlink.dialects.v20 import common as M

from sim_bridge.ports import PortPlan
from sim_bridge.runner import RunnerConfig, SimRunner
from sim_bridge.scenario import resolve_scenario, with_vehicle_count
from tests.ports import free_udp_ports
from tests.support import run_async

FUZZ_WALL_S = 1.5
SPEED = 4.0

#: messages a vehicle reacts to (plus a few it ignores), filled with hostile values
FUZZ_TYPES = [
    M.MAVLink_command_long_message,
    M.MAVLink_command_int_message,
    M.MAVLink_set_position_target_local_ned_message,
    M.MAVLink_param_set_message,
    M.MAVLink_param_request_read_message,
    M.MAVLink_param_request_list_message,
    M.MAVLink_gimbal_manager_set_pitchyaw_message,
    M.MAVLink_timesync_message,
    M.MAVLink_heartbeat_message,
    M.MAVLink_set_position_target_global_int_message,
    M.MAVLink_attitude_message,
]
_INT_RANGES = {
    "uint8_t": (0, 255),
    "int8_t": (-128, 127),
    "uint16_t": (0, 65535),
    "int16_t": (-32768, 32767),
    "uint32_t": (0, 2**32 - 1),
    "int32_t": (-(2**31), 2**31 - 1),
    "uint64_t": (0, 2**63),
    "int64_t": (-(2**63), 2**63 - 1),
}
_FLOATS = [math.nan, math.inf, -math.inf, 0.0, 1e30, -1e30, 1.0, -5.0, 21196.0, 176.0, 6.0]
# keep the fuzzer from terminating/disarming the vehicle the MAVSDK check uses afterwards is *not*
# done on purpose: the emulator must stay up whatever the commands do.
_COMMANDS = [400, 176, 22, 21, 20, 185, 511, 512, 510, 520, 1000, 2004, 2005, 2010, 31337, 0, 65535]


def _value(rng: np.random.Generator, ftype: str, name: str, length: int):
    if ftype == "char":
        return bytes(rng.integers(0, 256, rng.integers(0, 17)).astype(np.uint8))
    if ftype in ("float", "double"):
        v = float(_FLOATS[rng.integers(len(_FLOATS))]) if rng.random() < 0.6 else float(rng.normal(0, 100))
        return [v] * length if length else v
    lo, hi = _INT_RANGES[ftype]
    if name == "target_system":
        return 1 if rng.random() < 0.7 else int(rng.integers(0, 256))
    if name == "command":
        return int(_COMMANDS[rng.integers(len(_COMMANDS))])
    v = int(rng.integers(lo, hi, endpoint=True)) if hi < 2**62 else int(rng.integers(0, 2**62))
    return [v] * length if length else v


def hostile_message(rng: np.random.Generator):
    cls = FUZZ_TYPES[rng.integers(len(FUZZ_TYPES))]
    args = [
        _value(rng, t, n, ln)
        for n, t, ln in zip(cls.fieldnames, cls.fieldtypes, cls.array_lengths, strict=True)
    ]
    return cls(*args)


def frames(rng: np.random.Generator, n: int) -> list[bytes]:
    """A mix of garbage, truncated, bit-flipped, concatenated and well-formed hostile frames."""
    mav = M.MAVLink(None, 255, 190)
    out: list[bytes] = []
    for _ in range(n):
        kind = rng.integers(6)
        mav.srcSystem = int(rng.integers(0, 256))
        try:
            good = hostile_message(rng).pack(mav)
        except Exception:  # noqa: BLE001 - some random values do not pack (struct range): use garbage
            good = bytes(rng.integers(0, 256, 40).astype(np.uint8))
        mav.seq = (mav.seq + 1) % 256
        if kind == 0:
            out.append(bytes(rng.integers(0, 256, rng.integers(1, 300)).astype(np.uint8)))
        elif kind == 1:
            out.append(good[: rng.integers(1, len(good))])
        elif kind == 2:
            b = bytearray(good)
            for _ in range(rng.integers(1, 4)):
                b[rng.integers(len(b))] ^= 1 << int(rng.integers(8))
            out.append(bytes(b))
        elif kind == 3:
            out.append(good * int(rng.integers(2, 5)) + good[:5])
        elif kind == 4:
            out.append(b"\xfd" + bytes(rng.integers(0, 256, rng.integers(0, 40)).astype(np.uint8)))
        else:
            out.append(good)
    return out



@pytest.mark.timeout(60)
@run_async(50.0)
async def test_fuzz_every_port_then_mavsdk_still_served(caplog):
    caplog.set_level(logging.WARNING)
    n = 2
    base = free_udp_ports(n)[0]
    gcs = free_udp_ports(1)[0]
    sc = with_vehicle_count(resolve_scenario("ground_start"), n)
    cfg = RunnerConfig(
        scenario=sc,
        speed=SPEED,
        log_interval_s=1000.0,
        ports=PortPlan(base_port=base, gcs_port=gcs, local_port_base=0, gcs_local_port_base=0),
    )
    rng = np.random.default_rng(7)
    payloads = frames(rng, 3000)
    async with SimRunner(cfg) as sim:
        targets = sim.bound_addresses()  # every vehicle link and the target system's socket
        assert len(targets) == 2 * n + 1
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setblocking(False)
        loop = asyncio.get_running_loop()
        t_end = loop.time() + FUZZ_WALL_S
        sent = 0
        try:
            while loop.time() < t_end:
                for _ in range(20):  # bounded bursts, then yield to the emulator
                    with_addr = targets[sent % len(targets)]
                    try:
                        sock.sendto(payloads[sent % len(payloads)], with_addr)
                    except BlockingIOError:
                        pass
                    sent += 1
                await asyncio.sleep(0.002)
        finally:
            sock.close()
        assert not sim._task.done(), "the emulator loop died under fuzzing"

        # still a PX4 autopilot to MAVSDK: discovery, telemetry, a command answered (any result)
        async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as mav:
            await mav.add_any_connection(f"udpin://127.0.0.1:{base}")
            system = await mav.first_autopilot(timeout_s=10.0)
            assert system is not None
            tel = TelemetryAsync(system)
            async with asyncio.timeout(10.0):
                async for _pos in tel.subscribe_position():
                    break
            try:
                await ActionAsync(system).hold()
            except ActionError as exc:
                assert exc.result.result != ActionResult.TIMEOUT if hasattr(exc.result, "result") else True
        sim._collect_stats()
        faults = sim.stats.faults
    assert sent > 1000
    for kind in ("garbage", "bad crc", "truncated frame"):
        assert faults[kind] > 0, (kind, dict(faults))
    # one log line per kind of fault per endpoint/vehicle (log interval 1000 s): never per packet
    per_logger: dict[tuple[str, str], int] = {}
    for rec in caplog.records:
        key = (rec.name, str(rec.msg).split("%")[0] + str(rec.args[0] if rec.args else ""))
        per_logger[key] = per_logger.get(key, 0) + 1
    assert per_logger and max(per_logger.values()) <= 2, sorted(per_logger.items(), key=lambda kv: -kv[1])[:5]
    assert len(caplog.records) < 0.05 * sent
