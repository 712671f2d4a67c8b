"""The emulator's world in one object: target + synthetic camera + optional renderer, per scenario.

:class:`World` is the facade the runner (and the bridge) drive with *simulation* time; it owns no
socket except the optional frame sender, and no clock (times are passed in).  Per physics tick::

    world = World(scenario)                       # generators derived from scenario.seed
    ...
    if vehicle_entered_offboard and not world.target.started:
        world.on_first_offboard(sim_time_s)       # only matters for start: on_first_offboard
    state = world.update_target(sim_time_s)       # ground truth (publish as the target system)
    if world.camera_due(sim_time_s):              # camera.rate_hz on the sim clock, drift-free
        for sysid, msg in world.tracking_messages(sim_time_s, sysids, pos_ned (N,3), yaw (N,), pitch (N,)):
            send msg as (sysid, component 100)
    if world.render_due(sim_time_s):              # camera.render and render_rate_hz
        world.render_and_send(sim_time_s, sysids, pos_ned, yaw, pitch, time_boot_us)

Camera attitude is the earth-frame gimbal (yaw, pitch) of each vehicle (radians, MAVLink sign:
pitch < 0 looks down).
"""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from sim_bridge.scenario import Scenario
from sim_bridge.sensors.camera import (
    Detection,
    SyntheticCamera,
    camera_information_message,
    tracking_message,
    video_stream_information_message,
)
from sim_bridge.world.target import Target, TargetState, target_from_config

__all__ = ["World", "RateSchedule"]


class RateSchedule:
    """Absolute-deadline rate gate: :meth:`due` is True once per period of simulation time (no drift)."""

    def __init__(self, rate_hz: float, start_s: float = 0.0) -> None:
        self.period_s = 1.0 / rate_hz
        self._next = start_s

    def due(self, time_s: float) -> bool:
        if time_s + 1e-9 < self._next:
            return False
        # skip missed slots rather than bursting
        self._next += self.period_s * max(1, math.floor((time_s - self._next) / self.period_s) + 1)
        return True


