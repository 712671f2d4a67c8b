"""Runtime directory, PID file, endpoint locks and the Unix control socket of a running mission.

Runtime directory (first that applies): the ``--runtime-dir`` flag / ``runtime_dir`` config key,
``$SWARM_CTL_RUNTIME_DIR``, ``$XDG_RUNTIME_DIR/swarm-ctl``, ``/tmp/swarm-ctl-$UID`` (mode 0700, ours:
another user's or a symlinked directory is refused). Everything in it is owner-only (0600): the
control socket, the PID file, the locks and the log of a detached mission.

A mission called ``NAME`` (default ``default``) owns, inside it:

* ``NAME.lock`` + ``NAME.pid`` — ``flock``-ed for the life of the process (released by the kernel
  if it dies, so a stale PID file never blocks a new mission);
* ``endpoint-<key>.lock`` per vehicle endpoint — a second mission on the same endpoints is refused
  with :class:`MissionRunning` naming the PID that holds it (``udpin`` endpoints clash on the port
  whatever the bind address);
* ``NAME.sock`` — the control socket: one JSON request line, one JSON reply line
  (``{"cmd": "status"}``, ``{"cmd": "stop"}``; see :mod:`swarm_ctl.agent.mission`);
* ``NAME.log`` — stdout/stderr of a ``--detach``-ed mission.
"""

from __future__ import annotations

import asyncio
import contextlib
import fcntl
import json
import logging
import os
import re
import stat
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

from swarm_ctl.errors import SwarmCtlError

log = logging.getLogger(__name__)

ENV_RUNTIME_DIR = "SWARM_CTL_RUNTIME_DIR"
MAX_LINE = 1 << 20


class MissionError(SwarmCtlError):
    """A mission-level failure (lifecycle, locks, control socket)."""


class MissionRunning(MissionError):
    """Another live mission holds the name or one of the endpoints (``pid`` is the holder)."""

    def __init__(self, what: str, pid: int | None) -> None:
        super().__init__(f"a mission is already running on {what} (pid {pid if pid else '?'})")
        self.what = what
        self.pid = pid


class NoMission(MissionError):
    """No mission answers on the control socket."""


def runtime_dir(override: str | os.PathLike | None = None) -> Path:
    """Resolve and create the runtime directory, owner-only (0700).

    An existing directory must be ours (not a symlink, owner = our uid: another user could have
    created ``/tmp/swarm-ctl-$UID`` first to read our socket); a looser mode is tightened to 0700.
    """
    if override:
        d = Path(override)
    elif os.environ.get(ENV_RUNTIME_DIR):
        d = Path(os.environ[ENV_RUNTIME_DIR])
    elif os.environ.get("XDG_RUNTIME_DIR"):
        d = Path(os.environ["XDG_RUNTIME_DIR"]) / "swarm-ctl"
    else:
        d = Path(f"/tmp/swarm-ctl-{os.getuid()}")
    d.mkdir(mode=0o700, parents=True, exist_ok=True)
    st = d.lstat()
    if stat.S_ISLNK(st.st_mode) or not stat.S_ISDIR(st.st_mode):
        raise MissionError(f"runtime directory {d} is not a directory (a symlink?); refusing it")
    if st.st_uid != os.getuid():
        raise MissionError(f"runtime directory {d} belongs to uid {st.st_uid}, not to us; refusing it")
    if stat.S_IMODE(st.st_mode) != 0o700:
        os.chmod(d, 0o700)
    return d


