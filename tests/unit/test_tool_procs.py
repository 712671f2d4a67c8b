"""tools/_procs.py for real: a tool-like script starts children, is interrupted, and its children are gone.

Each case runs a small script (in a subprocess) that starts a child through ``tool_run`` — a child that
stops on SIGINT, one that ignores SIGINT and SIGTERM (needs SIGKILL), one that leaves a grandchild
ignoring SIGINT behind — prints the pids, then waits; the test sends SIGINT or SIGTERM to the script
(or lets it raise) and polls, with a deadline, until every pid is gone.
"""

from __future__ import annotations

import fcntl
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from tests.support import wait_until

TOOLS = Path(__file__).resolve().parents[2] / "tools"

CHILD = textwrap.dedent("""
    import signal, subprocess, sys, time
    kind = sys.argv[1]
    pids = []
    if kind == "stubborn":
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
    if kind == "grandchild":  # left behind when this child stops on SIGINT
        g = subprocess.Popen([sys.executable, "-c",
                              "import signal, time; signal.signal(signal.SIGINT, signal.SIG_IGN); "
                              "print('up', flush=True); time.sleep(600)"], stdout=subprocess.PIPE, text=True)
        g.stdout.readline()
        pids.append(g.pid)
    print(" ".join(map(str, pids)), flush=True)
    time.sleep(600)
""")

SCRIPT = textwrap.dedent("""
    import asyncio, subprocess, sys, time
    sys.path.insert(0, sys.argv[1])
    from _procs import tool_run
    kind, end = sys.argv[2], sys.argv[3]

    def start(procs):
        p = procs.popen([sys.executable, "-c", sys.argv[4], kind], stdout=subprocess.PIPE, text=True)
        print("ready", p.pid, p.stdout.readline().strip(), flush=True)

    async def in_loop(procs):  # interrupted inside asyncio.run: the main task is cancelled
        start(procs)
        await asyncio.sleep(600)

    with tool_run(bench=True, grace_s=1.0) as procs:
        if end == "async":
            asyncio.run(in_loop(procs))
        start(procs)
        if end == "raise":
            raise RuntimeError("the tool failed")
        time.sleep(600)
""")


def _gone(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return True
    return state in ("Z", "X")  # exited; a zombie waits only for its (new) parent to reap it


def _run_script(tmp_path: Path, kind: str, end: str, env: dict | None = None) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", SCRIPT, str(TOOLS), kind, end, CHILD],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path,
                            env={**os.environ, **(env or {})})


def _ready(script: subprocess.Popen, pids: list[int]) -> list[int]:
    """Read the script's pids into ``pids`` (the caller kills what is left if the test fails)."""
    line = script.stdout.readline().split()
    assert line and line[0] == "ready", script.stderr.read()
    pids.extend(int(x) for x in line[1:])
    return pids


def _kill_left(script: subprocess.Popen, pids: list[int]) -> None:
    if script.poll() is None:
        script.kill()
        script.wait()
    for p in pids:  # only after a failed assertion: these are this test's own processes, by pid
        if not _gone(p):
            os.kill(p, signal.SIGKILL)


@pytest.mark.parametrize(("kind", "end"), [
    ("polite", signal.SIGINT), ("polite", signal.SIGTERM), ("stubborn", signal.SIGTERM),
    ("grandchild", signal.SIGINT), ("grandchild", signal.SIGTERM), ("polite", "raise"),
    ("stubborn", "async"),
])
def test_children_are_gone_after_the_tool_is_interrupted_or_fails(tmp_path, kind, end):
    script = _run_script(tmp_path, kind, end if isinstance(end, str) else "sleep")
    pids: list[int] = []
    try:
        _ready(script, pids)
        assert len(pids) == (2 if kind == "grandchild" else 1)
        assert not any(_gone(p) for p in pids)
        if not isinstance(end, str) or end == "async":
            script.send_signal(signal.SIGTERM if end == "async" else end)
        script.wait(30)
        assert wait_until(lambda: all(_gone(p) for p in pids), 10.0), f"left running: {pids}"
        if end == "raise":
            assert "the tool failed" in script.stderr.read()
    finally:
        _kill_left(script, pids)


def test_benchmark_lock_is_held_for_the_run_and_waited_for(tmp_path):
    lock = tmp_path / "bench.lock"
    fd = os.open(lock, os.O_RDWR | os.O_CREAT)
    fcntl.flock(fd, fcntl.LOCK_EX)  # another run holds it: the tool waits
    script = _run_script(tmp_path, "polite", "sleep", {"SWARM_CTL_BENCH_LOCK": str(lock)})
    pids: list[int] = []
    try:
        assert "waiting for the benchmark lock" in script.stderr.readline()
        os.close(fd)  # released: the tool goes on and holds it
        _ready(script, pids)
        probe = os.open(lock, os.O_RDWR)
        try:
            with pytest.raises(BlockingIOError):
                fcntl.flock(probe, fcntl.LOCK_EX | fcntl.LOCK_NB)
            script.send_signal(signal.SIGINT)
            script.wait(30)
            assert wait_until(lambda: all(_gone(p) for p in pids), 10.0)
            fcntl.flock(probe, fcntl.LOCK_EX | fcntl.LOCK_NB)  # released with the tool
        finally:
            os.close(probe)
    finally:
        _kill_left(script, pids)


def test_without_the_variable_no_lock_is_taken(tmp_path, monkeypatch):
    monkeypatch.delenv("SWARM_CTL_BENCH_LOCK", raising=False)
    sys.path.insert(0, str(TOOLS))
    try:
        from _procs import bench_lock
    finally:
        sys.path.remove(str(TOOLS))
    with bench_lock() as path:
        assert path is None
    lock = tmp_path / "l"
    monkeypatch.setenv("SWARM_CTL_BENCH_LOCK", str(lock))
    with bench_lock() as outer, bench_lock() as inner:  # re-entrant in one process
        assert outer == inner == str(lock)
        probe = os.open(lock, os.O_RDWR)
        with pytest.raises(BlockingIOError):
            fcntl.flock(probe, fcntl.LOCK_EX | fcntl.LOCK_NB)
    fcntl.flock(probe, fcntl.LOCK_EX | fcntl.LOCK_NB)
    os.close(probe)
