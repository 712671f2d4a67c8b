"""Synthetic camera: pinhole agreement, in-view logic, noise, misses, occlusions, MAVLink encoding."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from sim_bridge.scenario import resolve_scenario
from sim_bridge.sensors.camera import (
    SyntheticCamera,
    camera_information_fields,
    camera_information_message,
    tracking_message,
)
from swarm_ctl.geometry.box import box_corners_ned, project_box
from swarm_ctl.geometry.camera import PinholeCamera
from swarm_ctl.geometry.frames import look_at_yaw_pitch, ned_to_camera, rot_ned_from_camera

CAM = PinholeCamera()
RNG = np.random.default_rng(0)
CAM_POS = np.array([[-100.0, 0.0, -50.0], [20.0, 90.0, -50.0], [60.0, -60.0, -30.0], [-10.0, 10.0, -80.0]])
TARGET = np.array([3.0, -2.0, 0.0])


def _offset_look(offset_yaw=0.0, offset_pitch=0.0):
    yaw, pitch = look_at_yaw_pitch(CAM_POS, TARGET)
    return yaw + offset_yaw, pitch + offset_pitch


def _pinhole(yaw, pitch, point):
    R = rot_ned_from_camera(yaw, pitch)
    return CAM.project(ned_to_camera(point[None, :], CAM_POS, R))


def test_point_box_centre_is_pinhole_projection():
    yaw, pitch = _offset_look(np.array([0.1, -0.2, 0.05, 0.3]), np.array([0.05, -0.1, 0.2, 0.0]))
    proj = project_box(CAM, CAM_POS, yaw, pitch, TARGET, 0.7, (0.0, 0.0, 0.0))
    assert proj.valid.all()
    np.testing.assert_allclose(proj.centre_px, _pinhole(yaw, pitch, TARGET), atol=1e-6)


def test_real_box_centre_within_box_geometry():
    yaw, pitch = _offset_look(np.array([0.1, -0.2, 0.05, 0.3]), np.array([0.05, -0.1, 0.2, 0.0]))
    lwh = (4.5, 1.8, 1.5)
    proj = project_box(CAM, CAM_POS, yaw, pitch, TARGET, 0.7, lwh)
    assert proj.valid.all()
    corners = box_corners_ned(TARGET, 0.7, *lwh)
    R = rot_ned_from_camera(yaw, pitch)
    uv = CAM.project(ned_to_camera(corners[None], CAM_POS[:, None], R[:, None]))  # (N, 8, 2)
    np.testing.assert_allclose(proj.top_left_px, uv.min(axis=1), atol=1e-9)
    np.testing.assert_allclose(proj.bottom_right_px, uv.max(axis=1), atol=1e-9)
    # the centre is inside the rectangle, close to the projection of the box's mid-point
    mid = _pinhole(yaw, pitch, TARGET + [0, 0, -lwh[2] / 2])
    half = 0.5 * (proj.bottom_right_px - proj.top_left_px)
    assert np.all(np.abs(proj.centre_px - mid) <= half)


def test_out_of_view_and_behind_give_none():
    yaw, pitch = _offset_look()
    sc = SyntheticCamera(CAM, np.random.default_rng(1))
    ids = [1, 2, 3, 4]
    assert all(d is not None for d in sc.observe(0.0, ids, CAM_POS, yaw, pitch, TARGET))
    # turned 90° away and levelled: the target is far outside the 80° FOV
    assert all(d is None for d in sc.observe(0.0, ids, CAM_POS, yaw + math.pi / 2, 0.0 * pitch, TARGET))
    # behind the camera
    assert all(d is None for d in sc.observe(0.0, ids, CAM_POS, yaw + math.pi, -pitch, TARGET))
    # just outside the horizontal half-FOV (40°) -> None; just inside -> seen
    half = CAM.hfov_rad / 2
    flat = np.array([[-100.0, 0.0, 0.0]])
    assert sc.observe(0.0, [1], flat, [half + 0.02], [0.0], [0.0, 0.0, 0.0])[0] is None
    assert sc.observe(0.0, [1], flat, [half - 0.02], [0.0], [0.0, 0.0, 0.0])[0] is not None


def test_rectangle_clipped_to_image():
    cam_pos = np.array([[-20.0, 0.0, -10.0]])
    yaw, pitch = look_at_yaw_pitch(cam_pos, np.zeros(3))
    # big box near the image edge: its centre in view, its rectangle sticking out
    proj = project_box(CAM, cam_pos, yaw + 0.55, pitch, np.zeros(3), 0.0, (8.0, 8.0, 2.0))
    assert proj.valid[0]
    assert proj.top_left_px[0, 0] == 0.0 or proj.bottom_right_px[0, 0] == CAM.width_px
    assert np.all((proj.top_left_px >= 0) & (proj.bottom_right_px <= [640, 480]))


def test_noise_statistics():
    yaw, pitch = _offset_look()
    sigma = 2.0
    sc = SyntheticCamera(CAM, np.random.default_rng(7), pixel_noise_px=sigma, box_lwh_m=(0, 0, 0))
    truth = project_box(CAM, CAM_POS[:1], yaw[:1], pitch[:1], TARGET, 0.0, (0, 0, 0)).centre_px[0]
    c = np.array([sc.observe(0.0, [1], CAM_POS[:1], yaw[:1], pitch[:1], TARGET)[0].centre_px
                  for _ in range(4000)])
    err = c - truth
    assert np.abs(err.mean(axis=0)).max() < 0.15
    np.testing.assert_allclose(err.std(axis=0), sigma, rtol=0.06)


def test_miss_probability():
    yaw, pitch = _offset_look()
    sc = SyntheticCamera(CAM, np.random.default_rng(3), miss_probability=0.2)
    hits = sum(d is not None for _ in range(1000)
               for d in sc.observe(0.0, [1, 2, 3, 4], CAM_POS, yaw, pitch, TARGET))
    assert 0.77 * 4000 < hits < 0.83 * 4000


def test_occlusion_windows():
    yaw, pitch = _offset_look()
    sc = SyntheticCamera(CAM, np.random.default_rng(3), occlusions=((10.0, 12.0, (2,)), (20.0, 21.0, ())))
    ids = [1, 2, 3, 4]

    def seen(t):
        return [d is not None for d in sc.observe(0.0, ids, CAM_POS, yaw, pitch, TARGET, t_motion_s=t)]

    assert seen(9.99) == [True] * 4
    assert seen(10.0) == [True, False, True, True]
    assert seen(11.9) == [True, False, True, True]
    assert seen(12.0) == [True] * 4
    assert seen(20.5) == [False] * 4
    assert seen(math.nan) == [True] * 4  # target not started: no occlusion schedule yet


def test_tracking_message_roundtrip_on_the_wire():
    yaw, pitch = _offset_look()
    sc = SyntheticCamera(CAM, np.random.default_rng(1))
    det = sc.observe(1.5, [3], CAM_POS[:1], yaw[:1], pitch[:1], TARGET, 0.4)[0]
    assert det.tracking_status == mavlink.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE
    assert det.tracking_mode == mavlink.CAMERA_TRACKING_MODE_RECTANGLE
    tx = mavlink.MAVLink(None, srcSystem=3, srcComponent=100)
    rx = mavlink.MAVLink(None)
    msgs = rx.parse_buffer(tracking_message(det).pack(tx))
    assert len(msgs) == 1
    m = msgs[0]
    assert m.get_srcSystem() == 3 and m.get_srcComponent() == 100 and m.get_msgId() == 275
    assert math.isnan(m.radius)
    top = CAM.from_unit([m.rec_top_x, m.rec_top_y])
    bottom = CAM.from_unit([m.rec_bottom_x, m.rec_bottom_y])
    np.testing.assert_allclose(top, det.top_left_px, atol=1e-3)
    np.testing.assert_allclose(bottom, det.bottom_right_px, atol=1e-3)
    centre = CAM.box_centre(top, bottom)
    np.testing.assert_allclose(centre, det.centre_px, atol=1e-3)
    np.testing.assert_allclose(CAM.from_unit([m.point_x, m.point_y]), det.centre_px, atol=1e-3)


def test_camera_information_recovers_intrinsics():
    f = camera_information_fields(CAM, 6.4)
    assert f["focal_length"] * f["resolution_h"] / f["sensor_size_h"] == pytest.approx(CAM.fx_px)
    assert f["resolution_v"] == 480
    buf = camera_information_message(CAM).pack(mavlink.MAVLink(None, srcSystem=1, srcComponent=100))
    m = mavlink.MAVLink(None).parse_buffer(buf)[0]
    assert m.get_msgId() == 259 and m.resolution_h == 640


def test_from_scenario_config():
    sc = resolve_scenario("figure_eight")
    cam = SyntheticCamera.from_config(sc.camera, sc.rng("camera"))
    assert cam.pixel_noise_px == 2.0 and cam.miss_probability == 0.2
    assert cam.occlusions == ((40.0, 45.0, ()),)


# --- rendering and the frame transport (sim_bridge.sensors.render) -------------------------------------
def test_render_round_trip_matches_pinhole_rectangle():
    from sim_bridge.sensors.render import detect_red_target, render_frame
    from swarm_ctl.wire.frames import FrameReceiver, FrameSender

    rx = FrameReceiver(0)
    tx = FrameSender(rx.port)
    try:
        cases = [(np.array([-80.0, 20.0, -50.0]), 0.2, -0.05, 0.5),
                 (np.array([30.0, -40.0, -60.0]), -0.1, 0.1, -1.0)]
        for k, (c, dyaw, dpitch, heading) in enumerate(cases):
            yaw, pitch = look_at_yaw_pitch(c, TARGET)
            yaw, pitch = float(yaw) + dyaw, float(pitch) + dpitch
            img = render_frame(CAM, c, yaw, pitch, TARGET, heading)
            assert img.shape == (480, 640, 3) and img.dtype == np.uint8
            tx.send(7, 123456 + k, img)
            frame = rx.recv(timeout_s=5.0)
            assert (frame.sysid, frame.time_us) == (7, 123456 + k)
            bb = detect_red_target(frame.image)
            assert bb is not None
            proj = project_box(CAM, c[None], [yaw], [pitch], TARGET, heading)
            assert proj.valid[0]
            np.testing.assert_allclose(CAM.box_centre(*bb), proj.centre_px[0], atol=1.5)
            np.testing.assert_allclose(bb[0], proj.top_left_px[0], atol=2.0)
            np.testing.assert_allclose(bb[1], proj.bottom_right_px[0], atol=2.0)
    finally:
        tx.close()
        rx.close()


def test_render_ground_texture_is_world_fixed_and_target_free():
    from sim_bridge.sensors.render import detect_red_target, render_frame

    c = np.array([0.0, 0.0, -50.0])
    away = np.array([1000.0, 1000.0, 0.0])  # target far outside the view
    a = render_frame(CAM, c, 0.0, -math.pi / 2 + 0.01, away)
    b = render_frame(CAM, c + [5.0, 0.0, 0.0], 0.0, -math.pi / 2 + 0.01, away)
    assert detect_red_target(a) is None
    assert np.mean(a != b) > 0.05  # the camera moved, so the ground moved in the image


def test_frame_reassembler_faults_and_loss():
    from swarm_ctl.wire.frames import FrameReassembler, encode_chunks

    noisy = np.random.default_rng(0).integers(0, 255, (480, 640, 3), dtype=np.uint8)
    chunks = encode_chunks(3, 9, 42, noisy, jpeg_quality=95)
    assert len(chunks) > 1 and all(len(ch) < 65000 for ch in chunks)
    r = FrameReassembler()
    assert r.feed(b"garbage") is None and r.feed(b"X" * 64) is None
    assert r.faults == 2
    assert all(r.feed(ch) is None for ch in chunks[1:])  # first chunk lost: nothing completes
    frame = None
    for ch in encode_chunks(3, 10, 43, noisy, jpeg_quality=95):
        frame = r.feed(ch) or frame
    assert frame is not None and frame.frame_id == 10 and frame.image.shape == (480, 640, 3)


# --- the runner-facing facade (sim_bridge.world.world) ----------------------------------------------
def test_world_facade_and_rate_schedule():
    from sim_bridge.scenario import Scenario
    from sim_bridge.world.world import RateSchedule, World

    r = RateSchedule(20.0)
    assert sum(r.due(k * 0.02) for k in range(500)) == 200  # 20 Hz out of 50 Hz ticks over 10 s
    w = World(Scenario())
    assert not w.target.started and not w.render_due(0.0)
    w.on_first_offboard(2.0)
    s = w.update_target(4.0)
    assert s.t_motion_s == 2.0
    pos = np.array([[-60.0, 0.0, -50.0], [0.0, 60.0, -50.0]])
    yaw, pitch = look_at_yaw_pitch(pos, s.pos_ned_m)
    msgs = w.tracking_messages(4.0, [1, 2], pos, yaw, pitch)
    assert [sid for sid, _ in msgs] == [1, 2]
    assert all(m.get_msgId() == 275 for _, m in msgs)
    assert w.camera_information(0).resolution_v == 480
    off = World(validate_scenario({"camera": {"enabled": False}}))
    assert not off.camera_due(0.0)


def validate_scenario(data):
    from sim_bridge.scenario import Scenario
    from swarm_ctl.config import validate

    return validate(Scenario, data)
