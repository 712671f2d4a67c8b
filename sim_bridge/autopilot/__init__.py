"""PX4's autopilot behaviour of one vehicle, as measured on PX4 SITL.

* :mod:`~sim_bridge.autopilot.modes` — mode numbers, command results, timings, the offboard setpoint;
* :mod:`~sim_bridge.autopilot.commander` — :class:`Px4Autopilot`, the commander / navigator mode machine;
* :mod:`~sim_bridge.autopilot.params` — the parameter store and protocol (``data/px4_params.json``);
* :mod:`~sim_bridge.autopilot.mission` — the mission protocol (stored, not flown).
"""
