"""``sim-bridge`` command line: ``sim-bridge run [--scenario NAME|PATH] [--vehicles N] [--speed F] ...``,
``sim-bridge camera ...`` (the camera bridge, :mod:`sim_bridge.bridge.camera_bridge`) and
``sim-bridge px4 ...`` (real PX4 SITL, :mod:`sim_bridge.px4_sitl`)."""

from __future__ import annotations

import argparse
import asyncio
import logging
import math
import sys
from typing import TYPE_CHECKING

from swarm_ctl.errors import SwarmCtlError

if TYPE_CHECKING:  # pragma: no cover
    from sim_bridge.bridge.camera_bridge import CameraBridge


def _positive(text: str) -> float:
    v = float(text)
    if not v > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return v


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sim-bridge", description="PX4-compatible MAVLink vehicle emulator")
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run N emulated PX4 vehicles, the target and the synthetic camera")
    run.add_argument(
        "--scenario",
        default="px4_sitl",
        help="name in configs/ or a YAML path (default: px4_sitl = on the ground, disarmed, like PX4 SITL)",
    )
    run.add_argument("--vehicles", type=int, default=None, help="override the number of vehicles")
    run.add_argument(
        "--speed", type=_positive, default=1.0, help="simulated seconds per wall second ('inf': free-run)"
    )
    run.add_argument(
        "--duration", type=_positive, default=None, help="stop after this many simulated seconds"
    )
    run.add_argument("--base-port", type=int, default=14540, help="offboard link remote port of vehicle 0")
    run.add_argument("--gcs-port", type=int, default=14550, help="GCS port (0: no GCS link)")
    run.add_argument(
        "--local-port-base", type=int, default=14580, help="offboard local port of vehicle 0 (0: ephemeral)"
    )
    run.add_argument(
        "--gcs-local-port-base", type=int, default=18570, help="GCS local port of vehicle 0 (0: ephemeral)"
    )
    run.add_argument("--host", default="127.0.0.1", help="where clients listen")
    run.add_argument(
        "--bind-host", default="127.0.0.1", help="local address to bind (0.0.0.0 for other machines)"
    )
    run.add_argument("--seed", type=int, default=None, help="override the scenario seed")
    run.add_argument(
        "--camera-on-gcs", action="store_true", help="also send camera detections on the GCS link"
    )
    run.add_argument(
        "--streams",
        choices=("px4", "lean"),
        default="px4",
        help="default telemetry: px4 = PX4 SITL's stream set, lean = half the messages (100+ vehicles)",
    )
    run.add_argument("--api-link", choices=("udp", "tcp", "serial"), default="udp",
                     help="how each vehicle's offboard-API link is reached: udp (PX4 SITL's ports), tcp "
                          "(vehicle i listens on --tcp-base-port + i), serial (a pty per vehicle, "
                          "as a flight controller's UART; the device names are printed)")
    run.add_argument("--tcp-base-port", type=int, default=5760, help="TCP port of vehicle 0 (--api-link tcp)")
    run.add_argument("--serial-dir", default=None,
                     help="directory for stable links DIR/vehicle<sysid> to the ptys (--api-link serial)")
    run.add_argument("--radio", default=None, metavar="SPEC",
                     help="impair every vehicle's UDP offboard-API link both ways like a radio: "
                          "loss=0.15,delay_ms=80,jitter_ms=40,baud=57600,buffer=4096 (any subset)")
    run.add_argument("--data-rate", type=float, default=None, metavar="B_S",
                     help="bytes/s each vehicle's offboard-API link may send, as PX4's 'mavlink start -r' "
                          "(a 57600-baud radio: 5760): its streams are scaled down to fit")
    run.add_argument("--radio-out", default=None, metavar="SPEC", help="only what the vehicles send")
    run.add_argument("--radio-in", default=None, metavar="SPEC", help="only what reaches the vehicles")
    run.add_argument("--no-status", action="store_true", help="no live status line")
    run.add_argument("-v", "--verbose", action="count", default=0)
    add_camera_subcommand(sub)  # WORLD's bridge mode: ``sim-bridge camera ...``
    px4 = sub.add_parser("px4", help="run real PX4 SITL instances (SIH) in the foreground until Ctrl-C")
    px4.add_argument("instances", type=int, nargs="*", help="instance numbers (default: the first free)")
    px4.add_argument("-n", "--count", type=int, default=3, help="how many, when no numbers are given")
    px4.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="PX4 parameter set at boot (repeatable), e.g. MNT_MODE_IN=4",
    )
    px4.add_argument(
        "--px4-dir", default=None, help="PX4 SITL build (default: $PX4_SITL_DIR)"
    )
    px4.add_argument("-v", "--verbose", action="count", default=0)
    px4.set_defaults(func=_px4)
    return parser


