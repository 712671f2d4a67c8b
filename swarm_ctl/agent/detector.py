"""Detection sources: where the target's pixel centre ``(u, v)`` comes from.

Two paths, one output type (:class:`Detection`, the bounding-box centre in pixels — the paper's
``[u, v]``, turned into ``x1 = (u − c_u)/f_x``, ``x2 = (v − c_v)/f_y`` by the core):

1. **CAMERA_TRACKING_IMAGE_STATUS** (275) from the vehicle's own camera component (100):
   :func:`detection_from_tracking_status`. RECTANGLE mode → the rectangle centre
   ``((top + bottom)/2)`` in MAVLink's normalised 0..1 image coordinates, converted with
   :meth:`PinholeCamera.from_unit`; POINT mode → the point. IDLE/ERROR or NaN → no detection.
2. **Image detector plug-in** on BGR frames: anything implementing :class:`ImageDetector`
   (``detect(frame_bgr) -> list[BBox]``). :class:`ColourDetector` is the OpenCV reference
   (HSV threshold → external contours → bounding boxes); a YOLO/ONNX detector drops in by naming
   ``module:Class`` in ``detection.detector`` (:func:`load_detector`).
"""

from __future__ import annotations

import importlib
import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from swarm_ctl.config import DetectionConfig
from swarm_ctl.errors import ConfigError
from swarm_ctl.geometry.camera import PinholeCamera


@dataclass(frozen=True, slots=True)
class BBox:
    """Axis-aligned box in pixels: top-left ``(u0, v0)``, bottom-right ``(u1, v1)``; ``score`` in 0..1."""

    u0_px: float
    v0_px: float
    u1_px: float
    v1_px: float
    score: float = 1.0
    label: str = "target"

    @property
    def centre_px(self) -> np.ndarray:
        """``((u0 + u1)/2, (v0 + v1)/2)``."""
        return np.array([0.5 * (self.u0_px + self.u1_px), 0.5 * (self.v0_px + self.v1_px)])

    @property
    def area_px2(self) -> float:
        return max(0.0, self.u1_px - self.u0_px) * max(0.0, self.v1_px - self.v0_px)


@dataclass(frozen=True, slots=True)
class Detection:
    """One detection: pixel centre ``uv_px`` (2,) at vehicle time ``t_s``; ``source`` tags the path."""

    uv_px: np.ndarray
    t_s: float
    source: str
    bbox: BBox | None = None


@runtime_checkable
class ImageDetector(Protocol):
    """Plug-in contract: ``detect(frame_bgr)`` with ``frame_bgr`` an (H, W, 3) uint8 BGR image →
    boxes in pixels of that image, best first. Must not keep references to the frame."""

    def detect(self, frame_bgr: np.ndarray) -> list[BBox]: ...


def detection_from_tracking_status(msg, camera: PinholeCamera, t_s: float) -> Detection | None:
    """CAMERA_TRACKING_IMAGE_STATUS → :class:`Detection` (None when not tracking or unknown)."""
    if msg.tracking_status != mavlink2.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE:
        return None
    if msg.tracking_mode == mavlink2.CAMERA_TRACKING_MODE_RECTANGLE:
        corners = (msg.rec_top_x, msg.rec_top_y, msg.rec_bottom_x, msg.rec_bottom_y)
        if not all(math.isfinite(c) for c in corners):
            return None
        tl = camera.from_unit(np.array([msg.rec_top_x, msg.rec_top_y]))
        br = camera.from_unit(np.array([msg.rec_bottom_x, msg.rec_bottom_y]))
        box = BBox(float(tl[0]), float(tl[1]), float(br[0]), float(br[1]))
        return Detection(PinholeCamera.box_centre(tl, br), t_s, "tracking_status", box)
    if msg.tracking_mode == mavlink2.CAMERA_TRACKING_MODE_POINT:
        if not (math.isfinite(msg.point_x) and math.isfinite(msg.point_y)):
            return None
        return Detection(camera.from_unit(np.array([msg.point_x, msg.point_y])), t_s, "tracking_status")
    return None


def best_box(boxes: list[BBox]) -> BBox | None:
    """The box to track: highest ``score``, then largest area."""
    if not boxes:
        return None
    return max(boxes, key=lambda b: (b.score, b.area_px2))


def detection_from_boxes(boxes: list[BBox], frame_shape: tuple[int, ...], camera: PinholeCamera,
                         t_s: float) -> Detection | None:
    """Best box of a frame → detection in the *camera model's* pixels (frames may be scaled)."""
    b = best_box(boxes)
    if b is None:
        return None
    h, w = frame_shape[0], frame_shape[1]
    sx, sy = camera.width_px / w, camera.height_px / h
    scaled = BBox(b.u0_px * sx, b.v0_px * sy, b.u1_px * sx, b.v1_px * sy, b.score, b.label)
    return Detection(scaled.centre_px, t_s, "image", scaled)


