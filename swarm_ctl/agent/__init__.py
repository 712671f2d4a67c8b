"""The per-vehicle agent: lifecycle, control loop, swarm bus, detections, safety and mission CLI.

Modules (one concern each):

* :mod:`.clock`          injectable clocks (wall, scaled, vehicle time) and a drift-free rate loop
* :mod:`.peers`          the swarm bus (MAVLink over UDP multicast/broadcast) and the neighbour table
* :mod:`.detector`       detections: CAMERA_TRACKING_IMAGE_STATUS and image-detector plug-ins
* :mod:`.safety`         pure safety functions and the failsafe state machine
* :mod:`.steplog`        per-step JSON-lines log per vehicle
* :mod:`.control_socket` runtime dir, PID file, endpoint locks and the Unix control socket
* :mod:`.agent`          one vehicle's lifecycle and control loop (one asyncio TaskGroup)
* :mod:`.mission`        many agents + control socket in one process
* :mod:`.cli_mission`    ``swarm-ctl mission start|status|stop``
"""
