"""The ground station: start, watch, stop, land / RTL / hold the swarm from any machine on the bus.

* :mod:`.station` the bus side: :class:`GroundStation` (commands with per-vehicle ACKs and retries,
  the agents' status reports, the GCS heartbeat)
* :mod:`.view`    the agents' reports as JSON-ready dicts and text lines (pure)
* :mod:`.cli`     ``swarm-ctl ground start | status | stop | land | rtl | hold | watch``

The wire format is the bus's (:mod:`swarm_ctl.bus.ground`, :mod:`swarm_ctl.bus.status`); docs/GROUND.md.
"""

from swarm_ctl.ground.station import CommandOutcome, GroundStation

__all__ = ["CommandOutcome", "GroundStation"]