def _scenario(args):
    from sim_bridge.scenario import resolve_scenario, with_vehicle_count
    from swarm_ctl.config import validate

    sc = resolve_scenario(args.scenario)
    if args.vehicles is not None:
        listed = len(sc.vehicles.items)
        if listed:
            # the benchmark scenarios place their vehicles on purpose: say what --vehicles does to them
            logging.getLogger("sim_bridge").warning(
                "--vehicles %d replaces the %d vehicle(s) the scenario lists (positions, ids) by %d in its "
                "generated '%s' layout; omit --vehicles to fly the scenario's own",
                args.vehicles, listed, args.vehicles, sc.vehicles.layout)
        sc = with_vehicle_count(sc, args.vehicles)
    if args.seed is not None:
        data = sc.model_dump()
        data["seed"] = args.seed
        sc = validate(type(sc), data, source="--seed")
    return sc


def _data_rate(value: float | None) -> float | None:
    if value is not None and not (math.isfinite(value) and value > 0):
        raise SystemExit(f"sim-bridge run: --data-rate must be a positive number of bytes/s, got {value!r}")
    return value


def _radio(spec: str | None):
    from sim_bridge.radio import RadioProfile

    return None if spec is None else RadioProfile.parse(spec)


def _run(args) -> int:
    from sim_bridge.ports import PortPlan
    from sim_bridge.runner import RunnerConfig, run_emulator

    sc = _scenario(args)
    cfg = RunnerConfig(
        scenario=sc,
        speed=args.speed,
        duration_s=args.duration,
        ports=PortPlan(
            host=args.host,
            bind_host=args.bind_host,
            base_port=args.base_port,
            gcs_port=args.gcs_port,
            local_port_base=args.local_port_base,
            gcs_local_port_base=args.gcs_local_port_base,
            api_link=args.api_link,
            tcp_base_port=args.tcp_base_port,
            serial_dir=args.serial_dir,
        ),
        camera_on_gcs=args.camera_on_gcs,
        streams=args.streams,
        radio_out=_radio(args.radio_out or args.radio),
        radio_in=_radio(args.radio_in or args.radio),
        api_data_rate_bytes_s=_data_rate(args.data_rate),
    )
    tty = sys.stderr.isatty() and not args.no_status

    def status(line: str) -> None:
        sys.stderr.write("\r" + line[:200] + "\x1b[K")
        sys.stderr.flush()

    radios: list = []

    def started(runner) -> None:
        radios.extend(zip(runner.system_ids, runner.radios, strict=False))
        if args.api_link != "udp":  # the UDP layout is PX4 SITL's; others must be told where to connect
            for sysid, url in zip(runner.system_ids, runner.api_urls, strict=True):
                print(f"sim-bridge: vehicle {sysid}: {url}", flush=True)

    stats = asyncio.run(run_emulator(cfg, status=status if tty else None, on_started=started))
    if tty:
        sys.stderr.write("\n")
    rate = stats.sim_time_s / stats.wall_time_s if stats.wall_time_s > 0 else math.nan
    print(
        f"sim-bridge: {stats.sim_time_s:.1f} s simulated in {stats.wall_time_s:.1f} s ({rate:.2f}x), "
        f"{stats.messages_out} messages sent, {100 * stats.fraction_on_time:.1f}% on time, "
        f"faults {dict(stats.faults)}"
    )
    for sysid, radio in radios:  # what each vehicle's radio carried, per direction (wall-clock rates)
        print(f"sim-bridge: radio {sysid} out: {radio.up.stats.summary(stats.wall_time_s)}")
        print(f"sim-bridge: radio {sysid} in: {radio.down.stats.summary(stats.wall_time_s)}")
    return 0


