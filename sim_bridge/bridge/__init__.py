"""Bridge mode: the synthetic camera and target for *external* autopilots (PX4 SITL, another emulator).

* :mod:`~sim_bridge.bridge.camera_bridge` — :class:`CameraBridge` (``sim-bridge camera``);
* :mod:`~sim_bridge.bridge.external_vehicle` — what the bridge knows of one external autopilot;
* :mod:`~sim_bridge.bridge.messages` — the messages the bridge sends as its own systems;
* :mod:`~sim_bridge.bridge.gimbal_device` — a MAVLink gimbal device for PX4's gimbal manager.
"""
