"""swarm-ctl: decentralised IBVS + predator-prey swarm control of PX4 multirotors.

Pure maths lives in ``geometry``, ``control``, ``estimation`` and ``metrics`` (numpy/scipy/filterpy
only); I/O (MAVLink link, asyncio agent, CLI) lives in thin layers around it.
"""

__version__ = "0.1.0"
