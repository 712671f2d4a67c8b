"""Standard video streams (FFmpeg through PyAV): what real cameras and camera managers send.

* :class:`VideoPublisher` encodes BGR frames as H.264 (``libx264``, ultrafast / zero-latency, one
  key frame per second) — or MPEG-4 Part 2 where no H.264 encoder is installed (MPEG-TS has no
  stream type for MJPEG, so players would not find the stream) — muxed as **MPEG-TS over UDP**
  (``udp://HOST:PORT``), which ``ffplay``, VLC, GStreamer and QGroundControl play. Each frame's
  presentation time is the time it was captured (the vehicle's boot time, in the 90 kHz MPEG-TS
  clock), and a reader gets that time back exactly.
* :class:`VideoSource` reads any source FFmpeg opens — ``udp://`` MPEG-TS, ``rtsp://`` (over TCP),
  an SDP file for RTP, a file, a V4L2 device ``/dev/videoN`` — in a worker thread, and hands each
  decoded frame to a callback on the event loop as ``(image_bgr, time_s)``:

  ``time="pts"``      the frame's presentation time, for sources that stamp capture time
                      (the emulator's stream, cameras that timestamp in the autopilot's clock);
  ``time="arrival"``  the clock's now minus ``latency_s``, for sources whose clock is their own
                      (most IP cameras, USB cameras).

  The reader keeps only the newest frame if the consumer is slower than the camera (a stale frame
  is worse than a skipped one for visual servoing), counts what it skipped, and reopens the source
  after it fails (a camera rebooting), every ``reopen_s``.
"""

from __future__ import annotations

import asyncio
import contextlib
import fractions
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import av
import numpy as np

log = logging.getLogger(__name__)

_TS_HZ = 90_000  # MPEG-TS presentation clock


def h264_available() -> bool:
    """Whether this FFmpeg build has the libx264 encoder (PyAV's wheels do)."""
    try:
        av.codec.Codec("libx264", "w")
    except Exception:  # noqa: BLE001 - any failure means "not here"
        return False
    return True


class VideoPublisher:
    """One camera's frames as MPEG-TS over UDP. ``send(image_bgr, time_s)`` from one thread only."""

    def __init__(self, url: str, width: int, height: int, rate_hz: float, codec: str | None = None,
                 bitrate_bps: int = 2_000_000) -> None:
        self.url = url
        self.codec = codec or ("libx264" if h264_available() else "mpeg4")
        target = url if "pkt_size" in url else f"{url}{'&' if '?' in url else '?'}pkt_size=1316"
        # flush every packet to the socket at once (the muxer would hold a frame's last partial 188-byte
        # packets back until the next frame: one frame of latency)
        self._out = av.open(target, mode="w", format="mpegts",
                            container_options={"flush_packets": "1", "max_delay": "0"})
        gop = str(max(1, round(rate_hz)))  # a key frame every second: a late reader starts within 1 s
        opts = ({"preset": "ultrafast", "tune": "zerolatency", "g": gop} if self.codec == "libx264"
                else {"g": gop})
        st = self._out.add_stream(self.codec, rate=max(1, round(rate_hz)), options=opts)
        st.width, st.height = width, height
        st.pix_fmt = "yuv420p"
        st.bit_rate = bitrate_bps
        # MPEG-4 Part 2 limits its time base to 16 bits: milliseconds there, the 90 kHz clock for H.264
        st.codec_context.time_base = fractions.Fraction(1, _TS_HZ if self.codec == "libx264" else 1000)
        self._stream = st
        self._last_pts = -1
        self.frames = 0

    def send(self, image_bgr: np.ndarray, time_s: float) -> None:
        """Encode and send one frame captured at ``time_s`` (frames out of order are skipped)."""
        pts = int(round(time_s * _TS_HZ))
        if pts <= self._last_pts:
            return
        self._last_pts = pts
        frame = av.VideoFrame.from_ndarray(image_bgr, format="bgr24")
        frame.pts, frame.time_base = pts, fractions.Fraction(1, _TS_HZ)
        for packet in self._stream.encode(frame):
            self._out.mux(packet)
        self.frames += 1

    def close(self) -> None:
        with contextlib.suppress(Exception):  # flushing a stream whose socket is gone
            for packet in self._stream.encode():
                self._out.mux(packet)
        self._out.close()