class ColourDetector:
    """OpenCV reference detector: pixels with HSV inside ``[low, high]`` → external contours → boxes.

    OpenCV's hue is 0..179. Red wraps around 0, so a ``low`` hue greater than ``high`` selects
    ``[low, 179] ∪ [0, high]`` (the default: hue ≥ 170 or ≤ 10, S ≥ 120, V ≥ 100 — the renderer's
    pure-red target). Boxes smaller than ``min_area_px`` are ignored; score = fill ratio.
    Pixel convention: pixel *centres* are at integer coordinates (OpenCV), so ``cv2.boundingRect``
    ``(x, y, w, h)`` spans ``[x − ½, x + w − ½] × [y − ½, y + h − ½]`` in continuous pinhole pixels.
    """

    def __init__(self, hsv_low=(170, 120, 100), hsv_high=(10, 255, 255), min_area_px: int = 4) -> None:
        import cv2  # imported here so the pure parts of the agent do not need OpenCV

        self._cv2 = cv2
        self.low = np.array(hsv_low, np.uint8)
        self.high = np.array(hsv_high, np.uint8)
        self.min_area_px = min_area_px

    def mask(self, frame_bgr: np.ndarray) -> np.ndarray:
        cv2 = self._cv2
        hsv = cv2.cvtColor(frame_bgr, cv2.COLOR_BGR2HSV)
        if self.low[0] <= self.high[0]:
            return cv2.inRange(hsv, self.low, self.high)
        lo2 = self.low.copy()
        lo2[0] = 0
        hi2 = self.high.copy()
        hi2[0] = 179
        return cv2.bitwise_or(cv2.inRange(hsv, self.low, hi2), cv2.inRange(hsv, lo2, self.high))

    def detect(self, frame_bgr: np.ndarray) -> list[BBox]:
        cv2 = self._cv2
        if frame_bgr.ndim != 3 or frame_bgr.shape[2] != 3:
            raise ValueError(f"frame_bgr must be (H, W, 3), got {frame_bgr.shape}")
        found = cv2.findContours(self.mask(frame_bgr), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        contours = found[0] if len(found) == 2 else found[1]
        boxes = []
        for c in contours:
            x, y, w, h = cv2.boundingRect(c)
            if w * h < self.min_area_px:
                continue
            fill = float(cv2.contourArea(c)) / max(w * h, 1)
            boxes.append(BBox(x - 0.5, y - 0.5, x + w - 0.5, y + h - 0.5, min(1.0, max(fill, 0.01))))
        boxes.sort(key=lambda b: b.area_px2, reverse=True)
        return boxes


def load_detector(cfg: DetectionConfig) -> ImageDetector:
    """``colour`` → :class:`ColourDetector`; ``package.module:Class`` → ``Class()`` (an ImageDetector)."""
    if cfg.detector == "colour":
        return ColourDetector(cfg.hsv_low, cfg.hsv_high, cfg.min_area_px)
    mod_name, sep, cls_name = cfg.detector.partition(":")
    if not sep:
        raise ConfigError("detection.detector", f"expected 'colour' or 'module:Class', got {cfg.detector!r}")
    try:
        cls = getattr(importlib.import_module(mod_name), cls_name)
    except (ImportError, AttributeError) as exc:
        raise ConfigError("detection.detector", f"cannot load {cfg.detector!r}: {exc}") from None
    det = cls()
    if not isinstance(det, ImageDetector):
        raise ConfigError("detection.detector", f"{cfg.detector!r} has no detect(frame_bgr) method")
    return det


# --------------------------------------------------------------------------------------------
# frame path: the renderer's UDP frame stream (swarm_ctl.wire.frames wire format) → detector
# --------------------------------------------------------------------------------------------
class FrameHub:
    """One UDP socket for rendered frames (``udp://HOST:PORT``), dispatching by system id.

    Frames follow :mod:`swarm_ctl.wire.frames`'s documented wire format (chunked JPEG with a
    ``SBF1`` header carrying the sender system id and the vehicle boot time); reassembly uses that
    module's :class:`FrameReassembler`. Several agents in one process share one hub per URL.
    ``subscribe(sysid, callback)`` calls ``callback(image_bgr, time_s)`` for each complete frame.
    """

    def __init__(self, url: str) -> None:
        scheme, _, rest = url.partition("://")
        host, _, port = rest.rpartition(":")
        if scheme not in ("udp", "udpin") or not port.isdigit():
            raise ConfigError("detection.frame_url", f"expected udp://HOST:PORT, got {url!r}")
        self.address = (host or "127.0.0.1", int(port))
        self._subs: dict[int, list] = {}
        self._transport = None
        self.frames = 0
        self.faults = 0

    async def open(self) -> FrameHub:
        import asyncio
        import socket

        from swarm_ctl.wire.frames import FrameReassembler

        self._reasm = FrameReassembler()
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 * 1024 * 1024)
        sock.bind(self.address)
        sock.setblocking(False)
        hub = self

        class _P(asyncio.DatagramProtocol):
            def datagram_received(self, data, addr):  # noqa: ARG002
                hub._feed(data)

        self._transport, _ = await asyncio.get_running_loop().create_datagram_endpoint(_P, sock=sock)
        return self

    def _feed(self, data: bytes) -> None:
        frame = self._reasm.feed(data)
        if frame is None:
            return
        self.frames += 1
        for cb in self._subs.get(frame.sysid, []):
            cb(frame.image, frame.time_us / 1e6)

    def subscribe(self, system_id: int, callback) -> None:
        self._subs.setdefault(system_id, []).append(callback)

    def close(self) -> None:
        if self._transport is not None:
            self._transport.close()
            self._transport = None
