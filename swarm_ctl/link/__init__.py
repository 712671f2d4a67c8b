"""The agent's link to its vehicle (endpoints live in :mod:`swarm_ctl.wire`)."""