@dataclass(slots=True)
class VideoStats:
    frames: int = 0
    skipped: int = 0  # decoded but replaced by a newer one before the consumer took it
    opens: int = 0
    errors: int = 0
    last_error: str = ""


def _open_options(url: str) -> tuple[dict[str, str], str | None]:
    """FFmpeg options and format for ``url``: low delay everywhere, RTSP over TCP, V4L2 devices."""
    opts = {"fflags": "nobuffer", "flags": "low_delay", "probesize": "500000", "analyzeduration": "500000"}
    fmt = None
    if url.startswith("rtsp://"):
        opts["rtsp_transport"] = "tcp"
    elif url.startswith("udp://"):
        opts["overrun_nonfatal"] = "1"
        opts["fifo_size"] = "500000"
    elif url.startswith("/dev/video"):
        fmt = "v4l2"
    elif url.endswith(".sdp"):
        opts["protocol_whitelist"] = "file,udp,rtp"
    return opts, fmt


class VideoSource:
    """Decode ``url`` in a thread; ``callback(image_bgr, time_s)`` on the loop for the newest frames."""

    def __init__(self, url: str, callback: Callable[[np.ndarray, float], None], *, time: str = "pts",
                 latency_s: float = 0.0, clock: Callable[[], float] = time.monotonic,
                 reopen_s: float = 1.0) -> None:
        if time not in ("pts", "arrival"):
            raise ValueError(f"time must be 'pts' or 'arrival', got {time!r}")
        self.url = url
        self._callback = callback
        self._time = time
        self._latency_s = latency_s
        self._clock = clock
        self._reopen_s = reopen_s
        self.stats = VideoStats()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._latest: tuple[np.ndarray, float] | None = None
        self._lock = threading.Lock()
        self._container = None

    def start(self) -> VideoSource:
        """Start reading (call inside the running loop)."""
        self._loop = asyncio.get_running_loop()
        self._thread = threading.Thread(target=self._run, name=f"video {self.url}", daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                opts, fmt = _open_options(self.url)
                with av.open(self.url, format=fmt, options=opts, timeout=(5.0, 2.0)) as container:
                    self._container = container
                    self.stats.opens += 1
                    stream = container.streams.video[0]
                    stream.thread_type = "SLICE"  # frame threads would hold frames back: latency
                    stream.codec_context.flags |= av.codec.context.Flags.low_delay
                    seen_key = False  # joined mid-stream: frames before a key frame are grey guesses
                    for frame in container.decode(stream):
                        if self._stop.is_set():
                            return
                        seen_key = seen_key or frame.key_frame
                        if seen_key:
                            self._hand_over(frame)
            except Exception as exc:  # noqa: BLE001 - a camera that fails is reopened, never fatal
                if self._stop.is_set():
                    return
                self.stats.errors += 1
                if self.stats.last_error != str(exc):
                    log.warning("video %s: %s (reopening every %.1f s)", self.url, exc, self._reopen_s)
                self.stats.last_error = str(exc)
            finally:
                self._container = None
            self._stop.wait(self._reopen_s)

    def _hand_over(self, frame: av.VideoFrame) -> None:
        if self._time == "pts" and frame.pts is not None:
            t_s = float(frame.pts * frame.time_base)
        else:
            t_s = self._clock() - self._latency_s
        image = frame.to_ndarray(format="bgr24")
        with self._lock:
            if self._latest is not None:
                self.stats.skipped += 1
            self._latest = (image, t_s)
        loop = self._loop
        if loop is not None and not loop.is_closed():
            with contextlib.suppress(RuntimeError):  # the loop closed under us
                loop.call_soon_threadsafe(self._deliver)

    def _deliver(self) -> None:
        with self._lock:
            item, self._latest = self._latest, None
        if item is None:
            return
        self.stats.frames += 1
        try:
            self._callback(*item)
        except Exception:  # noqa: BLE001 - a consumer bug must not stop the camera
            log.exception("video %s: frame callback failed", self.url)

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
