"""Launch real PX4 SITL (SIH physics) instances: the ground truth the emulator and the agent are held to.

Finds a PX4 SITL build (``--px4-dir`` or ``$PX4_SITL_DIR``): a directory with ``bin/px4`` and
``etc/init.d-posix/rcS``, laid out as PX4's ``build/px4_sitl_default``. PX4 runs its shell commands
(``px4-param``, ``px4-mavlink``, …) as symlinks to ``bin/px4`` found on PATH; a copied build may have
them as plain files (3-byte files holding "px4"), so each launch builds a private runtime directory
with real symlinks instead of relying on the build's ``bin/``.

Instance ``i`` uses PX4's own ports (``etc/init.d-posix/px4-rc.mavlink``), see :class:`Px4Ports`.
Ports are fixed per instance, so two runs on one machine must not use the same instance number:
:meth:`Px4Sitl.start` takes an exclusive lock per instance (``$TMPDIR/swarm-ctl-px4-locks/<i>.lock``)
and, with ``instances=None``, picks the first free ones. PX4 latches the *first* sender on each of
its UDP links for the instance's lifetime (docs/PX4.md): one client per link, and a fresh instance
for a new client.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import signal
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from sim_bridge.ports import MAX_INSTANCES, Px4Ports
from swarm_ctl.errors import SwarmCtlError

#: SIH quadrotor airframe (PX4 ``ROMFS/px4fmu_common/init.d-posix/airframes/10040_sihsim_quadx``).
SIH_AIRFRAME = "10040"
DEFAULT_HOME = (47.397742, 8.545594, 488.0)
#: PX4 prints this when rcS finished (``platforms/posix/src/px4/common/main.cpp``).
STARTED_LINE = "Startup script returned successfully"


class Px4SitlError(SwarmCtlError):
    """PX4 SITL could not be found, started or stopped (says which instance and why)."""


def find_px4_sitl_dir(explicit: str | os.PathLike | None = None) -> Path | None:
    """The PX4 SITL build to use, or None: ``explicit``, else ``$PX4_SITL_DIR``."""
    candidates = [explicit, os.environ.get("PX4_SITL_DIR")]
    for c in candidates:
        if c and (Path(c) / "bin" / "px4").is_file() and (Path(c) / "etc" / "init.d-posix" / "rcS").is_file():
            return Path(c).resolve()
    return None


def px4_sitl_missing_reason(explicit: str | os.PathLike | None = None) -> str | None:
    """Why real PX4 SITL cannot run here (for a test skip), or None when it can."""
    d = find_px4_sitl_dir(explicit)
    if d is None:
        return "no PX4 SITL build: set PX4_SITL_DIR to a px4_sitl_default build (bin/px4, etc/)"
    if not os.access(d / "bin" / "px4", os.X_OK):
        return f"{d}/bin/px4 is not executable"
    return None


def _runtime_bin(src: Path, dest: Path) -> Path:
    """``dest/bin`` with ``px4`` → the build's binary and every ``px4-<cmd>`` → ``px4`` (symlinks)."""
    b = dest / "bin"
    b.mkdir(parents=True, exist_ok=True)
    (b / "px4").symlink_to(src / "bin" / "px4")
    for f in (src / "bin").iterdir():
        if not f.name.startswith("px4-"):
            continue
        if f.is_symlink() or f.stat().st_size <= 8:  # a command alias (symlink or "px4" placeholder)
            (b / f.name).symlink_to("px4")
        else:  # px4-alias.sh and friends: real files
            (b / f.name).symlink_to(f)
    return b


@dataclass(slots=True)
class _Running:
    ports: Px4Ports
    proc: subprocess.Popen
    work_dir: Path
    lock_fd: int

    @property
    def log_path(self) -> Path:
        return self.work_dir / "out.log"


