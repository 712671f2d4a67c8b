"""Detection conversions: CAMERA_TRACKING_IMAGE_STATUS and the colour detector plug-in."""

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from swarm_ctl.agent.detector import (
    BBox,
    ColourDetector,
    ImageDetector,
    detection_from_boxes,
    detection_from_tracking_status,
    load_detector,
)
from swarm_ctl.config import DetectionConfig
from swarm_ctl.errors import ConfigError
from swarm_ctl.geometry.camera import PinholeCamera

CAM = PinholeCamera()
NAN = float("nan")


def _status(status, mode, px=NAN, py=NAN, tl=(NAN, NAN), br=(NAN, NAN)):
    return mavlink2.MAVLink_camera_tracking_image_status_message(status, mode, 0, px, py, NAN, *tl, *br)


def test_rectangle_centre_in_pixels():
    m = _status(1, mavlink2.CAMERA_TRACKING_MODE_RECTANGLE, tl=(0.25, 0.5), br=(0.75, 1.0))
    d = detection_from_tracking_status(m, CAM, 3.0)
    assert d.uv_px == pytest.approx([320.0, 360.0]) and d.t_s == 3.0 and d.source == "tracking_status"


def test_point_mode_and_no_detection_cases():
    d = detection_from_tracking_status(_status(1, mavlink2.CAMERA_TRACKING_MODE_POINT, 0.5, 0.5), CAM, 0)
    assert d.uv_px == pytest.approx([320.0, 240.0])
    assert detection_from_tracking_status(_status(0, 2, tl=(0.1, 0.1), br=(0.2, 0.2)), CAM, 0) is None
    assert detection_from_tracking_status(_status(1, 2), CAM, 0) is None  # NaN rectangle
    assert detection_from_tracking_status(_status(2, 1, 0.5, 0.5), CAM, 0) is None  # ERROR


def test_colour_detector_finds_red_box():
    frame = np.zeros((240, 320, 3), np.uint8)
    frame[100:120, 200:240] = (0, 0, 255)  # BGR red
    frame[10:12, 10:12] = (255, 0, 0)  # blue noise ignored
    det = ColourDetector()
    assert isinstance(det, ImageDetector)
    boxes = det.detect(frame)
    assert len(boxes) == 1 and boxes[0].centre_px == pytest.approx([219.5, 109.5])
    d = detection_from_boxes(boxes, frame.shape, CAM, 1.0)  # frame is half the camera size
    assert d.uv_px == pytest.approx([439.0, 219.0]) and d.source == "image"
    assert det.detect(np.zeros((10, 10, 3), np.uint8)) == []


def test_best_box_and_empty():
    boxes = [BBox(0, 0, 10, 10, 0.5), BBox(0, 0, 2, 2, 0.9)]
    assert detection_from_boxes(boxes, (480, 640, 3), CAM, 0).uv_px == pytest.approx([1.0, 1.0])
    assert detection_from_boxes([], (480, 640, 3), CAM, 0) is None


class MyDetector:
    def detect(self, frame_bgr):
        return [BBox(1, 2, 3, 4)]


def test_plugin_loading():
    det = load_detector(DetectionConfig(detector="tests.unit.test_agent_detector:MyDetector"))
    assert det.detect(np.zeros((4, 4, 3), np.uint8))[0].u0_px == 1
    with pytest.raises(ConfigError, match="detection.detector"):
        load_detector(DetectionConfig(detector="no_such_module:X"))
    with pytest.raises(ConfigError, match="detection.detector"):
        load_detector(DetectionConfig(detector="nocolon"))
