"""The emulated vehicles' MAVLink face: what goes on the wire and how input is dispatched.

* :mod:`~sim_bridge.mavlink.msgids` — the message ids;
* :mod:`~sim_bridge.mavlink.rates` — default stream rates per link and profile;
* :mod:`~sim_bridge.mavlink.scheduler` — the per-link stream scheduler (MESSAGE_INTERVAL);
* :mod:`~sim_bridge.mavlink.snapshot` — per-step state copies and the geodetic cache the builders read;
* :mod:`~sim_bridge.mavlink.fields` — shared field encoders (time stamps, quaternion, raw messages);
* :mod:`~sim_bridge.mavlink.build_system`, :mod:`~sim_bridge.mavlink.build_position`,
  :mod:`~sim_bridge.mavlink.build_gimbal` — per-vehicle message builders by family;
* :mod:`~sim_bridge.mavlink.builders` — the ``msgid -> builder`` table, message / payload;
* :mod:`~sim_bridge.mavlink.fleet_payloads` — the high-rate streams built fleet-wide (byte-identical);
* :mod:`~sim_bridge.mavlink.framing` — the fast MAVLink v2 framer;
* :mod:`~sim_bridge.mavlink.link` — one UDP endpoint of a vehicle and its schedule;
* :mod:`~sim_bridge.mavlink.commands` — COMMAND_LONG / INT handlers (``MAV_CMD -> handler`` table),
  setpoint and gimbal input;
* :mod:`~sim_bridge.mavlink.vehicle` — :class:`SimVehicle`: message-type dispatch, outputs, telemetry;
* :mod:`~sim_bridge.mavlink.target_system` — the ground target as its own MAVLink system.
"""
