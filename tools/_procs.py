"""What a tool starts is stopped on every way out; the benchmark lock.

A tool that starts PX4 SITL, the emulator, a camera bridge or a mission runs that part inside
:func:`tool_run`::

    with tool_run(bench=True) as procs:          # bench: hold $SWARM_CTL_BENCH_LOCK (if set)
        sim = procs.popen([...], stdout=log)      # own process group, stopped at exit
        sitl = procs.own(Px4Sitl())               # anything with close(): closed at exit
        procs.adopt(proc)                         # a Popen started elsewhere: stopped at exit
        ...

On the way out — normal end, exception, Ctrl-C (SIGINT), SIGTERM or SIGHUP — everything is
stopped in reverse order of starting: a process group gets SIGINT (the tools' children all stop
cleanly on it), then SIGTERM, then SIGKILL, ``grace_s`` apart, and whatever is left in the group
after its leader exited is killed too. SIGTERM and SIGHUP act as Ctrl-C while the block runs
(they call the current SIGINT handler: ``KeyboardInterrupt``, or inside ``asyncio.run`` the
cancellation of the main task); a second interrupt while stopping does not cut the stopping
short (it is bounded by the deadlines instead). Only SIGKILL of the tool itself leaves children.

**Benchmark lock.** Benchmarks need the machine to themselves. When the environment variable
``SWARM_CTL_BENCH_LOCK`` names a file, every benchmark tool (``bench=True``: ``tools/bench*.py``,
the real-time PX4 / emulator recorders) takes an exclusive ``flock(2)`` on it (created if
missing) for its run, waiting while another run holds it; it is the same lock as
``flock FILE command`` of util-linux, so shell runs and tool runs exclude each other. Taken once
per process (``tools/bench.py`` running every benchmark holds it once). Unset: no lock.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator

BENCH_LOCK_ENV = "SWARM_CTL_BENCH_LOCK"
_FORWARDED = (signal.SIGTERM, signal.SIGHUP)

_lock_fd: int | None = None
_lock_depth = 0


@contextlib.contextmanager
def bench_lock() -> Iterator[str | None]:
    """Hold ``$SWARM_CTL_BENCH_LOCK`` exclusively (waiting for it) for the block; yields its path, or
    None when the variable is unset. Re-entrant within a process."""
    global _lock_fd, _lock_depth
    path = os.environ.get(BENCH_LOCK_ENV)
    if not path:
        yield None
        return
    if _lock_depth == 0:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                print(f"waiting for the benchmark lock {path} ({BENCH_LOCK_ENV}): another run holds it",
                      file=sys.stderr, flush=True)
                fcntl.flock(fd, fcntl.LOCK_EX)
        except BaseException:
            os.close(fd)
            raise
        _lock_fd = fd
    _lock_depth += 1
    try:
        yield path
    finally:
        _lock_depth -= 1
        if _lock_depth == 0 and _lock_fd is not None:
            os.close(_lock_fd)  # releases the flock
            _lock_fd = None


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _leads_group(proc: subprocess.Popen) -> bool:
    if proc.poll() is not None:  # reaped: its pid may be someone else's by now
        return False
    try:
        return os.getpgid(proc.pid) == proc.pid
    except ProcessLookupError:
        return False


def stop_process(proc: subprocess.Popen, grace_s: float = 10.0, *, group: bool | None = None) -> None:
    """SIGINT, SIGTERM, SIGKILL ``grace_s`` apart until ``proc`` exits; for the leader of its own
    process group (``group`` None: found out now) the whole group, and then what the leader left in
    it. A process that had exited before is left alone, its group too: once a group is empty its id
    may belong to someone else (while any member lives the id stays reserved, so the sweep right
    after the leader's exit is safe)."""
    if proc.poll() is not None:
        return
    if group is None:
        group = _leads_group(proc)
    pgid = proc.pid

    def send(sig: int) -> None:
        with contextlib.suppress(ProcessLookupError):
            if group:
                os.killpg(pgid, sig)
            else:
                proc.send_signal(sig)

    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
        send(sig)
        try:
            proc.wait(grace_s if sig != signal.SIGKILL else 5.0)
            break
        except subprocess.TimeoutExpired:
            continue
    if not group:
        return
    for sig in (signal.SIGTERM, signal.SIGKILL):  # children the leader left behind
        if not _group_alive(pgid):
            return
        send(sig)
        deadline = time.monotonic() + (grace_s if sig == signal.SIGTERM else 5.0)
        while _group_alive(pgid) and time.monotonic() < deadline:
            time.sleep(0.05)


class Children:
    """Processes and resources a tool owns; :meth:`close` stops them all, the last started first."""

    def __init__(self, grace_s: float = 10.0) -> None:
        self.grace_s = grace_s
        self._stops: list[Callable[[], None]] = []

    def popen(self, argv: list[str], **kwargs) -> subprocess.Popen:
        """``subprocess.Popen`` in a new session (its own process group: Ctrl-C on the terminal reaches
        only the tool, which stops the group in order); stopped at exit."""
        kwargs.setdefault("start_new_session", True)
        kwargs.setdefault("stdin", subprocess.DEVNULL)
        proc = subprocess.Popen(argv, **kwargs)
        return self.adopt(proc, group=bool(kwargs["start_new_session"]))

    def adopt(self, proc: subprocess.Popen, *, group: bool | None = None) -> subprocess.Popen:
        """Stop ``proc`` (started elsewhere) at exit, its group too if it leads one (``group`` None:
        found out now, while it runs)."""
        if group is None:
            group = _leads_group(proc)
        self._stops.append(lambda: stop_process(proc, self.grace_s, group=group))
        return proc

    def own(self, obj, stop: Callable[[], None] | None = None):
        """Call ``stop`` (default ``obj.close``) at exit; returns ``obj``. ``close`` may run twice."""
        self._stops.append(stop or obj.close)
        return obj

    def close(self) -> None:
        errors = []
        while self._stops:
            try:
                self._stops.pop()()
            except Exception as exc:  # noqa: BLE001 - stop the others, then report
                errors.append(exc)
        if errors:
            raise errors[0]


def _as_sigint(signum, frame) -> None:
    handler = signal.getsignal(signal.SIGINT)
    if callable(handler):
        handler(signal.SIGINT, frame)
    else:
        raise KeyboardInterrupt


def _note_only(signum, frame) -> None:
    print(f"{signal.Signals(signum).name} while stopping: still stopping what this tool started",
          file=sys.stderr, flush=True)


@contextlib.contextmanager
def tool_run(*, bench: bool = False, grace_s: float = 10.0) -> Iterator[Children]:
    """The frame of a tool's run: SIGTERM / SIGHUP act as Ctrl-C, everything started through the
    yielded :class:`Children` is stopped on the way out, and with ``bench`` the benchmark lock is
    held (see the module doc)."""
    main = threading.current_thread() is threading.main_thread()
    with bench_lock() if bench else contextlib.nullcontext():
        saved = {s: signal.getsignal(s) for s in (signal.SIGINT, *_FORWARDED)} if main else {}
        saved = {s: h for s, h in saved.items() if h is not None}  # None: set outside Python, left alone
        if main:
            for s in _FORWARDED:
                if s in saved:
                    signal.signal(s, _as_sigint)
        procs = Children(grace_s)
        try:
            yield procs
        finally:
            if main:
                for s in saved:
                    signal.signal(s, _note_only)
            try:
                procs.close()
            finally:
                for s, h in saved.items():
                    signal.signal(s, h)
