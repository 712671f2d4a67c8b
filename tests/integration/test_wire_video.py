"""A standard video stream end to end: frames published as MPEG-TS over UDP (H.264, or MPEG-4) and
read back through FFmpeg with their capture times, a red target still found by the detector."""

from __future__ import annotations

import asyncio
import socket

import cv2
import numpy as np
import pytest

from swarm_ctl.wire.video import VideoPublisher, VideoSource, h264_available
from tests.support import run_async


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _image(k: int) -> np.ndarray:
    img = np.full((240, 320, 3), (60, 120, 60), np.uint8)
    cv2.rectangle(img, (40 + 4 * k, 100), (80 + 4 * k, 130), (0, 0, 255), -1)
    return img


def _red_centre_x(img: np.ndarray) -> float:
    mask = (img[:, :, 2] > 150) & (img[:, :, 1] < 90) & (img[:, :, 0] < 90)
    return float(np.nonzero(mask)[1].mean())


async def _publish(pub: VideoPublisher, n: int, t0_s: float, rate_hz: float = 10.0) -> list[float]:
    times = []
    for k in range(n):
        t = t0_s + k / rate_hz
        await asyncio.to_thread(pub.send, _image(k), t)
        times.append(t)
        await asyncio.sleep(1 / rate_hz)
    return times


@pytest.mark.parametrize("codec", ["libx264", "mpeg4"])
@run_async(60)
async def test_frames_arrive_with_their_capture_times(codec):
    if codec == "libx264" and not h264_available():
        pytest.skip("this FFmpeg build has no libx264 encoder")
    port = _free_udp_port()
    got: list[tuple[np.ndarray, float]] = []
    src = VideoSource(f"udp://127.0.0.1:{port}", lambda img, t: got.append((img, t))).start()
    pub = VideoPublisher(f"udp://127.0.0.1:{port}", 320, 240, rate_hz=10.0, codec=codec)
    assert pub.codec == codec
    sent = await _publish(pub, 60, t0_s=123.4)
    await asyncio.sleep(0.5)
    pub.close()
    src.close()
    assert len(got) >= 20, f"{len(got)} frames, errors {src.stats.last_error}"
    for img, t in got:
        k = round((t - 123.4) * 10)
        # the capture time, not the arrival time (to the codec's clock: 1/90000 s H.264, 1 ms MPEG-4)
        assert 0 <= k < 60 and abs(t - sent[k]) < (1e-4 if codec == "libx264" else 1.1e-3)
        assert img.shape == (240, 320, 3)
        assert abs(_red_centre_x(img) - (60 + 4 * k)) < 2.0  # the frame that time belongs to
    assert src.stats.opens == 1


@run_async(60)
async def test_the_reader_reopens_after_the_camera_restarts():
    port = _free_udp_port()
    got: list[float] = []
    src = VideoSource(f"udp://127.0.0.1:{port}", lambda img, t: got.append(t), reopen_s=0.2).start()
    pub = VideoPublisher(f"udp://127.0.0.1:{port}", 320, 240, rate_hz=10.0)
    await _publish(pub, 30, t0_s=10.0)
    pub.close()
    await asyncio.sleep(3.5)  # silence: the read times out and the source is reopened
    n_before = len(got)
    pub = VideoPublisher(f"udp://127.0.0.1:{port}", 320, 240, rate_hz=10.0)
    await _publish(pub, 40, t0_s=50.0)
    await asyncio.sleep(0.5)
    pub.close()
    src.close()
    assert n_before > 0 and any(t >= 50.0 for t in got[n_before:])
    assert src.stats.errors >= 1 and src.stats.opens >= 2


def test_a_bad_time_mode_is_refused():
    with pytest.raises(ValueError, match="pts"):
        VideoSource("udp://127.0.0.1:1", lambda *_: None, time="gps")
