"""One asyncio process running N emulated PX4 vehicles, the ground target and the synthetic camera.

Wire layout (PX4 SITL's, ``ROMFS/px4fmu_common/init.d-posix/px4-rc.mavlink``), vehicle i (0-based):

* system id ``i + 1`` (or the scenario's), autopilot component 1, camera component 100;
* offboard-API link: local UDP ``local_port_base + i`` (14580 + i) -> ``host:base_port + i``
  (14540 + i); replies (ACKs, parameters, requested messages) go to whoever asked, and telemetry
  also goes to the latest peer heard within ``PEER_TIMEOUT_S`` (answer whoever talks to it) —
  never *instead of* the configured remote, so a stray sender cannot hijack the link.  Unlike PX4, which
  collapses instances ≥ 10 onto 14549, every instance keeps its own port;
* GCS link: local ``gcs_local_port_base + i`` (18570 + i) -> ``host:gcs_port`` (14550), shared by
  all vehicles (told apart by system id);
* the target: its own system (id 200, MAV_TYPE_GROUND_ROVER) on the GCS link from an ephemeral
  port: HEARTBEAT 1 Hz, LOCAL_POSITION_NED and GLOBAL_POSITION_INT at ``target_rate_hz``.

``local_port_base = 0`` / ``gcs_local_port_base = 0`` bind ephemeral ports (tests: no collisions);
``gcs_port = 0`` disables the GCS links.

Time: simulated time ``t = speed · (wall − wall₀)``; physics steps at ``physics.rate_hz`` of
simulated time, telemetry/camera/target at their simulated rates, ``time_boot_ms`` is simulated.
``speed = inf`` free-runs (as fast as the CPU allows; for benchmarks).

Typical use (tests)::

    cfg = RunnerConfig(scenario=sc, speed=4.0, ports=PortPlan(base_port=p0, gcs_port=0,
                       local_port_base=0, gcs_local_port_base=0))
    async with SimRunner(cfg) as sim:      # binds, starts the loop as a task
        ...                                # talk MAVLink to 127.0.0.1:p0 + i
    # leaving the block stops it cleanly

Why ≈ 520 lines: :class:`SimRunner` is one lifecycle (open every link, tick physics, telemetry and
the camera on one clock, close); its parts already live in ``world/``, ``mavlink/`` and ``autopilot/``.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import logging
import math
import signal
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from sim_bridge.autopilot.modes import OFFBOARD, Px4Timing
from sim_bridge.mavlink.fleet_payloads import FleetStreams
from sim_bridge.mavlink.framing import pack_v2
from sim_bridge.mavlink.link import Link
from sim_bridge.mavlink.rates import stream_rates
from sim_bridge.mavlink.scheduler import StreamScheduler
from sim_bridge.mavlink.snapshot import GeoCache, Snapshot
from sim_bridge.mavlink.target_system import TargetSystem
from sim_bridge.mavlink.vehicle import COMP_CAMERA, SimVehicle, emit_fleet_telemetry
from sim_bridge.ports import PortPlan
from sim_bridge.radio import RadioProfile
from sim_bridge.radio_proxy import RadioProxy
from sim_bridge.scenario import Scenario
from sim_bridge.sensors.camera import tracking_message
from sim_bridge.world.battery import BatteryBank
from sim_bridge.world.dynamics import Fleet
from sim_bridge.world.world import World
from swarm_ctl.errors import ConfigError
from swarm_ctl.wire.stream import StreamEndpoint
from swarm_ctl.wire.udp import MavlinkEndpoint
from swarm_ctl.wire.url import TcpUrl

log = logging.getLogger(__name__)
M = mavlink2

#: shortest wall-clock loop period (asyncio timers resolve ~1 ms)
MIN_WALL_TICK_S = 0.002
_GOLDEN = 0.6180339887498949  # low-discrepancy phase spread of the vehicles' streams and camera frames


@dataclass(frozen=True)
class RunnerConfig:
    """Everything the runner needs; validated in :class:`SimRunner`."""

    scenario: Scenario = field(default_factory=Scenario)
    speed: float = 1.0
    duration_s: float | None = None
    ports: PortPlan = PortPlan()
    timing: Px4Timing = Px4Timing()
    tick_hz: float = 100.0
    target_rate_hz: float = 10.0
    camera_on_gcs: bool = False
    param_overrides: dict[str, float] = field(default_factory=dict)
    log_interval_s: float = 10.0
    #: default telemetry: "px4" = PX4 SITL's measured stream set (≈ 750 messages/s per vehicle),
    #: "lean" = what MAVSDK and the agent need (≈ 360/s; 100+ vehicles in real time)
    streams: str = "px4"
    #: radio impairments of each vehicle's UDP offboard-API link (:mod:`sim_bridge.radio`): ``radio_out``
    #: what the vehicle sends (telemetry, ACKs), ``radio_in`` what reaches it (setpoints, commands);
    #: None = a perfect link. Applied by a relay in front of the link (:mod:`sim_bridge.radio_proxy`).
    radio_out: RadioProfile | None = None
    radio_in: RadioProfile | None = None
    #: bytes/s each vehicle's offboard-API link may send (PX4's ``mavlink start -r``): its streams are
    #: scaled down to fit (:mod:`sim_bridge.mavlink.scheduler`); None = unlimited
    api_data_rate_bytes_s: float | None = None


@dataclass(slots=True)
class RunnerStats:
    sim_time_s: float = 0.0
    wall_time_s: float = 0.0
    physics_steps: int = 0
    ticks: int = 0
    on_time: int = 0
    late: int = 0
    skipped: int = 0
    messages_out: int = 0
    messages_in: int = 0
    faults: Counter = field(default_factory=Counter)

    @property
    def fraction_on_time(self) -> float:
        total = self.on_time + self.late + self.skipped
        return self.on_time / total if total else 1.0


class SimRunner:
    """N vehicles + target + camera in one event loop. Use ``async with`` or start()/run()/stop()."""

    def __init__(
        self,
        config: RunnerConfig,
        *,
        clock: Callable[[], float] = time.monotonic,
        status: Callable[[str], None] | None = None,
    ) -> None:
        if not (config.speed > 0):
            raise ConfigError("speed", f"must be > 0 (inf = free-running), got {config.speed!r}")
        if config.duration_s is not None and not (config.duration_s > 0):
            raise ConfigError("duration_s", f"must be > 0, got {config.duration_s!r}")
        if config.streams not in ("px4", "lean"):
            raise ConfigError("streams", f"must be 'px4' or 'lean', got {config.streams!r}")
        if not (0 < config.tick_hz <= 1000):
            raise ConfigError("tick_hz", "must be in (0, 1000]")
        self.config = config
        sc = config.scenario
        starts = sc.vehicle_starts()
        ids = [s.system_id for s in starts]
        dup = sorted({x for x in ids if ids.count(x) > 1})
        if dup:
            raise ConfigError("vehicles", f"duplicate system ids {dup}: every vehicle needs its own")
        if sc.target.system_id in ids:
            raise ConfigError("target.system_id", f"{sc.target.system_id} collides with a vehicle system id")
        config.ports.check(len(starts))
        if (config.radio_out or config.radio_in) and config.ports.api_link != "udp":
            raise ConfigError("radio", "radio impairments apply to UDP API links, not "
                              f"{config.ports.api_link!r} (a serial line's rate is the pty relay's --rate)")
        self._clock = clock
        self._status = status
        self.n = len(starts)
        self.system_ids = ids
        phys = sc.physics
        self.fleet = Fleet(
            np.array([s.pos_ned_m for s in starts]),
            np.array([s.yaw_rad for s in starts]),
            gimbal_pitch_rad=np.array([s.gimbal_pitch_rad for s in starts]),
            rng=sc.rng("physics"),
            wind_ned_m_s=phys.wind_ned_m_s,
            wind_gust_sigma_m_s=phys.wind_gust_sigma_m_s,
            gps_noise_m=phys.gps_noise_m,
        )
        self.fleet.camera_fixed[:] = not sc.vehicles.gimbal
        self.battery = BatteryBank(self.n)
        self.geo = GeoCache(sc.home.lat_deg, sc.home.lon_deg, sc.home.alt_m)
        self.snap = Snapshot()
        self.snap.update(0, self.fleet)
        # WORLD's facade: target, synthetic camera, optional renderer (generators from the scenario seed)
        self.world = World(sc)
        self.camera = self.world.camera if sc.camera.enabled else None
        info = self.world.camera_information if self.camera is not None else None
        self.target = self.world.target
        self.vehicles = [
            SimVehicle(
                i,
                s.system_id,
                self.fleet,
                battery=self.battery,
                geo=self.geo,
                snapshot=self.snap,
                airborne=s.start_state == "airborne_hold",
                timing=config.timing,
                param_overrides=config.param_overrides,
                defer=self._defer,
                camera_enabled=self.camera is not None,
                camera_info=info,
                video_info=(None if self.camera is None or sc.camera.video_base_port is None
                            else functools.partial(self.world.video_stream_information, i)),
                log_interval_s=config.log_interval_s,
                own_origin=sc.vehicles.local_origin == "own",
            )
            for i, s in enumerate(starts)
        ]
        self.fleet_streams = FleetStreams(self.vehicles, self.fleet, self.snap, self.geo)
        # physics.latency_s: telemetry and camera output leave that much (simulated) time after sampling
        latency = sc.physics.latency_s
        for v in self.vehicles:
            v.output_delay_s = 0.0 if self.free_running else latency / config.speed
        self.stats = RunnerStats()
        self._stop: asyncio.Event | None = None  # created in start() (needs a running loop)
        self._task: asyncio.Task | None = None
        self._target_ep: MavlinkEndpoint | None = None
        self._endpoints: list[MavlinkEndpoint | StreamEndpoint] = []
        #: the URL a client opens to reach vehicle i's offboard-API link (in vehicle order)
        self.api_urls: list[str] = []
        #: the radio relays in front of the API links (RunnerConfig.radio_*), in vehicle order
        self.radios: list[RadioProxy] = []
        self._wall0 = 0.0
        self._t_free = 0.0
        self._t_phys = 0.0
        self._tick = 0
        # spread camera frames of many vehicles over ticks (one group per tick); few vehicles: one call
        n_groups = max(1, min(self.n // 10, int(round(config.tick_hz / sc.camera.rate_hz))))
        self._camera_groups = [np.arange(g, self.n, n_groups) for g in range(n_groups)]
        self._next_camera = [g / (n_groups * sc.camera.rate_hz) for g in range(n_groups)]
        self._system_ids_arr = np.asarray(ids, int)
        self._next_target = 0.0
        self._target_system = TargetSystem(sc.home.lat_deg, sc.home.lon_deg, sc.home.alt_m)
        self._started = False

    # ---- time -------------------------------------------------------------------------------
    @property
    def free_running(self) -> bool:
        return math.isinf(self.config.speed)

    def sim_now(self) -> float:
        """Simulated seconds since start."""
        if self.free_running:
            return self._t_free
        return (self._clock() - self._wall0) * self.config.speed

    def _defer(self, delay_s: float, fn: Callable[[], None]) -> None:
        loop = asyncio.get_running_loop()
        if self.free_running:
            loop.call_soon(fn)
        else:
            loop.call_later(delay_s / self.config.speed, fn)

    # ---- lifecycle --------------------------------------------------------------------------
    async def start(self) -> None:
        """Bind every socket (raises LinkError naming the port) and start the loop task."""
        if self._started:
            return
        self._stop = asyncio.Event()
        p = self.config.ports
        try:
            for v in self.vehicles:
                i = v.i
                ep = await self._open_api_endpoint(v)
                self._endpoints.append(ep)
                rates = stream_rates(self.config.streams, "offboard", v.has_gimbal)
                sched = self._scheduler(rates, i, self.config.api_data_rate_bytes_s)
                v.links.append(Link("offboard", ep, sched))
                if p.gcs_port:
                    gp = p.gcs_local_port_base + i if p.gcs_local_port_base else 0
                    gep = await MavlinkEndpoint.open(
                        (p.bind_host, gp),
                        remote=(p.host, p.gcs_port),
                        learn_remote="never",
                        name=f"sys{v.sysid}.gcs",
                        on_message=self._handler(v, "gcs"),
                        log_interval_s=self.config.log_interval_s,
                        packer=pack_v2,
                    )
                    self._endpoints.append(gep)
                    v.links.append(
                        Link(
                            "gcs",
                            gep,
                            self._scheduler(stream_rates(self.config.streams, "gcs", v.has_gimbal),
                                            i),
                            camera_detections=self.config.camera_on_gcs,
                        )
                    )
            if p.gcs_port:
                self._target_ep = await MavlinkEndpoint.open(
                    (p.bind_host, 0), remote=(p.host, p.gcs_port), name="target",
                    on_message=lambda m, a: None, packer=pack_v2,
                )
                self._endpoints.append(self._target_ep)
        except BaseException:
            self._close_all()
            raise
        self._wall0 = self._clock()
        self._started = True
        self._task = asyncio.get_running_loop().create_task(self._run(), name="sim-bridge")
        log.info("sim-bridge: %d vehicles (sysid %s), gcs %s, speed %s", self.n, self.system_ids,
                 p.gcs_port or "off", self.config.speed)
        for sysid, url in zip(self.system_ids, self.api_urls, strict=True):
            log.info("sim-bridge: vehicle %d offboard-API link: connect with %s", sysid, url)

    async def _open_api_endpoint(self, v: SimVehicle):
        """Vehicle ``v``'s offboard-API endpoint on the configured transport (see :class:`PortPlan`)."""
        p, i = self.config.ports, v.i
        common = dict(name=f"sys{v.sysid}.offboard", on_message=self._handler(v, "offboard"),
                      log_interval_s=self.config.log_interval_s, packer=pack_v2)
        if p.api_link == "tcp":
            port = p.tcp_base_port + i if p.tcp_base_port else 0
            ep = await StreamEndpoint.from_url(TcpUrl("tcpin", p.bind_host, port), **common)
            self.api_urls.append(f"tcpout://{p.bind_host}:{ep.local_address[1]}")
            return ep
        if p.api_link == "serial":
            link = str(Path(p.serial_dir) / f"vehicle{v.sysid}") if p.serial_dir else None
            ep = await StreamEndpoint.open_pty(baud=p.serial_baud, link_path=link, **common)
            self.api_urls.append(f"serial://{link or ep.device}:{p.serial_baud}")
            return ep
        lp = p.local_port_base + i if p.local_port_base else 0
        remote = (p.host, p.base_port + i)
        cfg = self.config
        if cfg.radio_out is not None or cfg.radio_in is not None:  # the radio sits between vehicle and client
            proxy = await RadioProxy.start((p.bind_host, 0), remote, up=cfg.radio_out or RadioProfile(),
                                           down=cfg.radio_in or RadioProfile(),
                                           rng=cfg.scenario.rng(f"radio{i}"))
            self.radios.append(proxy)
            remote = proxy.listen_address
        ep = await MavlinkEndpoint.open((p.bind_host, lp), remote=remote, learn_remote="never", **common)
        self.api_urls.append(f"udpin://{p.host}:{p.base_port + i}")
        return ep

    @property
    def tick_s(self) -> float:
        """Simulated seconds per loop iteration: 1/tick_hz, but at least MIN_WALL_TICK_S of wall time
        (timer resolution), so at ``--speed`` > 5 streams faster than 1/tick are decimated."""
        base = 1.0 / self.config.tick_hz
        return base if self.free_running else max(base, self.config.speed * MIN_WALL_TICK_S)

    def _scheduler(self, rates: dict[int, float], i: int,
                   data_rate_bytes_s: float | None = None) -> StreamScheduler:
        tm = self.config.timing
        return StreamScheduler(
            rates,
            data_start_s=tm.first_local_position_s,
            heartbeat_start_s=tm.first_heartbeat_s,
            tick_s=self.tick_s,
            phase_frac=(i * _GOLDEN) % 1.0,
            data_rate_bytes_s=data_rate_bytes_s,
        )

    def _handler(self, v: SimVehicle, link_name: str):
        def on_message(msg, addr) -> None:
            link = next(lk for lk in v.links if lk.name == link_name)
            t = self.sim_now()
            link.heard(addr, t)
            link.reply_to = addr
            try:
                v.handle(msg, link, t)
            finally:
                link.reply_to = None

        return on_message

    def stop(self) -> None:
        """Ask the loop to stop (safe from a signal handler); :meth:`wait` returns once it did."""
        if self._stop is not None:
            self._stop.set()

    async def wait(self) -> RunnerStats:
        """Wait until the loop ends (stop() or duration) and the sockets are closed."""
        if self._task is not None:
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
        return self.stats

    async def run(self) -> RunnerStats:
        """start() + wait()."""
        await self.start()
        return await self.wait()

    async def __aenter__(self) -> SimRunner:
        await self.start()
        return self

    async def __aexit__(self, *exc) -> None:
        self.stop()
        await self.wait()

    def install_signal_handlers(self) -> None:
        """SIGINT / SIGTERM -> stop() (CLI use; no-op where the loop cannot install them)."""
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
                loop.add_signal_handler(sig, self.stop)

    def _close_all(self) -> None:
        for ep in self._endpoints:
            ep.close()
        for radio in self.radios:
            radio.close()
        self.world.close()

    # ---- main loop ----------------------------------------------------------------------------
    async def _run(self) -> None:
        cfg = self.config
        tick_s = self.tick_s
        phys_dt = 1.0 / cfg.scenario.physics.rate_hz
        wall_start = time.perf_counter()
        last_status = wall_start
        next_tick = 0.0
        try:
            while not self._stop.is_set():
                t = self.sim_now()
                steps = 0
                while self._t_phys + phys_dt <= t + 1e-9:
                    self._physics_step(phys_dt)
                    steps += 1
                    if steps > 500:  # far behind: drop simulated time rather than spiral
                        self._wall0 += (t - self._t_phys) / cfg.speed if not self.free_running else 0.0
                        t = self._t_phys
                        break
                self._tick += 1
                self.stats.ticks += 1
                # the state only changes in a physics step that ran: lat/lon, snapshot once per such step
                self.geo.update(self.fleet.version, self.fleet.reported_pos_ned_m())
                self.snap.update(self.fleet.version, self.fleet)
                self.fleet_streams.begin_tick(t)
                emit_fleet_telemetry(self.vehicles, self.fleet_streams, t)
                self._world(t)
                if cfg.duration_s is not None and t >= cfg.duration_s:
                    break
                if self._status is not None and time.perf_counter() - last_status >= 1.0:
                    last_status = time.perf_counter()
                    self._status(self.status_line())
                next_tick += tick_s
                if next_tick < t:
                    next_tick = t + tick_s
                if self.free_running:
                    self._t_free = next_tick
                    await asyncio.sleep(0)
                else:
                    await asyncio.sleep(max(0.0, (next_tick - self.sim_now()) / cfg.speed))
        finally:
            self.stats.wall_time_s = time.perf_counter() - wall_start
            self.stats.sim_time_s = self.sim_now()
            self._collect_stats()
            self._close_all()

    def _physics_step(self, dt: float) -> None:
        f = self.fleet
        f.step(dt)
        self._t_phys += dt
        self.stats.physics_steps += 1
        speed = np.hypot(f.vel_ned_m_s[:, 0], f.vel_ned_m_s[:, 1])
        self.battery.step(dt, f.motors_on, speed)
        t = self._t_phys
        started = self.target.started
        for v in self.vehicles:
            v.autopilot.tick(t)
            if not started and v.autopilot.nav == OFFBOARD:
                self.target.start(t)
                started = True

    def _world(self, t: float) -> None:
        sc = self.config.scenario
        need_target = self._target_ep is not None and t >= self._next_target
        cam_due = [g for g, nt in enumerate(self._next_camera) if t >= nt] if self.camera is not None else []
        need_render = self.camera is not None and self.world.render_due(t)
        if not (need_target or cam_due or need_render):
            return
        st = self.world.update_target(t)
        if need_render:
            f = self.fleet
            self.world.render_and_send(
                self._system_ids_arr, f.pos_ned_m, f.gimbal_yaw_rad, f.gimbal_pitch_rad, int(t * 1e6)
            )
        period = 1.0 / sc.camera.rate_hz
        for g in cam_due:
            # camera frames of vehicle group g (groups are staggered over one frame period)
            self._next_camera[g] = max(self._next_camera[g] + period, t)
            idx = self._camera_groups[g]
            f = self.fleet
            dets = self.camera.observe(
                t,
                self._system_ids_arr[idx],
                f.pos_ned_m[idx],
                f.gimbal_yaw_rad[idx],
                f.gimbal_pitch_rad[idx],
                st.pos_ned_m,
                st.heading_rad,
                st.t_motion_s,
            )
            for v, det in zip([self.vehicles[k] for k in idx], dets, strict=True):
                if det is None or not v.camera_tracking:
                    continue
                msg = tracking_message(det)
                for link in v.links:
                    if link.camera_detections:
                        link.endpoint.queue(msg, v.sysid, COMP_CAMERA)
                        link.endpoint.flush(link.peers(t), v.output_delay_s)
        if need_target:
            self._next_target = max(self._next_target + 1.0 / self.config.target_rate_hz, t)
            self._target_system.send(self._target_ep, self.target.system_id, st, t)

    def _collect_stats(self) -> None:
        s = self.stats
        s.on_time = s.late = s.skipped = s.messages_out = s.messages_in = 0
        s.faults = Counter()
        for v in self.vehicles:
            for link in v.links:
                st = link.scheduler.stats
                s.on_time += st.on_time
                s.late += st.late
                s.skipped += st.skipped
            s.faults.update(v.faults.counts)
        for ep in self._endpoints:
            s.messages_out += ep.stats.messages_out
            s.messages_in += ep.stats.messages_in
            s.faults.update(ep.faults)

    def status_line(self) -> str:
        """One line: simulated time, modes, armed count, telemetry on time, traffic."""
        self._collect_stats()
        modes = Counter(v.autopilot.mode_name for v in self.vehicles)
        armed = sum(v.autopilot.armed for v in self.vehicles)
        s = self.stats
        mode_s = " ".join(f"{k}:{n}" for k, n in sorted(modes.items()))
        return (
            f"t={self.sim_now():7.1f}s  vehicles={self.n} armed={armed}  {mode_s}  "
            f"on-time={100 * s.fraction_on_time:5.1f}%  tx={s.messages_out} rx={s.messages_in} "
            f"faults={sum(s.faults.values())}"
        )

    def bound_addresses(self) -> list[tuple[str, int]]:
        """Every local UDP address the emulator listens on (vehicle links and the target system)."""
        return [ep.local_address for ep in self._endpoints]

    def endpoint_addresses(self) -> list[dict[str, tuple[str, int]]]:
        """Per vehicle: the bound local address of each link (after start())."""
        return [{lk.name: lk.endpoint.local_address for lk in v.links} for v in self.vehicles]


async def run_emulator(
    config: RunnerConfig, *, status: Callable[[str], None] | None = None, signals: bool = True,
    on_started: Callable[[SimRunner], None] | None = None,
) -> RunnerStats:
    """Run until SIGINT/SIGTERM or ``duration_s``; the CLI's entry point (``on_started`` is called
    once every socket and device is open, e.g. to print where each vehicle is reached)."""
    runner = SimRunner(config, status=status)
    await runner.start()
    if on_started is not None:
        on_started(runner)
    if signals:
        runner.install_signal_handlers()
    return await runner.wait()
