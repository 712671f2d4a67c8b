"""``swarm-ctl`` command line (thin: parses arguments, configures logging, calls the library)."""

from __future__ import annotations

import argparse
import logging
import sys

from swarm_ctl.agent.cli_agent import add_agent_subcommands
from swarm_ctl.agent.cli_agent import run as run_agent
from swarm_ctl.agent.cli_mission import add_mission_subcommands
from swarm_ctl.agent.cli_mission import run as run_mission
from swarm_ctl.demo_cli import add_demo_arguments, run_demo
from swarm_ctl.ground.cli import add_ground_subcommands
from swarm_ctl.ground.cli import run as run_ground
from swarm_ctl.report.judge_cli import add_judge_subcommands, run_judge
from swarm_ctl.report.sweep_cli import add_arguments as add_sweep_arguments


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="swarm-ctl", description=__doc__)
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="fly the emulated swarm end to end (emulator + agents over MAVLink) "
                                       "and write runs/<stamp>/ (see docs/DEMO.md)")
    add_demo_arguments(demo)
    add_mission_subcommands(sub)
    add_agent_subcommands(sub)
    add_ground_subcommands(sub)
    sweep = sub.add_parser("sweep", help="N UAVs × seeds × target motions: the paper's Figs. 7–8 and a table "
                                         "(see docs/REPORT.md)")
    add_sweep_arguments(sweep)
    add_judge_subcommands(sub)
    keygen = sub.add_parser("keygen", help="write a new mission signing key (swarm bus + vehicle links) "
                                           "to PATH, owner-only (see docs/AGENT.md)")
    keygen.add_argument("path", help="key file to create (refused if it exists, unless --force)")
    keygen.add_argument("--force", action="store_true", help="overwrite an existing file")
    return parser


def run_keygen(args: argparse.Namespace) -> int:
    from swarm_ctl.wire.signing import key_id, write_key_file

    try:
        key = write_key_file(args.path, force=args.force)
    except FileExistsError:
        print(f"swarm-ctl keygen: {args.path} exists (use --force to replace it)", file=sys.stderr)
        return 1
    except OSError as exc:
        print(f"swarm-ctl keygen: cannot write {args.path}: {exc.strerror}", file=sys.stderr)
        return 1
    print(f"wrote a new signing key to {args.path} (mode 0600, key id {key_id(key)}); name it in the "
          f"mission file as bus: {{signing: {{key_file: {args.path}}}}}")
    return 0


def run_sweep(args: argparse.Namespace) -> int:
    from swarm_ctl.report.sweep_cli import run_from_args

    paths, _ = run_from_args(args)
    print(paths.table_md.read_text())
    print(f"sweep written to {paths.out_dir}: {paths.runs_csv.name}, {paths.table_csv.name}, "
          f"{paths.table_md.name}" + "".join(f", {p.name}" for p in paths.figures.values()))
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    if args.command == "demo":
        return run_demo(args)
    if args.command == "mission":
        return run_mission(args)
    if args.command == "agent":
        return run_agent(args)
    if args.command == "ground":
        return run_ground(args)
    if args.command == "sweep":
        return run_sweep(args)
    if args.command == "judge":
        return run_judge(args)
    if args.command == "keygen":
        return run_keygen(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