def _px4(args) -> int:
    import signal
    import time

    from sim_bridge.px4_sitl import Px4Sitl

    params = {}
    for item in args.param:
        name, sep, value = item.partition("=")
        if not sep or not name:
            raise SystemExit(f"sim-bridge px4: --param wants NAME=VALUE, got {item!r}")
        params[name.strip().upper()] = value.strip()
    with Px4Sitl(args.px4_dir) as sitl:
        ports = sitl.start(
            None if args.instances else args.count, instances=args.instances or None, params=params
        )
        for p in ports:
            print(
                f"PX4 instance {p.instance}: sysid {p.system_id}, API udp 127.0.0.1:{p.api_local} -> "
                f"{p.api_remote}, GCS {p.gcs_local} -> {p.gcs_remote}, gimbal {p.gimbal_local} -> "
                f"{p.gimbal_remote}, log {sitl.log_path(p.instance)}",
                flush=True,
            )
        signal.signal(signal.SIGTERM, lambda *_: (_ for _ in ()).throw(KeyboardInterrupt()))
        try:
            while all(r.proc.poll() is None for r in sitl.running.values()):
                time.sleep(0.5)
            print("sim-bridge px4: an instance exited", file=sys.stderr)
            return 1
        except KeyboardInterrupt:
            return 0


def add_camera_subcommand(subparsers) -> argparse.ArgumentParser:
    """Add ``camera`` to an argparse sub-parser set; ``run_bridge(args)`` runs it."""
    p = subparsers.add_parser(
        "camera", help="synthetic camera + target for external autopilots (bridge mode)"
    )
    p.add_argument(
        "--scenario", default=None, help="scenario name in configs/ or a YAML path (default: paper)"
    )
    p.add_argument(
        "--telemetry",
        action="append",
        default=[],
        metavar="URL",
        help="MAVLink telemetry source, e.g. udpin://127.0.0.1:14550 (repeatable)",
    )
    p.add_argument(
        "--telemetry-base-port",
        type=int,
        default=None,
        help="listen on udpin://127.0.0.1:PORT+i for i < --vehicles (PX4 SITL onboard link: 14030)",
    )
    p.add_argument("--vehicles", type=int, default=None, help="number of vehicles (default: the scenario's)")
    p.add_argument(
        "--px4-instance",
        action="append",
        default=[],
        metavar="I[,J…]",
        help="PX4 SITL instance(s) to attach to: telemetry and camera out on the payload link "
        "(udpout://127.0.0.1:14280+i, PX4 forwards the camera to its API link), the gimbal device on the "
        "gimbal link (13030+i), system id i+1; repeatable or comma-separated",
    )
    p.add_argument(
        "--gimbal-device",
        action="store_true",
        help="be each vehicle's MAVLink gimbal device (PX4 with MNT_MODE_IN=4 MNT_MODE_OUT=2) and look "
        "through it; without it the camera is a levelled fixed mount at vehicles.gimbal_pitch_deg. The "
        "device needs its own link to the autopilot: --px4-instance gives it one, --gimbal-base-port too",
    )
    p.add_argument(
        "--gimbal-base-port",
        type=int,
        default=None,
        help="with --gimbal-device and --telemetry/--telemetry-base-port: vehicle i's gimbal device talks "
        "to udpout://127.0.0.1:PORT+i (PX4 SITL's gimbal link: 13030)",
    )
    p.add_argument("--agent-host", default="127.0.0.1")
    p.add_argument(
        "--agent-base-port",
        type=int,
        default=14540,
        help="camera messages of system id s go to agent-base-port + s - 1 (with --camera-out agent)",
    )
    p.add_argument("--camera-out", choices=("agent", "autopilot"), default=None,
                   help="default: autopilot with --px4-instance, else agent")
    p.add_argument("--target-out", default="udpout://127.0.0.1:14550", help="where the target system is sent")
    p.add_argument("--pose", choices=("auto", "local"), default="auto")
    p.add_argument("--speed", type=float, default=1.0, help="bridge clock factor (match the autopilots')")
    p.add_argument("--duration", type=float, default=None, help="stop after S seconds of bridge time")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("-v", "--verbose", action="count", default=0)
    p.set_defaults(func=run_bridge)
    return p


class BridgeArgsError(ValueError):
    """A combination of ``sim-bridge camera`` options that cannot work (the message says why)."""


