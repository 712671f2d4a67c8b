"""``swarm-ctl judge record | score``: the CLI of :mod:`swarm_ctl.report.judge` (prints; the library not)."""

from __future__ import annotations

import argparse
import json
import signal
import threading
import time
from pathlib import Path


def _addr(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    try:
        return (host or "127.0.0.1"), int(port)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, got {text!r}") from None


def _ids(text: str) -> list[int]:
    try:
        return [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated system ids, got {text!r}") from None


def add_judge_subcommands(sub) -> None:
    judge = sub.add_parser(
        "judge", help="the Follow-Me comparison from GCS-link ground truth (docs/RESULTS.md)"
    )
    jsub = judge.add_subparsers(dest="judge_command", required=True)
    rec = jsub.add_parser("record", help="record GCS-link telemetry (vehicles + target) to a JSON-lines file")
    rec.add_argument("out", type=Path, help="recording file (JSON lines)")
    rec.add_argument(
        "--listen",
        type=_addr,
        default=("127.0.0.1", 14550),
        help="HOST:PORT to listen on (the emulator's --gcs-port / the bridge's --target-out)",
    )
    rec.add_argument(
        "--px4",
        type=_addr,
        action="append",
        default=[],
        help="a real PX4 GCS port to send HEARTBEATs to (repeat; e.g. 127.0.0.1:18570)",
    )
    rec.add_argument(
        "--duration", type=float, default=None, help="stop after this many seconds (default: Ctrl-C)"
    )
    rec.add_argument(
        "--time-scale", type=float, default=1.0, help="simulated s per wall s (emulator --speed)"
    )
    rec.add_argument(
        "--mark-start",
        action="store_true",
        help="mark mission start now (else the first armed HEARTBEAT counts)",
    )
    sc = jsub.add_parser("score", help="score a recording: the issue-10 table against Follow-Me")
    sc.add_argument(
        "recordings", type=Path, nargs="+", help="one or more recordings (several: one column each)"
    )
    sc.add_argument(
        "--mount",
        choices=("fixed", "body", "gimbal"),
        default="fixed",
        help="camera: fixed = levelled at --pitch-deg, yaw = heading; body = rigid in the body "
        "frame; gimbal = the reported GIMBAL_DEVICE_ATTITUDE_STATUS",
    )
    sc.add_argument("--pitch-deg", type=float, default=-30.0, help="fixed/body camera pitch (< 0 looks down)")
    sc.add_argument(
        "--mission", type=Path, default=None, help="mission YAML: camera intrinsics and d_q from it"
    )
    sc.add_argument(
        "--vehicles", type=_ids, default=None, help="vehicle system ids (default: all but the target)"
    )
    sc.add_argument("--target-sysid", type=int, default=200)
    sc.add_argument("--lap-s", type=float, default=60.0)
    sc.add_argument("--hold-s", type=float, default=2.0, help="form-up conditions must hold this long")
    sc.add_argument(
        "--window-start",
        type=float,
        default=None,
        help="lap start, s after mission start (default: the form-up instant)",
    )
    sc.add_argument("--json", action="store_true", help="print the results as JSON")


def run_judge(args: argparse.Namespace) -> int:
    if args.judge_command == "record":
        return _record(args)
    return _score(args)


def _record(args) -> int:
    from swarm_ctl.report.recorder import GcsRecorder

    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    rec = GcsRecorder(args.out, bind=args.listen, px4_gcs=args.px4, time_scale=args.time_scale)
    rec.start()
    if args.mark_start:
        rec.mark("mission_start")
    print(
        f"recording {args.listen[0]}:{rec.port}"
        + (f", heartbeats to {args.px4}" if args.px4 else "")
        + f" -> {args.out} (Ctrl-C to stop)",
        flush=True,
    )
    deadline = None if args.duration is None else time.monotonic() + args.duration
    while not stop.is_set() and (deadline is None or time.monotonic() < deadline):
        stop.wait(0.2)
    rec.stop()
    print(f"{rec.lines} messages from systems {sorted({s for s, _ in rec.counts})}")
    return 0


def _score(args) -> int:
    from swarm_ctl.report.judge import CameraMount, JudgeError
    from swarm_ctl.report.judge_recording import judge_recording
    from swarm_ctl.report.judge_table import format_table

    camera, d_q = None, 100.0
    if args.mission is not None:
        from swarm_ctl.config import MissionConfig, load_yaml

        cfg = load_yaml(args.mission, MissionConfig)
        camera, d_q = cfg.camera.model(), cfg.control.desired_distance_m
    results = []
    try:
        for path in args.recordings:
            results.append(
                judge_recording(
                    path,
                    camera,
                    CameraMount(args.mount, args.pitch_deg),
                    args.vehicles,
                    args.target_sysid,
                    desired_distance_m=d_q,
                    lap_s=args.lap_s,
                    hold_s=args.hold_s,
                    window_start_s=args.window_start,
                )
            )
    except (JudgeError, OSError) as exc:
        print(f"swarm-ctl judge: {exc}")
        return 2
    if args.json:
        print(json.dumps([r.to_dict() for r in results], indent=1))
    else:
        print(format_table(results))
        for r in results:
            print(
                f"{r.info['recording']}: {r.n_vehicles} vehicles {r.info['system_ids']}, mount {r.mount}, "
                f"lap {r.lap_start_s:.1f}–{r.lap_end_s:.1f} s, in view {r.in_view_fraction:.3f}"
                + ("" if r.info["lap_complete"] else " (lap incomplete)")
            )
    return 0
