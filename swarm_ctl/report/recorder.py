"""GCS-link recorder for the judge (:mod:`swarm_ctl.report.judge`): one UDP socket, JSON lines.

It listens on a loopback/LAN port — the emulator's GCS link (``sim-bridge run --gcs-port P``) and the
bridge's target (``sim-bridge camera --target-out udpout://host:P``) send there — and, for real PX4,
sends a GCS HEARTBEAT once a second from that same socket to each PX4 GCS port (18570 + i; PX4 then
streams its GCS-link telemetry to the sender). Each kept message becomes one line::

    {"t_s": receive time (s, monotonic since the recorder started), "sys": system id, "comp": component,
     "msg": "GLOBAL_POSITION_INT", ...fields}

kept: HEARTBEAT (``base_mode``, ``custom_mode``, ``type``), GLOBAL_POSITION_INT (``lat``, ``lon``,
``alt``, ``relative_alt``, ``vx``, ``vy``, ``vz``, ``hdg``), ATTITUDE (``roll``, ``pitch``, ``yaw``),
GIMBAL_DEVICE_ATTITUDE_STATUS (``q``, ``flags``); each with ``time_boot_ms``. :meth:`GcsRecorder.mark`
writes an event line ``{"t_s", "event": name}`` (the judge's ``mission_start``). The first line is
``{"event": "recorder", "time_scale": s}`` (simulated seconds per wall second, the emulator's
``--speed``). Undecodable datagrams are counted and skipped.
"""

from __future__ import annotations

import json
import logging
import math
import socket
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path

log = logging.getLogger(__name__)

_KEEP = {
    "HEARTBEAT": ("type", "base_mode", "custom_mode"),
    "GLOBAL_POSITION_INT": ("time_boot_ms", "lat", "lon", "alt", "relative_alt", "vx", "vy", "vz", "hdg"),
    "ATTITUDE": ("time_boot_ms", "roll", "pitch", "yaw"),
    "GIMBAL_DEVICE_ATTITUDE_STATUS": ("time_boot_ms", "q", "flags"),
}


def _clean(v):
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    return v


class GcsRecorder(threading.Thread):
    """Record GCS-link telemetry to ``path`` (see the module docstring). ``start()`` … ``stop()``.

    ``bind``: (host, port) to listen on (port 0 = ephemeral, read :attr:`port`); ``px4_gcs``: addresses
    to keep a HEARTBEAT flowing to (real PX4's GCS ports); ``clock``: monotonic seconds (injectable).
    """

    def __init__(
        self,
        path: str | Path,
        bind: tuple[str, int] = ("127.0.0.1", 0),
        px4_gcs: Sequence[tuple[str, int]] = (),
        time_scale: float = 1.0,
        heartbeat_period_s: float = 1.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        super().__init__(name="gcs-recorder", daemon=True)
        self.path = Path(path)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind(bind)
        self._sock.settimeout(0.1)
        self.port = int(self._sock.getsockname()[1])
        self.px4_gcs = [(str(h), int(p)) for h, p in px4_gcs]
        self.time_scale = float(time_scale)
        self._hb_period = float(heartbeat_period_s)
        self._clock = clock
        self._t0 = clock()
        self._stop_evt = threading.Event()
        self._lock = threading.Lock()
        self._fh = self.path.open("w", buffering=1)  # line-buffered: readable while recording
        self._write({"event": "recorder", "t_s": 0.0, "time_scale": self.time_scale, "port": self.port})
        self.lines = 0
        self.bad_datagrams = 0
        self.counts: dict[tuple[int, str], int] = {}

    def now_s(self) -> float:
        return self._clock() - self._t0

    def _write(self, row: dict) -> None:
        with self._lock:
            if not self._fh.closed:
                self._fh.write(json.dumps(row, separators=(",", ":")) + "\n")

    def mark(self, event: str) -> float:
        """Write an event line now (e.g. ``mission_start``); returns its ``t_s``."""
        t = self.now_s()
        self._write({"t_s": round(t, 4), "event": str(event)})
        return t

    def run(self) -> None:
        from pymavlink.dialects.v20 import common as mavlink2

        mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
        mav.robust_parsing = True
        hb = mav.heartbeat_encode(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(mav)
        next_hb = 0.0
        try:
            while not self._stop_evt.is_set():
                now = self.now_s()
                if self.px4_gcs and now >= next_hb:
                    next_hb = now + self._hb_period
                    for addr in self.px4_gcs:
                        try:
                            self._sock.sendto(hb, addr)
                        except OSError as exc:
                            log.debug("heartbeat to %s failed: %s", addr, exc)
                try:
                    data, _ = self._sock.recvfrom(65535)
                except TimeoutError:
                    continue
                except OSError:
                    break
                t = round(self.now_s(), 4)
                try:
                    msgs = mav.parse_buffer(data) or []
                except Exception:  # noqa: BLE001 - pymavlink raises assorted errors on junk
                    self.bad_datagrams += 1
                    continue
                for m in msgs:
                    name = m.get_type()
                    keep = _KEEP.get(name)
                    if keep is None:
                        continue
                    row = {"t_s": t, "sys": m.get_srcSystem(), "comp": m.get_srcComponent(), "msg": name}
                    row.update({k: _clean(getattr(m, k)) for k in keep})
                    self._write(row)
                    self.lines += 1
                    key = (row["sys"], name)
                    self.counts[key] = self.counts.get(key, 0) + 1
        finally:
            self._sock.close()

    def wait_for(self, predicate: Callable[[dict[tuple[int, str], int]], bool], timeout_s: float) -> bool:
        """Poll ``predicate(counts)`` until true or ``timeout_s`` (wall) passes."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if predicate(dict(self.counts)):
                return True
            time.sleep(0.05)
        return predicate(dict(self.counts))

    def stop(self, timeout_s: float = 2.0) -> None:
        self._stop_evt.set()
        if self.is_alive():
            self.join(timeout_s)
        else:
            self._sock.close()  # never started: run() would have closed it
        with self._lock:
            self._fh.close()

    def __enter__(self) -> GcsRecorder:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
