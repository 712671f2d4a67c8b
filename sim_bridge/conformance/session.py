"""Probe sessions: the autopilot under test (:class:`Target`), its API / GCS sockets (:class:`Session`),
and the normalisation of observations into bands (:func:`rate_band`, :func:`time_band`)."""

from __future__ import annotations

import asyncio
import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink2

from sim_bridge.conformance.probe_client import ProbeClient

M = mavlink2


Obs = dict[str, object]


#: rate bands (Hz): a measured rate falls in [edge_k, edge_k+1) -> label_k; wide enough that load on
#: a 2-core machine (PX4's 50 Hz measured as 40, 30 as 25) does not move a stream between bands
_BANDS = (
    (0.7, "1Hz"),
    (1.5, "2Hz"),
    (3.5, "5Hz"),
    (7.0, "10Hz"),
    (14.0, "20-30Hz"),
    (36.0, "50Hz"),
    (70.0, "100Hz"),
    (140.0, "200Hz"),
)


def rate_band(times: list[float], window_s: float) -> str:
    """Arrival times over a window -> a rate band ('0' not seen, 'rare' once or twice).

    The rate is (n − 1) / (t_last − t_first): independent of where the window cuts the stream.
    """
    n = len(times)
    if n == 0:
        return "0"
    if n <= 2 or times[-1] - times[0] <= 0:
        return "rare"  # once or twice in the window: an event or a < 0.5 Hz stream
    hz = max((n - 1) / (times[-1] - times[0]), (n - 1) / window_s)
    label = "rare"
    for edge, name in _BANDS:
        if hz >= edge:
            label = name
    return label


def time_band(t_s: float | None, edges: tuple[float, ...]) -> str:
    """A duration -> its band between ``edges`` ('none' when it never happened)."""
    if t_s is None:
        return "none"
    lo = 0.0
    for e in edges:
        if t_s < e:
            return f"{lo:g}-{e:g}s"
        lo = e
    return f">{lo:g}s"


def clean_text(text) -> str:
    """STATUSTEXT text without padding (PX4 ends event texts with a tab)."""
    if isinstance(text, bytes):
        text = text.decode(errors="replace")
    return text.rstrip("\x00").strip()


@dataclass(frozen=True)
class Target:
    """Where one freshly booted vehicle listens: its API and GCS link addresses, system id, speed."""

    api: tuple[str, int]
    gcs: tuple[str, int] | None
    sysid: int = 1
    speed: float = 1.0  # simulated seconds per wall second (PX4: 1)


class Session:
    """The clients of one probe group and the time scale (durations are vehicle seconds)."""

    def __init__(self, target: Target, api: ProbeClient, gcs: ProbeClient | None) -> None:
        self.target, self.api, self.gcs = target, api, gcs
        self.speed = target.speed

    def wall(self, sim_s: float) -> float:
        return sim_s / self.speed

    async def sleep(self, sim_s: float) -> None:
        await asyncio.sleep(self.wall(sim_s))  # measurement windows and PX4 timing gaps, by design

    def elapsed(self, t0_wall: float) -> float:
        return (self.api.now() - t0_wall) * self.speed

    async def command(self, command: int, params=(), **kw) -> list[int]:
        kw.setdefault("window_s", self.wall(0.3))
        return await self.api.command(command, params, **kw)

    async def set_mode(self, main: int, sub: int = 0, **kw) -> list[int]:
        return await self.command(
            M.MAV_CMD_DO_SET_MODE, [M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub], **kw
        )

    def mode_name(self) -> str:
        m = self.api.mode()
        if m is None:
            return "none"
        return f"{m[0]}/{m[1]}{'/armed' if m[2] else ''}"

    async def mode_next(self) -> str:
        """The mode of the next autopilot HEARTBEAT (they come at 1 Hz; the last one may be stale)."""
        await self.api.wait(
            lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1, self.wall(1.6)
        )
        return self.mode_name()

    async def wait_ready(self) -> bool:
        """Until the autopilot reports pre-arm checks passed (SYS_STATUS health bit)."""

        def ok(m) -> bool:
            return m.get_type() == "SYS_STATUS" and bool(
                m.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK
            )

        return await self.api.wait(ok, self.wall(40.0)) is not None

    async def take_off_to_hold(self) -> None:
        """Ready, arm, take off, wait until PX4 holds above 2.3 m, then 2 s more to settle."""
        await self.wait_ready()
        await self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, [1])
        await self.command(M.MAV_CMD_NAV_TAKEOFF, [0, 0, 0, math.nan, math.nan, math.nan, math.nan])
        await self.api.wait(lambda m: m.get_type() == "LOCAL_POSITION_NED" and m.z < -2.3, self.wall(20.0))
        await self.api.wait_mode(4, 3, self.wall(15.0))
        await self.sleep(2.0)

    async def texts_during(self, t0: float) -> list[str]:
        """STATUSTEXTs since ``t0``, chunked ones (same ``id`` ≠ 0) joined in ``chunk_seq`` order."""
        out: list[str] = []
        chunks: dict[int, list] = {}
        for r in self.api.since(t0, "STATUSTEXT"):
            m = r.msg
            if getattr(m, "id", 0):
                if m.id not in chunks:
                    chunks[m.id] = []
                    out.append(f"\0{m.id}")
                chunks[m.id].append(m)
            else:
                out.append(clean_text(m.text))
        for cid, parts in chunks.items():
            text = "".join(
                (p.text.decode(errors="replace") if isinstance(p.text, bytes) else p.text).rstrip("\x00")
                for p in sorted(parts, key=lambda p: p.chunk_seq)
            )
            out[out.index(f"\0{cid}")] = clean_text(text)
        return out


async def open_session(target: Target) -> Session:
    api = await ProbeClient.open(target.api, target.sysid)
    gcs = await ProbeClient.open(target.gcs, target.sysid) if target.gcs else None
    s = Session(target, api, gcs)
    if await api.wait_type("HEARTBEAT", s.wall(30.0)) is None:
        raise TimeoutError(f"no HEARTBEAT from {target.api}")
    return s