def _gimbal_links(args, n_telemetry: int) -> dict[int, str]:
    """The gimbal device's own link of each ``--telemetry`` vehicle (system id i+1 → gimbal base + i).

    A gimbal device must not share the telemetry (payload) link: PX4's payload link is budgeted at
    4 kB/s, and the device's 50 Hz GIMBAL_DEVICE_ATTITUDE_STATUS plus the manager's set-points do not
    fit beside the camera's messages — measured on PX4 SITL, the swarm's centring fell from
    0.005 / 0.012 (own gimbal link) to 0.10 / 0.13 (median / p95). So that combination is refused."""
    if args.gimbal_base_port is not None and not args.gimbal_device:
        raise BridgeArgsError("--gimbal-base-port is the gimbal device's link: it needs --gimbal-device")
    if not (args.gimbal_device and n_telemetry):
        return {}
    if args.gimbal_base_port is None:
        raise BridgeArgsError(
            "--gimbal-device with --telemetry/--telemetry-base-port needs the gimbal device's own link: "
            "add --gimbal-base-port PORT (PX4 SITL: 13030, vehicle i on PORT+i) or attach with "
            "--px4-instance, which gives the device PX4's gimbal link. Over the telemetry link (PX4's "
            "4 kB/s payload link) the device's attitude stream does not fit and centring falls ≈ 10×")
    if not 1 <= args.gimbal_base_port <= 65535 - n_telemetry:
        raise BridgeArgsError(f"--gimbal-base-port {args.gimbal_base_port}: not a UDP port range for "
                              f"{n_telemetry} vehicle(s)")
    return {i + 1: f"udpout://127.0.0.1:{args.gimbal_base_port + i}" for i in range(n_telemetry)}


def _bridge_from_args(args) -> CameraBridge:
    from sim_bridge.bridge.camera_bridge import CameraBridge
    from sim_bridge.ports import Px4Ports
    from sim_bridge.scenario import Scenario, resolve_scenario
    from swarm_ctl.config import validate

    sc = resolve_scenario(args.scenario)
    if args.seed is not None:
        sc = validate(Scenario, {**sc.model_dump(), "seed": args.seed}, source="--seed")
    urls = list(args.telemetry)
    n = args.vehicles if args.vehicles is not None else sc.vehicles.n
    if args.telemetry_base_port is not None:
        urls += [f"udpin://127.0.0.1:{args.telemetry_base_port + i}" for i in range(n)]
    instances = [int(x) for arg in args.px4_instance for x in str(arg).split(",") if x.strip()]
    greet = list(range(1, len(urls) + 1))
    gimbal_urls: dict[int, str] = _gimbal_links(args, len(urls))
    for i in instances:  # telemetry + camera out on the payload link, the gimbal device on the gimbal link
        urls.append(f"udpout://127.0.0.1:{Px4Ports(i).payload_local}")
        greet.append(Px4Ports(i).system_id)
        if args.gimbal_device:
            gimbal_urls[Px4Ports(i).system_id] = f"udpout://127.0.0.1:{Px4Ports(i).gimbal_local}"
    if not urls:
        urls = ["udpin://127.0.0.1:14030"]
        greet = [1]
    camera_out = args.camera_out or ("autopilot" if instances else "agent")
    return CameraBridge(
        sc,
        telemetry_urls=urls,
        greet_system_ids=greet,
        gimbal_device=args.gimbal_device,
        gimbal_urls=gimbal_urls,
        agent_host=args.agent_host,
        agent_base_port=args.agent_base_port,
        camera_out=camera_out,
        target_url=args.target_out or None,
        pose=args.pose,
        speed=args.speed,
    )


def run_bridge(args) -> int:
    """Entry point of ``sim-bridge camera`` (owns the event loop; SIGINT/SIGTERM stop cleanly)."""
    import contextlib
    import signal
    import time

    try:
        bridge = _bridge_from_args(args)
    except BridgeArgsError as exc:
        print(f"sim-bridge camera: {exc}", file=sys.stderr)
        return 2

    async def main() -> None:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(NotImplementedError, RuntimeError):
                loop.add_signal_handler(sig, stop.set)
        await bridge.start()
        t0 = time.monotonic()
        await bridge.run(args.duration, stop)
        logging.getLogger("sim_bridge.bridge.camera_bridge").info(
            "camera bridge: %.1f s, detections sent %s",
            time.monotonic() - t0,
            {s: v.sent for s, v in bridge.vehicles.items()},
        )

    asyncio.run(main())
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.WARNING - 10 * min(args.verbose, 2),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    try:
        if args.command == "run":
            return _run(args)
        if hasattr(args, "func"):
            return int(args.func(args) or 0)
    except SwarmCtlError as exc:
        print(f"sim-bridge: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    parser.error(f"unknown command {args.command}")
    return 2


if __name__ == "__main__":
    sys.exit(main())
