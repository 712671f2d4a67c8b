"""The wire: what the agent, the bus and the emulator share to speak MAVLink and move frames.

No control or estimation logic lives here, and nothing here imports the rest of ``swarm_ctl``
except :mod:`swarm_ctl.errors`; ``sim_bridge`` meets ``swarm_ctl`` only through this package,
:mod:`swarm_ctl.geometry`, :mod:`swarm_ctl.errors` and the validated schema in :mod:`swarm_ctl.config`.

* :mod:`.url` — endpoint URLs (udpin, udpout, tcpin, tcpout, serial) parsed once;
* :mod:`.endpoint` — the MAVLink half every endpoint shares (codecs, batching, faults, delivery);
* :mod:`.udp` — the asyncio UDP endpoint; :mod:`.stream` — TCP, serial and pty endpoints,
  with :mod:`.framing` (resynchronising stream framer); :mod:`.connect` — open any URL;
* :mod:`.signing` — MAVLink 2 signing keys, codecs and the receive-side check;
* :mod:`.px4_modes` — PX4's HEARTBEAT ``custom_mode`` encoding;
* :mod:`.frames` — the camera-frame datagram transport;
* :mod:`.ratelog` — :class:`~.ratelog.RateLimitedLog`, one log line per fault kind per interval.
"""
