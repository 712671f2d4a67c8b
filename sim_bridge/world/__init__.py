"""Ground truth of the emulated world: what is, not what is reported (MAVLink only in the facade's
camera messages).

* :mod:`~sim_bridge.world.dynamics` — :class:`Fleet`, the vehicles' kinematics and gimbals;
* :mod:`~sim_bridge.world.target` — the ground target's motions;
* :mod:`~sim_bridge.world.battery` — the fleet's battery model;
* :mod:`~sim_bridge.world.world` — :class:`World`, target + camera + renderer of one scenario.
"""
