"""The wire: what the agent, the bus and the emulator share to speak MAVLink and move frames.

No control or estimation logic lives here, and nothing here imports the rest of ``swarm_ctl``
except :mod:`swarm_ctl.errors`; ``sim_bridge`` meets ``swarm_ctl`` only through this package,
:mod:`swarm_ctl.geometry`, :mod:`swarm_ctl.errors` and the validated schema in :mod:`swarm_ctl.config`.

* :mod:`.udp` — the asyncio MAVLink 2 endpoint (URL parsing, per-sender codecs, fault counting);
* :mod:`.signing` — MAVLink 2 signing keys, codecs and the receive-side check;
* :mod:`.px4_modes` — PX4's HEARTBEAT ``custom_mode`` encoding;
* :mod:`.frames` — the camera-frame datagram transport;
* :mod:`.ratelog` — :class:`~.ratelog.RateLimitedLog`, one log line per fault kind per interval.
"""
