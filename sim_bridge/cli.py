"""``sim-bridge`` command line: ``sim-bridge run [--scenario NAME|PATH] [--vehicles N] [--speed F] ...``."""

from __future__ import annotations

import argparse
import asyncio
import logging
import math
import sys

from swarm_ctl.errors import SwarmCtlError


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
    run.add_argument("--no-status", action="store_true", help="no live status line")
    run.add_argument("-v", "--verbose", action="count", default=0)
    from sim_bridge.bridge.camera_bridge import (
        add_camera_subcommand,  # WORLD's bridge mode: ``sim-bridge camera ...``
    )

    add_camera_subcommand(sub)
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
        "--px4-dir", default=None, help="PX4 SITL build (default: $PX4_SITL_DIR, ../shared/px4-sitl)"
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
        ),
        camera_on_gcs=args.camera_on_gcs,
        streams=args.streams,
    )
    tty = sys.stderr.isatty() and not args.no_status

    def status(line: str) -> None:
        sys.stderr.write("\r" + line[:200] + "\x1b[K")
        sys.stderr.flush()

    stats = asyncio.run(run_emulator(cfg, status=status if tty else None))
    if tty:
        sys.stderr.write("\n")
    rate = stats.sim_time_s / stats.wall_time_s if stats.wall_time_s > 0 else math.nan
    print(
        f"sim-bridge: {stats.sim_time_s:.1f} s simulated in {stats.wall_time_s:.1f} s ({rate:.2f}x), "
        f"{stats.messages_out} messages sent, {100 * stats.fraction_on_time:.1f}% on time, "
        f"faults {dict(stats.faults)}"
    )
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
