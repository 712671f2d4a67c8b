"""``swarm-ctl mission start | status | stop`` (thin: parse, load config, talk to the library).

``start --config PATH`` or ``start --vehicles N`` (PX4-SITL layout ``udpin://0.0.0.0:<base>+i``,
system id i+1); ``--detach`` runs the mission in the background (log in the runtime directory) and
returns once its control socket answers. ``status [--json]`` and ``stop`` talk to the control socket
of the mission named ``--name`` (default ``default``) in the runtime directory. Ctrl-C / SIGTERM on a
foreground mission = ``mission stop``.

Exit codes: 0 ok; 1 mission failed / stop timed out / no mission; 2 bad config or usage; 3 another
mission already runs on the name or the endpoints.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import os
import subprocess
import sys
import time
from pathlib import Path

from swarm_ctl.agent.control_socket import (
    MissionError,
    MissionLock,
    MissionPaths,
    MissionRunning,
    NoMission,
    read_pid,
    request,
    runtime_dir,
)
from swarm_ctl.config import MissionConfig, load_yaml, sitl_vehicles, validate
from swarm_ctl.errors import ConfigError
from swarm_ctl.wire.signing import load_key

EXIT_OK, EXIT_FAIL, EXIT_USAGE, EXIT_RUNNING = 0, 1, 2, 3
#: ``SWARM_CTL_EVENT_LOOP=asyncio`` forces the standard event loop even when uvloop is installed.
EVENT_LOOP_ENV = "SWARM_CTL_EVENT_LOOP"


def run_event_loop(coro):
    """``asyncio.run(coro)``, on uvloop when it is installed (libuv's loop: each wake-up of the
    mission process — ~75 telemetry datagrams/s per vehicle — costs about half the CPU of the
    pure-Python loop). ``$SWARM_CTL_EVENT_LOOP=asyncio`` keeps the standard loop."""
    if os.environ.get(EVENT_LOOP_ENV, "").lower() != "asyncio":
        try:
            import uvloop
        except ImportError:
            pass
        else:
            with asyncio.Runner(loop_factory=uvloop.new_event_loop) as runner:
                return runner.run(coro)
    return asyncio.run(coro)


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--name", default="default", help="mission name (default: %(default)s)")
    p.add_argument("--runtime-dir", default=None,
                   help="control socket / PID dir (default $SWARM_CTL_RUNTIME_DIR, "
                        "$XDG_RUNTIME_DIR/swarm-ctl, /tmp/swarm-ctl-$UID)")


def add_mission_subcommands(subparsers) -> argparse.ArgumentParser:
    """Add ``mission {start,status,stop}`` to an argparse ``subparsers`` object; returns the parser."""
    mission = subparsers.add_parser("mission", help="run / inspect / stop a mission (agents flying PX4)")
    msub = mission.add_subparsers(dest="mission_command", required=True)

    start = msub.add_parser("start", help="start a mission")
    src = start.add_mutually_exclusive_group(required=True)
    src.add_argument("--config", type=Path, help="mission YAML (see docs/AGENT.md)")
    src.add_argument("--vehicles", type=int, metavar="N",
                     help="N local PX4-SITL vehicles (udpin 14540+i, sysid i+1)")
    start.add_argument("--base-port", type=int, default=14540,
                       help="first port of --vehicles (default 14540)")
    start.add_argument("--detach", action="store_true", help="run in the background")
    start.add_argument("--log-dir", default=None, help="per-step logs directory (overrides log_dir)")
    start.add_argument("--bus-port", type=int, default=None, help="swarm bus UDP port (overrides bus.port)")
    start.add_argument("--bus-group", default=None, help="swarm bus multicast group (overrides bus.group)")
    start.add_argument("--bus-interface", default=None, metavar="ADDR",
                       help="this machine's address on the bus network (overrides bus.interface)")
    start.add_argument("--link", choices=("pymavlink", "mavsdk"), default=None,
                       help="vehicle link backend (overrides link; default pymavlink)")
    start.add_argument("--bus-key-file", default=None,
                       help="mission signing key file (overrides bus.signing; `swarm-ctl keygen PATH`)")
    start.add_argument("--bus-key-env", default=None, metavar="VAR",
                       help="environment variable holding the mission signing key (overrides bus.signing)")
    start.add_argument("--link-signing", choices=("off", "required"), default=None,
                       help="sign vehicle links, refuse vehicles that do not sign (overrides link_signing)")
    start.add_argument("--host", default="127.0.0.1",
                       help="bind address of --vehicles endpoints (default loopback; 0.0.0.0: every NIC)")
    _common(start)

    status = msub.add_parser("status", help="per-vehicle status of the running mission")
    status.add_argument("--json", action="store_true", help="machine-readable output")
    _common(status)

    stop = msub.add_parser("stop", help="leave OFFBOARD, land (or the end action) and wait")
    stop.add_argument("--timeout", type=float, default=None,
                      help="seconds to wait for landed + disarmed (default 600)")
    _common(stop)
    return mission


def load_mission_config(args: argparse.Namespace) -> MissionConfig:
    """The validated config from ``--config`` / ``--vehicles`` plus command-line overrides."""
    if args.config is not None:
        cfg = load_yaml(args.config, MissionConfig)
        data = cfg.model_dump()
        key_file = data["bus"]["signing"]["key_file"]
        if key_file and not Path(key_file).expanduser().is_absolute():  # relative to the mission file
            data["bus"]["signing"]["key_file"] = str((Path(args.config).parent / key_file).resolve())
        elif key_file:
            data["bus"]["signing"]["key_file"] = str(Path(key_file).expanduser())
    else:
        if args.vehicles is None or args.vehicles < 1:
            raise ConfigError("--vehicles", "must be >= 1")
        data = {"vehicles": [v.model_dump() for v in sitl_vehicles(args.vehicles, args.base_port,
                                                                  getattr(args, "host", "127.0.0.1"))]}
    if args.log_dir:
        data["log_dir"] = args.log_dir
    if args.runtime_dir:
        data["runtime_dir"] = args.runtime_dir
    if getattr(args, "link", None):
        data["link"] = args.link
    if getattr(args, "link_signing", None):
        data["link_signing"] = args.link_signing
    key_file, key_env = getattr(args, "bus_key_file", None), getattr(args, "bus_key_env", None)
    iface = getattr(args, "bus_interface", None)
    if args.bus_port is not None or args.bus_group is not None or key_file or key_env or iface:
        bus = dict(data.get("bus") or {})
        if iface:
            bus["interface"] = iface
        if args.bus_port is not None:
            bus["port"] = args.bus_port
        if args.bus_group is not None:
            bus["group"] = args.bus_group
        if key_file or key_env:
            signing = dict(bus.get("signing") or {})
            signing["key_file"], signing["key_env"] = key_file, key_env
            bus["signing"] = signing
        data["bus"] = bus
    return validate(MissionConfig, data, source=str(args.config) if args.config else "--vehicles")


def _err(msg: str) -> None:
    print(f"swarm-ctl mission: {msg}", file=sys.stderr)


def _child_argv(args: argparse.Namespace) -> list[str]:
    argv = [sys.executable, "-m", "swarm_ctl.agent.cli_mission", "start"]
    if args.config is not None:
        argv += ["--config", str(Path(args.config).resolve())]
    else:
        argv += ["--vehicles", str(args.vehicles), "--base-port", str(args.base_port), "--host", args.host]
    for flag, val in (("--log-dir", args.log_dir), ("--bus-port", args.bus_port),
                      ("--bus-group", args.bus_group), ("--bus-interface", args.bus_interface),
                      ("--name", args.name), ("--link", args.link),
                      ("--runtime-dir", args.runtime_dir), ("--bus-key-file", args.bus_key_file),
                      ("--bus-key-env", args.bus_key_env), ("--link-signing", args.link_signing)):
        if val is not None:
            resolve = flag in ("--log-dir", "--runtime-dir", "--bus-key-file")
            argv += [flag, str(Path(val).resolve()) if resolve else str(val)]
    if getattr(args, "verbose", False):
        argv.append("--verbose")
    return argv


def _start(args: argparse.Namespace) -> int:
    try:
        cfg = load_mission_config(args)
        cfg.check_one_process()
        load_key(cfg.bus.signing.key_file, cfg.bus.signing.key_env)  # fail now (exit 2), not in flight
        paths = MissionPaths(runtime_dir(cfg.runtime_dir), args.name)
    except (ConfigError, MissionError) as exc:
        _err(str(exc))
        return EXIT_USAGE
    if args.detach:
        return _start_detached(args, cfg, paths)
    return run_foreground(cfg, args.name, paths, _err)


def run_foreground(cfg: MissionConfig, name: str, paths: MissionPaths, err) -> int:
    """Fly ``cfg`` in this process until it ends (SIGINT / SIGTERM = stop); the exit code."""
    from swarm_ctl.agent.mission import Mission

    mission = Mission(cfg, name=name, runtime=str(paths.dir))
    try:
        rc = run_event_loop(mission.run())
    except MissionRunning as exc:
        err(str(exc))
        return EXIT_RUNNING
    if rc != EXIT_OK:
        err(f"mission failed: {mission.result_reason}")
    return rc


def _start_detached(args: argparse.Namespace, cfg: MissionConfig, paths: MissionPaths) -> int:
    # fail fast (and clearly) if the name or an endpoint is taken
    try:
        MissionLock(paths, [v.url for v in cfg.vehicles]).acquire().release()
    except MissionRunning as exc:
        _err(str(exc))
        return EXIT_RUNNING
    log_fd = os.open(paths.log, os.O_WRONLY | os.O_CREAT | os.O_APPEND | getattr(os, "O_NOFOLLOW", 0), 0o600)
    os.fchmod(log_fd, 0o600)
    with os.fdopen(log_fd, "ab") as logf:
        child = subprocess.Popen(_child_argv(args), stdin=subprocess.DEVNULL, stdout=logf,
                                 stderr=subprocess.STDOUT, start_new_session=True, cwd=os.getcwd())
    deadline = time.monotonic() + 20.0
    while time.monotonic() < deadline:
        rc = child.poll()
        if rc is not None:
            tail = paths.log.read_text(errors="replace").splitlines()[-10:]
            _err(f"mission exited at start (code {rc}); log {paths.log}:\n  " + "\n  ".join(tail))
            return rc or EXIT_FAIL
        try:
            reply = asyncio.run(request(paths.sock, {"cmd": "status"}, 2.0))
            if reply.get("pid") == child.pid:
                print(f"mission {args.name!r} started in the background (pid {child.pid}, "
                      f"{len(cfg.vehicles)} vehicle(s)); log: {paths.log}")
                return EXIT_OK
        except MissionError:
            pass
        time.sleep(0.1)
    _err(f"mission did not open its control socket within 20 s (pid {child.pid}); see {paths.log}")
    return EXIT_FAIL


def _fmt_vehicle(v: dict) -> str:
    pos = v.get("pos_ned_m")
    pos_s = "-" if pos is None else "(" + ", ".join(f"{x:.1f}" for x in pos) + ")"
    ea = v.get("e_a")
    nb = ",".join(str(n) for n in v.get("neighbours") or []) or "-"
    line = (f"{v['name']:<12} sys {v['system_id']:<3} link {v['link']:<5} phase {v['phase']:<9} "
            f"{v['control_mode']:<17} mode {v['flight_mode']:<10} armed {str(v['armed']):<5} pos {pos_s:<24} "
            f"e_a {'-' if ea is None else f'{ea:.4f}':<7} neighbours {nb}")
    sig = v.get("link_signing")
    if sig:
        rej = sum((sig.get("rejected_by_reason") or {}).values())
        line += f" link signing {'verified' if sig.get('verified') else 'NOT verified'} (rejected {rej})"
    wire = _fmt_wire(v.get("wire"))
    if wire:
        line += f"\n{'':<12} {wire}"
    for w in (v.get("vehicle_failsafe") or {}).get("warnings") or ():
        line += f"\n{'':<12} UNSAFE VEHICLE FAILSAFE while no agent runs: {w}"
    if v.get("error"):
        line += f"\n{'':<12} error: {v['error']}"
    return line


def _fmt_wire(w: dict | None) -> str:
    """``link tcpout 5.7/0.4 kB/s in/out, LOCAL_POSITION_NED 29.8 Hz ATTITUDE 30.1 Hz; connected (…)``,
    and what the link cannot carry, said plainly."""
    if not w:
        return ""
    rates = " ".join(f"{k} {hz:g} Hz" for k, hz in (w.get("streams_hz") or {}).items())
    out = (f"link {w.get('transport', '?')} {w.get('bytes_in_s', 0) / 1000:.1f}/"
           f"{w.get('bytes_out_s', 0) / 1000:.1f} kB/s in/out" + (f", {rates}" if rates else ""))
    budget = w.get("budget")
    if budget:
        out += (f"; budget {budget['bytes_s'] / 1000:g} kB/s, streams planned "
                f"{budget['planned_bytes_s'] / 1000:.1f} kB/s" + ("" if budget["fits"] else " (DO NOT FIT)"))
    conn = w.get("connection")
    if conn:
        state = "connected" if conn.get("connected") else "NOT connected"
        out += (f"; {state} ({conn.get('connects', 0)} connect(s), {conn.get('disconnects', 0)} drop(s)"
                + (f", last: {conn['last_error']}" if conn.get("last_error") else "") + ")")
    starved = w.get("starved") or {}
    if starved:
        what = ", ".join(f"{k} {got:g} of {want:g} Hz" for k, (got, want) in starved.items())
        out += f"; THE LINK CANNOT CARRY WHAT THE AGENT NEEDS: {what}"
    return out


def _fmt_bus(b: dict) -> str:
    """One line: signing state, accepted frames, rejections by reason."""
    sign = (f"signed (key id {b['key_id']}, replay window {b['replay_window_s']:g} s)" if b.get("signed")
            else "UNSIGNED")
    why = ", ".join(f"{k} {n}" for k, n in (b.get("rejected_by_reason") or {}).items())
    rate = (f", {b.get('bytes_in_s', 0) / 1000:.1f}/{b.get('bytes_out_s', 0) / 1000:.1f} kB/s in/out"
            if "bytes_in_s" in b else "")
    return f"swarm bus {sign}: accepted {b.get('accepted', 0)}, rejected {b.get('rejected', 0)}" + \
        (f" ({why})" if why else "") + rate


def _status(args: argparse.Namespace) -> int:
    paths = MissionPaths(runtime_dir(args.runtime_dir), args.name)
    try:
        reply = asyncio.run(request(paths.sock, {"cmd": "status"}, 5.0))
    except MissionError as exc:
        if args.json:
            print(json.dumps({"ok": False, "reason": str(exc)}))
        else:
            _err(str(exc))
        return EXIT_FAIL
    if args.json:
        print(json.dumps(reply))
    else:
        stopping = " (stopping)" if reply.get("stopping") else ""
        print(f"mission {reply['mission']!r} pid {reply['pid']}{stopping}")
        if reply.get("bus"):
            print("  " + _fmt_bus(reply["bus"]))
        for v in reply["vehicles"]:
            print("  " + _fmt_vehicle(v))
    return EXIT_OK


def _stop(args: argparse.Namespace) -> int:
    paths = MissionPaths(runtime_dir(args.runtime_dir), args.name)
    timeout = args.timeout if args.timeout is not None else 600.0
    pid = read_pid(paths)
    try:
        reply = asyncio.run(request(paths.sock, {"cmd": "stop"}, timeout))
    except NoMission as exc:
        _err(str(exc))
        return EXIT_FAIL
    except MissionError as exc:
        _err(f"stop failed: {exc}")
        return EXIT_FAIL
    for v in reply.get("vehicles", []):
        print(f"  {v['name']}: {v.get('end_result') or v['phase']}"
              + (f" ({v['error']})" if v.get("error") else ""))
    if reply.get("ok"):
        print(f"mission {args.name!r} stopped: {reply.get('reason', '')}")
        # wait (briefly) for the process to exit so a new mission can start right away
        deadline = time.monotonic() + 10.0
        while pid and time.monotonic() < deadline and read_pid(paths):
            time.sleep(0.05)
        return EXIT_OK
    _err(f"stop did not complete: {reply.get('reason', 'unknown')}")
    return EXIT_FAIL


def run(args: argparse.Namespace) -> int:
    """Dispatch ``mission start|status|stop``; returns the exit code."""
    cmd = args.mission_command
    if cmd == "start":
        return _start(args)
    if cmd == "status":
        return _status(args)
    if cmd == "stop":
        return _stop(args)
    _err(f"unknown mission command {cmd!r}")
    return EXIT_USAGE


def main(argv: list[str] | None = None) -> int:
    """Standalone entry (``python -m swarm_ctl.agent.cli_mission start ...``), used by ``--detach``."""
    parser = argparse.ArgumentParser(prog="swarm-ctl")
    parser.add_argument("-v", "--verbose", action="store_true")
    sub = parser.add_subparsers(dest="command", required=True)
    add_mission_subcommands(sub)
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] != "mission":
        argv = ["mission"] + argv
    verbose = "--verbose" in argv
    argv = [a for a in argv if a != "--verbose"]
    args = parser.parse_args(argv)
    args.verbose = verbose
    logging.basicConfig(level=logging.DEBUG if verbose else logging.INFO,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    return run(args)


if __name__ == "__main__":
    sys.exit(main())
