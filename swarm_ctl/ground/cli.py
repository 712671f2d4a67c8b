"""``swarm-ctl ground start | status | stop | land | rtl | hold | watch`` (thin: parse, load, talk).

Every subcommand reads the mission file (``--config``: the bus, the mission key, the vehicles'
system ids), joins the bus as a ground station (system ``--system-id``, default 255) and sends
the GCS HEARTBEAT while it runs. ``--vehicle N`` (repeatable) addresses those vehicles, else every
vehicle of the mission file.

* ``start | stop | land | rtl | hold``: the command to each vehicle, its ACK per vehicle (resent
  every ``--retry-s`` until ``--timeout-s``); exit 0 when every vehicle accepted, 1 otherwise (a
  refusal or "no acknowledgement from vehicle N" is printed per vehicle).
* ``status``: listens ``--listen-s`` and prints every agent's report; exit 0 when every addressed
  vehicle was heard, 1 otherwise.
* ``watch``: the status every ``--period-s`` until SIGINT / SIGTERM (or ``--duration-s``): keep it
  running while the agents have ``failsafe.ground_lost_s`` set — its heartbeat is the ground's presence.

Exit code 2: bad config or usage.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import signal
import sys
import time
from pathlib import Path

from swarm_ctl.agent.cli_mission import EXIT_FAIL, EXIT_OK, EXIT_USAGE, load_mission_config, run_event_loop
from swarm_ctl.bus.ground import ACTIONS, GROUND_SYSTEM_ID
from swarm_ctl.config import MissionConfig
from swarm_ctl.errors import ConfigError
from swarm_ctl.ground.station import GroundStation
from swarm_ctl.ground.view import outcome_dict, outcome_lines, status_dict, status_lines

_HELP = {"start": "start the mission (MAV_CMD_MISSION_START)",
         "stop": "end the mission: each agent's end action (MAV_CMD_DO_LAND_START)",
         "land": "land now (MAV_CMD_NAV_LAND)", "rtl": "return to launch now (MAV_CMD_NAV_RETURN_TO_LAUNCH)",
         "hold": "hold now (MAV_CMD_DO_PAUSE_CONTINUE, pause)"}


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", type=Path, required=True, help="the mission YAML (bus, key, vehicles)")
    p.add_argument("--vehicle", type=int, action="append", default=None, metavar="N",
                   help="address vehicle N (system id; repeatable; default: every vehicle of the mission)")
    p.add_argument("--system-id", type=int, default=GROUND_SYSTEM_ID,
                   help="the ground station's system id (default %(default)s)")
    p.add_argument("--bus-interface", default=None, metavar="ADDR",
                   help="this machine's address on the bus network (overrides bus.interface)")
    p.add_argument("--bus-port", type=int, default=None, help="overrides bus.port")
    p.add_argument("--bus-group", default=None, help="overrides bus.group")
    p.add_argument("--bus-key-file", default=None, help="mission key file (overrides bus.signing)")
    p.add_argument("--bus-key-env", default=None, metavar="VAR", help="variable holding the mission key")
    p.add_argument("--json", action="store_true", help="machine-readable output")


def add_ground_subcommands(subparsers) -> argparse.ArgumentParser:
    ground = subparsers.add_parser("ground", help="command and watch the swarm over the signed bus "
                                                  "(docs/GROUND.md)")
    gsub = ground.add_subparsers(dest="ground_command", required=True)
    for action in ACTIONS:
        p = gsub.add_parser(action, help=_HELP[action])
        _common(p)
        p.add_argument("--timeout-s", type=float, default=5.0, help="wait this long for the ACKs")
        p.add_argument("--retry-s", type=float, default=0.5, help="resend to the silent ones this often")
    status = gsub.add_parser("status", help="every agent's status (phase, modes, link, bus, target lock, "
                                            "rejections)")
    _common(status)
    status.add_argument("--listen-s", type=float, default=1.5, help="listen this long (reports come at 1 Hz)")
    watch = gsub.add_parser("watch", help="the ground's presence (heartbeat) and the status, until stopped")
    _common(watch)
    watch.add_argument("--period-s", type=float, default=2.0, help="print the status this often")
    watch.add_argument("--duration-s", type=float, default=None, help="stop after this long")
    return ground


def _err(msg: str) -> None:
    print(f"swarm-ctl ground: {msg}", file=sys.stderr)


def _load(args: argparse.Namespace) -> tuple[MissionConfig, list[int]]:
    for attr in ("vehicles", "log_dir", "runtime_dir", "link", "link_signing"):
        setattr(args, attr, getattr(args, attr, None))
    cfg = load_mission_config(args)
    ids = [v.system_id for v in cfg.vehicles]
    targets = args.vehicle or ids
    for t in targets:
        if not 1 <= t <= 254:
            raise ConfigError("--vehicle", f"a system id is 1..254, got {t}")
    if not 1 <= args.system_id <= 255 or args.system_id in ids:
        raise ConfigError("--system-id", f"{args.system_id} must be in 1..255 and not a vehicle's")
    return cfg, targets


def _print(args: argparse.Namespace, res: dict, lines: list[str]) -> None:
    print(json.dumps(res) if args.json else "\n".join(lines), flush=True)


async def _status(station: GroundStation, targets: list[int]) -> dict:
    return status_dict(station.reports, targets, time.monotonic(), station.hub.security_report())


async def _run(args: argparse.Namespace, cfg: MissionConfig, targets: list[int]) -> int:
    cmd = args.ground_command
    async with GroundStation(cfg.bus, args.system_id) as station:
        if cmd in ACTIONS:
            outcomes = await station.command(cmd, targets, timeout_s=args.timeout_s, retry_s=args.retry_s)
            res = outcome_dict(cmd, outcomes, args.timeout_s)
            _print(args, res, outcome_lines(res))
            return EXIT_OK if res["ok"] else EXIT_FAIL
        if cmd == "status":
            await station.listen(args.listen_s)
            st = await _status(station, targets)
            _print(args, st, status_lines(st))
            return EXIT_OK if st["ok"] else EXIT_FAIL
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(NotImplementedError, RuntimeError):
                loop.add_signal_handler(sig, stop.set)
        end = None if args.duration_s is None else loop.time() + args.duration_s
        while not stop.is_set() and (end is None or loop.time() < end):
            wait_s = args.period_s if end is None else max(0.0, min(args.period_s, end - loop.time()))
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(wait_s):
                    await stop.wait()
            st = await _status(station, targets)
            _print(args, st, [time.strftime("%H:%M:%S"), *status_lines(st)])
        return EXIT_OK


def run(args: argparse.Namespace) -> int:
    try:
        cfg, targets = _load(args)
        if args.ground_command in ACTIONS and not (args.timeout_s > 0 and args.retry_s > 0):
            raise ConfigError("--timeout-s/--retry-s", "must be > 0")
        return run_event_loop(_run(args, cfg, targets))
    except ConfigError as exc:
        _err(str(exc))
        return EXIT_USAGE
