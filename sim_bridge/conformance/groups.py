"""Running the probe groups (:data:`GROUPS`) on either autopilot: the emulator (:func:`observe_emulator`)
or freshly booted PX4 SITL (:func:`observe_px4`); and the parameter dump (:func:`dump_params`)."""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable

from pymavlink.dialects.v20 import common as mavlink2

from sim_bridge.conformance.probes_flight import probe_flight
from sim_bridge.conformance.probes_link import probe_commands, probe_identity, probe_streams
from sim_bridge.conformance.probes_params import probe_mission, probe_params
from sim_bridge.conformance.session import Obs, Session, Target, open_session

M = mavlink2

GROUPS: dict[str, Callable[[Session], Awaitable[Obs]]] = {
    "streams": probe_streams,
    "identity": probe_identity,
    "commands": probe_commands,
    "params": probe_params,
    "mission": probe_mission,
    "flight": probe_flight,
}


async def run_group(name: str, target: Target) -> Obs:
    s = await open_session(target)
    try:
        obs = await GROUPS[name](s)
    finally:
        s.api.close()
        if s.gcs is not None:
            s.gcs.close()
    return {f"{name}.{k}": v for k, v in obs.items()}


async def observe_emulator(
    groups: list[str] | None = None, speed: float = 1.0, extra_args: tuple[str, ...] = ()
) -> Obs:
    """Every group on its own vehicle of one ``sim-bridge run`` process (its defaults: a PX4 SITL
    stand-in), each on private ports, concurrently — what a client of ``sim-bridge run`` sees."""
    import subprocess
    import sys

    from sim_bridge.ports import consecutive_free_udp_ports

    names = list(groups or GROUPS)
    n = len(names)
    api0, gcs0, remote0 = (consecutive_free_udp_ports(n) for _ in range(3))
    gcs_remote = consecutive_free_udp_ports(1)
    cmd = [
        sys.executable,
        "-m",
        "sim_bridge.cli",
        "run",
        "--vehicles",
        str(n),
        "--speed",
        repr(speed),
        "--local-port-base",
        str(api0),
        "--gcs-local-port-base",
        str(gcs0),
        "--base-port",
        str(remote0),
        "--gcs-port",
        str(gcs_remote),
        "--no-status",
        *extra_args,
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        targets = [Target(("127.0.0.1", api0 + i), ("127.0.0.1", gcs0 + i), i + 1, speed) for i in range(n)]
        results = await asyncio.gather(*(run_group(g, t) for g, t in zip(names, targets, strict=True)))
    finally:
        proc.terminate()
        try:
            await asyncio.to_thread(proc.wait, 10.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    out: Obs = {}
    for r in results:
        out.update(r)
    return out


async def observe_px4(
    groups: list[str] | None = None, max_parallel: int = 3, params: dict | None = None
) -> Obs:
    """Every group on its own freshly booted PX4 SITL instance (``max_parallel`` at a time)."""
    from sim_bridge.px4_sitl import Px4Sitl

    names = list(groups or GROUPS)
    out: Obs = {}
    with Px4Sitl() as sitl:
        for k in range(0, len(names), max_parallel):
            batch = names[k : k + max_parallel]
            ports = await asyncio.to_thread(sitl.start, len(batch), params=params)
            try:
                targets = [
                    Target(("127.0.0.1", p.api_local), ("127.0.0.1", p.gcs_local), p.system_id) for p in ports
                ]
                results = await asyncio.gather(
                    *(run_group(n, t) for n, t in zip(batch, targets, strict=True))
                )
            finally:
                await asyncio.to_thread(sitl.stop, [p.instance for p in ports])
            for r in results:
                out.update(r)
    return out


async def dump_params(target: Target) -> list[tuple[str, int, float]]:
    """Every parameter of a freshly booted autopilot: (name, MAV_PARAM_TYPE, value) sorted by name."""
    s = await open_session(target)
    try:
        t0 = s.api.now()
        s.api.send(M.MAVLink_param_request_list_message(target.sysid, 1))
        first = await s.api.wait_type("PARAM_VALUE", s.wall(5.0))
        if first is None:
            return []
        await s.sleep(2.0 + first.param_count / 300)
        got: dict[int, object] = {}
        for r in s.api.since(t0, "PARAM_VALUE"):
            got.setdefault(r.msg.param_index, r.msg)
        missing = [k for k in range(first.param_count) if k not in got]
        for k in missing:  # re-read what UDP dropped
            s.api.send(M.MAVLink_param_request_read_message(target.sysid, 1, b"", k))
            m = await s.api.wait_type("PARAM_VALUE", s.wall(0.5), lambda m, k=k: m.param_index == k)
            if m is not None:
                got[k] = m
        from sim_bridge.autopilot import params as P

        def value(m):
            if m.param_type in (M.MAV_PARAM_TYPE_REAL32, M.MAV_PARAM_TYPE_REAL64):
                return float(f"{m.param_value:.7g}")
            return P.decode_bytewise(m.param_value, m.param_type)

        return sorted((m.param_id, m.param_type, value(m)) for m in got.values())
    finally:
        s.api.close()
        if s.gcs is not None:
            s.gcs.close()
