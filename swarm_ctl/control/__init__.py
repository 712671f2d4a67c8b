"""Control laws: IBVS through the robot Jacobian, the predator-prey swarm term, saturation.

* :mod:`~swarm_ctl.control.ibvs`          — the law and :func:`~swarm_ctl.control.ibvs.compute_command` (the
  one control step, read top to bottom).
* :mod:`~swarm_ctl.control.ibvs_model`    — features, ``L_s``, the robot Jacobian, actuator scale, pointing.
* :mod:`~swarm_ctl.control.composition`   — the terms the law composes and their budget under the limits.
* :mod:`~swarm_ctl.control.task_priority` — weighted pseudo-inverse and task-priority resolution.
* :mod:`~swarm_ctl.control.gains`         — adaptive gain and the per-row λ.
* :mod:`~swarm_ctl.control.swarm`         — swarm term, hard separation, bearing spread, no-approach.
* :mod:`~swarm_ctl.control.saturation`    — speed / rate / acceleration / gimbal-range limits.
* :mod:`~swarm_ctl.control.velocity_trim` — the trim against the slow tail of PX4's velocity loop.
* :mod:`~swarm_ctl.control.accel_feedforward` — the acceleration sent with each setpoint (drag, lead).
* :mod:`~swarm_ctl.control.mount`, :mod:`~swarm_ctl.control.yaw` — camera mount model, yaw setpoints.
* :mod:`~swarm_ctl.control.checks`        — input checks of the public functions.
"""
