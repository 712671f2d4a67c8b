"""UDP transport of camera frames between a frame source (the emulator's renderer, a camera
process) and the agent's image detector.

Wire format (one UDP datagram per chunk; the emulator sends to ``127.0.0.1:render_port``, 5600 by
default — the port PX4 SITL uses for video):

    header  struct "<4sBBHQHHHH" (24 bytes, little endian)
            magic b"SBF1" | sysid u8 | reserved u8 | frame_id u16 | time_us u64 (vehicle boot time)
            | width u16 | height u16 | chunk_index u16 | chunk_count u16
    payload bytes [chunk_index·CHUNK_BYTES, …) of the JPEG (``cv2.imencode('.jpg')``),
            CHUNK_BYTES = 60000 so every datagram stays under 64 KB.

A frame is complete when all ``chunk_count`` chunks of one ``(sysid, frame_id)`` arrived; frames are
independent, a lost chunk loses only its frame (:class:`FrameReassembler` keeps at most a few
incomplete frames per sender).  :class:`FrameSender` (non-blocking socket: a full socket buffer
drops the frame, counted) and :class:`FrameReceiver` (blocking with a deadline) are thin helpers.
"""

from __future__ import annotations

import logging
import math
import socket
import struct
import time
from dataclasses import dataclass

import cv2
import numpy as np

from swarm_ctl.errors import LinkError, LinkTimeout

__all__ = ["HEADER", "MAGIC", "CHUNK_BYTES", "Frame", "encode_chunks", "FrameReassembler", "FrameSender",
           "FrameReceiver"]

log = logging.getLogger(__name__)

MAGIC = b"SBF1"
HEADER = struct.Struct("<4sBBHQHHHH")
CHUNK_BYTES = 60000


@dataclass(frozen=True)
class Frame:
    """A received frame: ``image`` is BGR uint8 (height, width, 3)."""

    sysid: int
    frame_id: int
    time_us: int
    image: np.ndarray


def encode_chunks(sysid: int, frame_id: int, time_us: int, image_bgr: np.ndarray,
                  jpeg_quality: int = 85) -> list[bytes]:
    """JPEG-encode ``image_bgr`` and split it into datagrams (header + ≤ CHUNK_BYTES of JPEG)."""
    ok, jpg = cv2.imencode(".jpg", image_bgr, [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
    if not ok:
        raise LinkError("cv2.imencode failed to encode the frame")
    data = jpg.tobytes()
    count = max(1, math.ceil(len(data) / CHUNK_BYTES))
    h, w = image_bgr.shape[:2]
    return [HEADER.pack(MAGIC, sysid & 0xFF, 0, frame_id & 0xFFFF, int(time_us), w, h, k, count)
            + data[k * CHUNK_BYTES:(k + 1) * CHUNK_BYTES] for k in range(count)]


class FrameReassembler:
    """Datagrams -> frames. :meth:`feed` returns a :class:`Frame` when one completes, else None.

    Malformed datagrams (bad magic, short header, bad chunk numbers, undecodable JPEG) are counted
    in :attr:`faults` and dropped; at most ``max_pending`` incomplete frames are kept per sender.
    """

    def __init__(self, max_pending: int = 4) -> None:
        self.max_pending = max_pending
        self._pending: dict[tuple[int, int], dict[int, bytes]] = {}
        self.faults = 0

    def feed(self, datagram: bytes) -> Frame | None:
        if len(datagram) < HEADER.size:
            self.faults += 1
            return None
        magic, sysid, _, frame_id, time_us, w, h, k, count = HEADER.unpack_from(datagram)
        if magic != MAGIC or count == 0 or k >= count:
            self.faults += 1
            return None
        key = (sysid, frame_id)
        parts = self._pending.setdefault(key, {})
        parts[k] = datagram[HEADER.size:]
        if len(parts) < count:
            mine = [kk for kk in self._pending if kk[0] == sysid]
            for old in mine[:-self.max_pending]:
                del self._pending[old]
            return None
        del self._pending[key]
        data = b"".join(parts[i] for i in range(count))
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        if img is None or img.shape[:2] != (h, w):
            self.faults += 1
            return None
        return Frame(sysid, frame_id, time_us, img)


class FrameSender:
    """Sends rendered frames to ``(host, port)`` over UDP (non-blocking; overflow drops the frame)."""

    def __init__(self, port: int, host: str = "127.0.0.1", jpeg_quality: int = 85) -> None:
        self.addr = (host, port)
        self.jpeg_quality = jpeg_quality
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.setblocking(False)
        self._frame_ids: dict[int, int] = {}
        self.sent = 0
        self.dropped = 0

    def send(self, sysid: int, time_us: int, image_bgr: np.ndarray) -> int:
        """Encode and send one frame; returns its frame id."""
        fid = self._frame_ids.get(sysid, 0)
        self._frame_ids[sysid] = (fid + 1) & 0xFFFF
        try:
            for chunk in encode_chunks(sysid, fid, time_us, image_bgr, self.jpeg_quality):
                self._sock.sendto(chunk, self.addr)
            self.sent += 1
        except (BlockingIOError, ConnectionRefusedError, OSError) as exc:
            self.dropped += 1
            if self.dropped == 1 or self.dropped % 100 == 0:
                log.warning("frame to %s dropped (%d so far): %r", self.addr, self.dropped, exc)
        return fid

    def close(self) -> None:
        self._sock.close()


class FrameReceiver:
    """Binds ``127.0.0.1:port`` (0 = any free port; see :attr:`port`) and yields complete frames."""

    def __init__(self, port: int = 0, host: str = "127.0.0.1") -> None:
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 * 1024 * 1024)
        self._sock.bind((host, port))
        self.port = self._sock.getsockname()[1]
        self.reassembler = FrameReassembler()

    def recv(self, timeout_s: float) -> Frame:
        """The next complete frame; :class:`LinkTimeout` if none completes within ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise LinkTimeout("a rendered frame", timeout_s)
            self._sock.settimeout(left)
            try:
                data = self._sock.recv(65535)
            except TimeoutError:
                raise LinkTimeout("a rendered frame", timeout_s) from None
            frame = self.reassembler.feed(data)
            if frame is not None:
                return frame

    def close(self) -> None:
        self._sock.close()