def write_private(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` as an owner-only (0600) file (also when it already exists)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | getattr(os, "O_NOFOLLOW", 0), 0o600)
    try:
        os.fchmod(fd, 0o600)
        os.write(fd, text.encode())
    finally:
        os.close(fd)


def endpoint_key(url: str) -> str:
    """Lock key of an endpoint: ``udpin`` clashes on the port, others on host and port."""
    scheme, _, rest = url.partition("://")
    host, _, port = rest.rpartition(":")
    if scheme in ("udpin", "udp"):
        key = f"udpin-{port}"
    else:
        key = f"{scheme}-{host}-{port}"
    return re.sub(r"[^A-Za-z0-9_.-]", "_", key)


class MissionPaths:
    def __init__(self, directory: Path, name: str = "default") -> None:
        if not re.fullmatch(r"[A-Za-z0-9_.-]+", name):
            raise MissionError(f"mission name must be [A-Za-z0-9_.-]+, got {name!r}")
        self.dir = directory
        self.name = name
        self.sock = directory / f"{name}.sock"
        self.pid = directory / f"{name}.pid"
        self.lock = directory / f"{name}.lock"
        self.log = directory / f"{name}.log"

    def endpoint_lock(self, url: str) -> Path:
        return self.dir / f"endpoint-{endpoint_key(url)}.lock"


def _try_flock(path: Path) -> int | None:
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o600)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        return None
    return fd


def _holder_pid(path: Path) -> int | None:
    with contextlib.suppress(OSError, ValueError):
        return int(path.read_text().strip() or 0) or None
    return None


def read_pid(paths: MissionPaths) -> int | None:
    """PID of the live mission (None if no process holds the lock)."""
    fd = _try_flock(paths.lock)
    if fd is not None:  # nobody holds it: stale or absent
        os.close(fd)
        return None
    return _holder_pid(paths.pid)


class MissionLock:
    """Held for the life of a mission process: name lock + PID file + one lock per endpoint."""

    def __init__(self, paths: MissionPaths, endpoints: list[str]) -> None:
        self.paths = paths
        self.endpoints = endpoints
        self._fds: list[int] = []

    def acquire(self) -> MissionLock:
        fd = _try_flock(self.paths.lock)
        if fd is None:
            raise MissionRunning(f"mission name {self.paths.name!r}", _holder_pid(self.paths.pid))
        self._fds.append(fd)
        for url in self.endpoints:
            p = self.paths.endpoint_lock(url)
            efd = _try_flock(p)
            if efd is None:
                holder = _holder_pid(p)
                self.release()
                raise MissionRunning(f"endpoint {url}", holder)
            os.ftruncate(efd, 0)
            os.write(efd, str(os.getpid()).encode())
            self._fds.append(efd)
        write_private(self.paths.pid, f"{os.getpid()}\n")
        return self

    def release(self) -> None:
        for fd in self._fds:
            with contextlib.suppress(OSError):
                os.close(fd)
        if self._fds:
            with contextlib.suppress(OSError):
                self.paths.pid.unlink()
        self._fds = []

    def __enter__(self) -> MissionLock:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()


Handler = Callable[[dict[str, Any]], Awaitable[dict[str, Any]]]


class ControlServer:
    """Unix-socket JSON-lines server; ``handler(request) -> reply`` per connection."""

    def __init__(self, path: Path, handler: Handler) -> None:
        self.path = path
        self.handler = handler
        self._server: asyncio.AbstractServer | None = None

    async def start(self) -> ControlServer:
        with contextlib.suppress(FileNotFoundError):
            self.path.unlink()  # we hold the mission lock, so any socket file here is stale
        # created owner-only (umask), not chmod-ed afterwards: no window in which others may connect
        old_umask = os.umask(0o177)
        try:
            self._server = await asyncio.start_unix_server(self._serve, path=str(self.path), limit=MAX_LINE)
        finally:
            os.umask(old_umask)
        os.chmod(self.path, 0o600)
        return self

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            line = await reader.readline()
            try:
                req = json.loads(line)
                if not isinstance(req, dict):
                    raise ValueError("request must be a JSON object")
                reply = await self.handler(req)
            except (ValueError, json.JSONDecodeError) as exc:
                reply = {"ok": False, "reason": f"bad request: {exc}"}
            writer.write((json.dumps(reply) + "\n").encode())
            await writer.drain()
        except (ConnectionError, asyncio.IncompleteReadError):
            pass
        finally:
            writer.close()
            with contextlib.suppress(Exception):
                await writer.wait_closed()

    async def close(self) -> None:
        if self._server is not None:
            self._server.close()
            await self._server.wait_closed()
            self._server = None
        with contextlib.suppress(FileNotFoundError):
            self.path.unlink()


async def request(path: Path, payload: dict[str, Any], timeout_s: float) -> dict[str, Any]:
    """Send one request to a mission's control socket; raises :class:`NoMission` if nobody listens."""
    try:
        reader, writer = await asyncio.wait_for(asyncio.open_unix_connection(str(path), limit=MAX_LINE),
                                                timeout=min(timeout_s, 5.0))
    except (FileNotFoundError, ConnectionRefusedError, TimeoutError) as exc:
        raise NoMission(f"no mission is running (control socket {path}: {exc.__class__.__name__})") from None
    try:
        writer.write((json.dumps(payload) + "\n").encode())
        await writer.drain()
        try:
            line = await asyncio.wait_for(reader.readline(), timeout=timeout_s)
        except TimeoutError:
            raise MissionError(f"no reply from the mission within {timeout_s:.0f} s") from None
        if not line:
            raise MissionError("the mission closed the control socket without replying")
        return json.loads(line)
    finally:
        writer.close()
        with contextlib.suppress(Exception):
            await writer.wait_closed()