class World:
    """Target, camera and renderer of one scenario (see the module docstring)."""

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self.target: Target = target_from_config(scenario.target, scenario.rng("target"))
        self.camera = SyntheticCamera.from_config(scenario.camera, scenario.rng("camera"))
        self.cam_model = scenario.camera.intrinsics.model()
        self.enabled = scenario.camera.enabled
        self._cam_rate = RateSchedule(scenario.camera.rate_hz)
        self._render_rate = RateSchedule(scenario.camera.render_rate_hz)
        self._sender = None
        self._video: dict = {}  # sysid -> VideoPublisher (camera.video_base_port)
        self.last_target: TargetState = self.target.update(0.0)

    # ---- target ------------------------------------------------------------------------------
    def on_first_offboard(self, time_s: float) -> None:
        """A vehicle entered OFFBOARD: start the target clock (no-op if already started)."""
        self.target.start(time_s)

    def update_target(self, time_s: float) -> TargetState:
        """Advance the target to ``time_s`` (non-decreasing) and return its ground truth."""
        self.last_target = self.target.update(time_s)
        return self.last_target

    # ---- camera ------------------------------------------------------------------------------
    def camera_due(self, time_s: float) -> bool:
        return self.enabled and self._cam_rate.due(time_s)

    def detections(
        self, time_s: float, system_ids, cam_pos_ned_m, gimbal_yaw_rad, gimbal_pitch_rad
    ) -> list[Detection | None]:
        """Per-vehicle detections of the last target state (None = nothing to send)."""
        s = self.last_target
        return self.camera.observe(
            time_s,
            system_ids,
            cam_pos_ned_m,
            gimbal_yaw_rad,
            gimbal_pitch_rad,
            s.pos_ned_m,
            s.heading_rad,
            s.t_motion_s,
        )

    def tracking_messages(
        self, time_s: float, system_ids, cam_pos_ned_m, gimbal_yaw_rad, gimbal_pitch_rad
    ) -> list[tuple[int, mavlink.MAVLink_message]]:
        """``(sysid, CAMERA_TRACKING_IMAGE_STATUS)`` for every vehicle that detects the target."""
        dets = self.detections(time_s, system_ids, cam_pos_ned_m, gimbal_yaw_rad, gimbal_pitch_rad)
        return [(d.system_id, tracking_message(d)) for d in dets if d is not None]

    def camera_information(self, time_boot_ms: int) -> mavlink.MAVLink_camera_information_message:
        """CAMERA_INFORMATION for MAV_CMD_REQUEST_MESSAGE(259) addressed to component 100."""
        return camera_information_message(self.cam_model, self.scenario.camera.sensor_width_mm, time_boot_ms,
                                          has_video=self.scenario.camera.video_base_port is not None)

    def video_stream_information(self, index: int) -> mavlink.MAVLink_video_stream_information_message | None:
        """VIDEO_STREAM_INFORMATION of vehicle ``index``'s stream (None without a standard stream)."""
        url = self.video_url(index)
        if url is None:
            return None
        from swarm_ctl.wire.video import h264_available

        return video_stream_information_message(self.cam_model, url, self.scenario.camera.render_rate_hz,
                                                h264=h264_available())

    # ---- rendering ---------------------------------------------------------------------------
    def render_due(self, time_s: float) -> bool:
        return self.enabled and self.scenario.camera.render and self._render_rate.due(time_s)

    def render(self, cam_pos_ned_m, gimbal_yaw_rad: float, gimbal_pitch_rad: float) -> np.ndarray:
        """One BGR frame of the last target state from one camera (see :mod:`sim_bridge.sensors.render`)."""
        from sim_bridge.sensors.render import render_frame

        b = self.scenario.camera.box
        s = self.last_target
        return render_frame(
            self.cam_model,
            cam_pos_ned_m,
            gimbal_yaw_rad,
            gimbal_pitch_rad,
            s.pos_ned_m,
            s.heading_rad,
            (b.length_m, b.width_m, b.height_m),
        )

    def render_and_send(
        self, system_ids, cam_pos_ned_m, gimbal_yaw_rad, gimbal_pitch_rad, time_boot_us: int
    ) -> None:
        """Render every vehicle's frame and send it to ``127.0.0.1:camera.render_port`` (the frame
        transport: one port for all vehicles, sysid and vehicle time in each frame's header, no codec),
        or, with ``camera.video_base_port``, as vehicle i's standard video stream (:meth:`video_url`)."""
        send = self._send_video if self.scenario.camera.video_base_port is not None else self._send_frame
        pos = np.atleast_2d(np.asarray(cam_pos_ned_m, float))
        yaw = np.broadcast_to(np.asarray(gimbal_yaw_rad, float), (pos.shape[0],))
        pitch = np.broadcast_to(np.asarray(gimbal_pitch_rad, float), (pos.shape[0],))
        for i, sid in enumerate(np.atleast_1d(system_ids)):
            send(i, int(sid), self.render(pos[i], float(yaw[i]), float(pitch[i])), int(time_boot_us))

    def video_url(self, index: int) -> str | None:
        """Where vehicle ``index`` (0-based) publishes its video, or None (no standard stream)."""
        base = self.scenario.camera.video_base_port
        return None if base is None else f"udp://127.0.0.1:{base + index}"

    def _send_frame(self, index: int, sysid: int, image: np.ndarray, time_boot_us: int) -> None:
        from swarm_ctl.wire.frames import FrameSender

        if self._sender is None:
            self._sender = FrameSender(
                self.scenario.camera.render_port, jpeg_quality=self.scenario.camera.jpeg_quality
            )
        self._sender.send(sysid, time_boot_us, image)

    def _send_video(self, index: int, sysid: int, image: np.ndarray, time_boot_us: int) -> None:
        from swarm_ctl.wire.video import VideoPublisher

        pub = self._video.get(sysid)
        if pub is None:
            cam = self.cam_model
            pub = self._video[sysid] = VideoPublisher(
                self.video_url(index), cam.width_px, cam.height_px, self.scenario.camera.render_rate_hz)
        pub.send(image, time_boot_us / 1e6)

    def close(self) -> None:
        for pub in self._video.values():
            pub.close()
        self._video.clear()
        if self._sender is not None:
            self._sender.close()
            self._sender = None
