"""``swarm-ctl agent run``: one vehicle's agent as an on-board service (thin: parse, narrow, run).

Runs the agent of vehicle ``--vehicle N`` (its system id) of a mission file in the foreground: the
same mission file (and the same mission key) on every drone, each service naming its own vehicle.
It connects to its flight controller, joins the swarm bus, reports its status there and waits for
the ground's start (``start: ground``, the default here; ``--start immediate`` or ``start:
immediate`` in the file flies at once); SIGTERM (``systemctl stop``) or SIGINT ends it with the end
action, a second one abandons it. Exit codes as ``mission start``: 0 ended well (landed / holding),
1 failed, 2 bad config or usage, 3 the vehicle's endpoint is taken by another mission.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from swarm_ctl.agent.cli_mission import EXIT_USAGE, load_mission_config, run_foreground
from swarm_ctl.agent.control_socket import MissionError, MissionPaths, runtime_dir
from swarm_ctl.config import MissionConfig, validate
from swarm_ctl.errors import ConfigError
from swarm_ctl.wire.signing import load_key


def add_agent_subcommands(subparsers) -> argparse.ArgumentParser:
    """Add ``agent run`` to an argparse ``subparsers`` object; returns the parser."""
    agent = subparsers.add_parser("agent", help="one vehicle's agent as an on-board service (docs/GROUND.md)")
    asub = agent.add_subparsers(dest="agent_command", required=True)
    run = asub.add_parser("run", help="run vehicle N's agent in the foreground until it ends or SIGTERM")
    run.add_argument("--config", type=Path, required=True, help="the mission YAML (the same on every drone)")
    run.add_argument("--vehicle", type=int, required=True, metavar="N",
                     help="this drone's system id (one of the mission's vehicles[].system_id)")
    run.add_argument("--start", choices=("ground", "immediate"), default=None,
                     help="wait for the ground's start (default unless the file says start: immediate) "
                          "or fly at once")
    run.add_argument("--name", default=None, help="local control-socket name (default agent<N>)")
    run.add_argument("--runtime-dir", default=None, help="control socket / PID dir (as mission start)")
    run.add_argument("--log-dir", default=None, help="per-step logs directory (overrides log_dir)")
    run.add_argument("--bus-interface", default=None, metavar="ADDR",
                     help="this drone's address on the bus network (overrides bus.interface)")
    run.add_argument("--bus-key-file", default=None, help="mission key file (overrides bus.signing)")
    run.add_argument("--bus-key-env", default=None, metavar="VAR",
                     help="environment variable holding the mission key (overrides bus.signing)")
    return agent


def _err(msg: str) -> None:
    print(f"swarm-ctl agent: {msg}", file=sys.stderr)


def one_vehicle_config(cfg: MissionConfig, system_id: int, start: str | None, source: str) -> MissionConfig:
    """``cfg`` narrowed to the vehicle with ``system_id``, with its start mode (default ``ground``)."""
    ids = [v.system_id for v in cfg.vehicles]
    if system_id not in ids:
        raise ConfigError("--vehicle", f"system id {system_id} is not one of {source}'s vehicles "
                                       f"(system ids {', '.join(map(str, ids))})")
    data = cfg.model_dump()
    data["vehicles"] = [v for v in data["vehicles"] if v["system_id"] == system_id]
    data["start"] = start or cfg.start or "ground"
    return validate(MissionConfig, data, source=source)


def run(args: argparse.Namespace) -> int:
    if args.agent_command != "run":
        _err(f"unknown agent command {args.agent_command!r}")
        return EXIT_USAGE
    for attr in ("vehicles", "bus_port", "bus_group", "link", "link_signing"):
        setattr(args, attr, getattr(args, attr, None))
    try:
        cfg = one_vehicle_config(load_mission_config(args), args.vehicle, args.start, str(args.config))
        load_key(cfg.bus.signing.key_file, cfg.bus.signing.key_env)  # fail now (exit 2), not in flight
        name = args.name or f"agent{args.vehicle}"
        paths = MissionPaths(runtime_dir(cfg.runtime_dir), name)
    except (ConfigError, MissionError) as exc:
        _err(str(exc))
        return EXIT_USAGE
    return run_foreground(cfg, name, paths, _err)
