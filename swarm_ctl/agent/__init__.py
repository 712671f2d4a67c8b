"""The per-vehicle agent: lifecycle, control loop, detections, safety and mission CLI.

The swarm bus it talks to its neighbours on is :mod:`swarm_ctl.bus`.

Modules (one concern each):

* :mod:`.clock`          injectable clocks (wall, scaled, vehicle time) and a drift-free rate loop
* :mod:`.detector`       detections: CAMERA_TRACKING_IMAGE_STATUS and image-detector plug-ins
* :mod:`.safety`         pure safety functions and the failsafe state machine
* :mod:`.steplog`        per-step JSON-lines log per vehicle
* :mod:`.control_socket` runtime dir, PID file, endpoint locks and the Unix control socket
* :mod:`.perception`     detections → camera observations → the UKF; neighbours' estimates by CI
* :mod:`.control_step`   pure control step: failsafe mode + state + estimate → safe command
* :mod:`.stats`          counters and control-loop timing (``mission status``)
* :mod:`.lifecycle`      the lifecycle phases and the flight procedure (arm → take off → OFFBOARD → end)
* :mod:`.agent`          one vehicle's agent: connect, control loop, tick orchestration, bus publication,
                         status (one asyncio TaskGroup)
* :mod:`.mission`        many agents + control socket in one process
* :mod:`.cli_mission`    ``swarm-ctl mission start|status|stop``
"""
