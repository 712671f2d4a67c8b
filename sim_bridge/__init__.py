"""The PX4-compatible emulator (``sim-bridge``): N PX4-like vehicles, the ground target and the
synthetic camera, on PX4 SITL's MAVLink wire layout.

Subpackages (each imports only those listed before it, :mod:`~sim_bridge.scenario` and
:mod:`~sim_bridge.ports`; from ``swarm_ctl`` only ``wire`` / ``geometry`` / ``errors`` / ``config``):

* :mod:`sim_bridge.sensors` — the synthetic camera and the frame renderer;
* :mod:`sim_bridge.world` — ground truth: fleet kinematics, target motions, battery, and the
  per-scenario :class:`~sim_bridge.world.world.World` facade (target + camera + renderer);
* :mod:`sim_bridge.autopilot` — PX4's commander / modes, parameters, missions;
* :mod:`sim_bridge.mavlink` — the MAVLink face: rates, stream scheduler, message builders,
  fleet-wide payloads, framing, links, the vehicle's message dispatch and command handlers;
* :mod:`sim_bridge.bridge` — the camera bridge and gimbal device for external autopilots;
* :mod:`sim_bridge.conformance` — the PX4 comparison harness (tools and tests only).

Top-level modules: :mod:`~sim_bridge.scenario` (scenario config), :mod:`~sim_bridge.ports`
(PX4's port layout), :mod:`~sim_bridge.runner` (the asyncio emulator process),
:mod:`~sim_bridge.px4_sitl` (launching real PX4 SITL), :mod:`~sim_bridge.cli` (``sim-bridge``).
"""