class Px4Sitl:
    """A set of running PX4 SITL instances. Use as a context manager or call :meth:`stop`.

    ``params`` are set at boot (PX4's rcS applies ``PX4_PARAM_<NAME>``); ``homes`` gives each
    instance its own home (lat, lon, alt), by default all share PX4's default home.
    """

    def __init__(self, sitl_dir: str | os.PathLike | None = None, *,
                 run_root: str | os.PathLike | None = None):
        d = find_px4_sitl_dir(sitl_dir)
        reason = px4_sitl_missing_reason(sitl_dir)
        if d is None or reason:
            raise Px4SitlError(reason or "no PX4 SITL build")
        self.sitl_dir = d
        self._tmp = None
        if run_root is None:
            self._tmp = tempfile.TemporaryDirectory(prefix="px4-sitl-")
            run_root = self._tmp.name
        self.run_root = Path(run_root)
        self.run_root.mkdir(parents=True, exist_ok=True)
        self._bin = self.run_root / "bin"
        if not (self._bin / "px4").exists():
            _runtime_bin(self.sitl_dir, self.run_root)
        self.running: dict[int, _Running] = {}

    # ---- locks ---------------------------------------------------------------------------------
    @staticmethod
    def _lock_path(i: int) -> Path:
        d = Path(tempfile.gettempdir()) / "swarm-ctl-px4-locks"
        d.mkdir(exist_ok=True)
        return d / f"{i}.lock"

    def _try_lock(self, i: int) -> int | None:
        fd = os.open(self._lock_path(i), os.O_RDWR | os.O_CREAT, 0o600)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            return None
        return fd

    def _claim(self, n: int | None, instances: list[int] | None, wait_s: float) -> list[tuple[int, int]]:
        deadline = time.monotonic() + wait_s
        while True:
            got: list[tuple[int, int]] = []
            wanted = instances if instances is not None else list(range(MAX_INSTANCES))
            for i in wanted:
                if i in self.running:
                    continue
                fd = self._try_lock(i)
                if fd is not None:
                    got.append((i, fd))
                elif instances is not None:
                    break
                if n is not None and len(got) == n:
                    break
            need = len(instances) if instances is not None else n
            if len(got) == need:
                return got
            for _, fd in got:
                os.close(fd)
            if time.monotonic() >= deadline:
                raise Px4SitlError(f"PX4 SITL instances busy (another run holds their ports): wanted "
                                   f"{instances if instances is not None else n}")
            time.sleep(0.5)

    # ---- start / stop ----------------------------------------------------------------------------
    def start(self, n: int | None = None, *, instances: list[int] | None = None,
              params: dict[str, float | int] | None = None,
              homes: list[tuple[float, float, float]] | None = None,
              startup_timeout_s: float = 20.0, lock_wait_s: float = 300.0) -> list[Px4Ports]:
        """Start ``n`` instances (the first free numbers) or exactly ``instances``; wait for boot."""
        if (n is None) == (instances is None):
            raise ValueError("give either n or instances")
        claimed = self._claim(n, instances, lock_wait_s)
        started: list[Px4Ports] = []
        try:
            for k, (i, fd) in enumerate(claimed):
                home = homes[k] if homes else DEFAULT_HOME
                self.running[i] = self._spawn(i, fd, params or {}, home)
                started.append(self.running[i].ports)
            deadline = time.monotonic() + startup_timeout_s
            for p in started:
                self._wait_started(self.running[p.instance], deadline)
        except BaseException:
            self.stop([p.instance for p in started])
            for _i, fd in claimed[len(started):]:
                os.close(fd)
            raise
        return started

    def _spawn(self, i: int, lock_fd: int, params: dict, home: tuple[float, float, float]) -> _Running:
        work = self.run_root / str(i)
        if work.exists():
            subprocess.run(["rm", "-rf", str(work)], check=False)
        work.mkdir(parents=True)
        (work / "etc").symlink_to(self.sitl_dir / "etc")
        env = {k: v for k, v in os.environ.items() if not k.startswith("PX4_PARAM_")}
        env.update(PX4_SYS_AUTOSTART=SIH_AIRFRAME, PX4_SIM_MODEL="sihsim_quadx", PX4_SIMULATOR="sihsim",
                   PX4_HOME_LAT=repr(home[0]), PX4_HOME_LON=repr(home[1]), PX4_HOME_ALT=repr(home[2]),
                   PX4_PARAM_SDLOG_MODE="-1", PATH=f"{self._bin}:{env.get('PATH', '/usr/bin:/bin')}")
        for name, value in params.items():
            env[f"PX4_PARAM_{name}"] = str(value)
        with open(work / "out.log", "wb") as out:
            proc = subprocess.Popen([str(self._bin / "px4"), "-d", "-i", str(i), "-w", str(work),
                                     "-s", "etc/init.d-posix/rcS", str(self.sitl_dir / "etc")],
                                    cwd=work, env=env, stdin=subprocess.DEVNULL, stdout=out,
                                    stderr=subprocess.STDOUT, start_new_session=True)
        return _Running(Px4Ports(i), proc, work, lock_fd)

    @staticmethod
    def _wait_started(r: _Running, deadline: float) -> None:
        while time.monotonic() < deadline:
            text = r.log_path.read_text(errors="replace") if r.log_path.exists() else ""
            if STARTED_LINE in text:
                return
            if r.proc.poll() is not None or "Startup script returned with return value" in text:
                break
            time.sleep(0.1)
        tail = r.log_path.read_text(errors="replace")[-800:] if r.log_path.exists() else ""
        raise Px4SitlError(f"PX4 SITL instance {r.ports.instance} did not start ({r.log_path}):\n{tail}")

    def stop(self, instances: list[int] | None = None, timeout_s: float = 10.0) -> None:
        """SIGTERM, then SIGKILL after ``timeout_s``; releases the instance locks."""
        for i in list(self.running if instances is None else instances):
            r = self.running.pop(i, None)
            if r is None:
                continue
            with contextlib.suppress(ProcessLookupError):
                os.killpg(r.proc.pid, signal.SIGTERM)
            try:
                r.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(r.proc.pid, signal.SIGKILL)
                r.proc.wait(5.0)
            os.close(r.lock_fd)

    def command(self, instance: int, *argv: str, timeout_s: float = 20.0) -> str:
        """Run a PX4 shell command (``param``, ``mavlink``, …) against a running instance; its output.

        Raises :class:`Px4SitlError` with PX4's output when it fails."""
        r = self.running[instance]
        env = dict(os.environ, PATH=f"{self._bin}:{os.environ.get('PATH', '/usr/bin:/bin')}")
        res = subprocess.run([f"px4-{argv[0]}", "--instance", str(instance), *argv[1:]], cwd=r.work_dir,
                             env=env, capture_output=True, text=True, timeout=timeout_s, check=False)
        if res.returncode != 0:
            raise Px4SitlError(f"PX4 instance {instance}: `{' '.join(argv)}` failed ({res.returncode}): "
                               f"{(res.stdout + res.stderr)[-400:]}")
        return res.stdout

    def start_serial_mavlink(self, instance: int, device: str, baud: int = 921600,
                             rate_bytes_s: int = 80_000, mode: str = "onboard") -> None:
        """A MAVLink instance of PX4 on a serial device, as on a flight controller's TELEM port
        (``mavlink start -d DEVICE -b BAUD -m MODE -r RATE -f``: forwarding on, so what other links
        carry — the camera's messages — reaches it too). PX4 scales its streams down to ``rate_bytes_s``
        (``-b 57600 -r 5760`` is a telemetry radio's budget)."""
        self.command(instance, "mavlink", "start", "-d", device, "-b", str(baud), "-m", mode,
                     "-r", str(rate_bytes_s), "-f")

    def log_path(self, instance: int) -> Path:
        return self.running[instance].log_path

    def close(self) -> None:
        self.stop()
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None

    def __enter__(self) -> Px4Sitl:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


__all__ = ["DEFAULT_HOME", "Px4Sitl", "Px4SitlError", "find_px4_sitl_dir",
           "px4_sitl_missing_reason"]
