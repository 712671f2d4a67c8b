"""What the emulated vehicles sense of the world.

* :mod:`~sim_bridge.sensors.camera` — the synthetic camera: detections of the target box
  (projection in :mod:`swarm_ctl.geometry.box`), CAMERA_TRACKING_IMAGE_STATUS, CAMERA_INFORMATION;
* :mod:`~sim_bridge.sensors.render` — rendered camera frames and the red-target detector.
"""
