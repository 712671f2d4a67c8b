"""Reading the autopilot's parameters: PARAM_REQUEST_READ by name → PARAM_VALUE.

:class:`Params` is the link's parameter part. PX4 answers a PARAM_REQUEST_READ (``param_index``
−1, the name) with one PARAM_VALUE on the link that asked; a name it does not have gets no answer
(measured, docs/PX4.md). Requests for several names go out together and the unanswered ones are
re-sent every ``retry_s`` until ``timeout_s``; integer values arrive byte-wise
(:mod:`swarm_ctl.wire.params`).
"""

from __future__ import annotations

import asyncio
from collections.abc import Iterable

from pymavlink.dialects.v20 import common as mavlink

from swarm_ctl.errors import LinkTimeout
from swarm_ctl.link.core import LinkCore
from swarm_ctl.wire.params import decode_bytewise


def param_id(msg: mavlink.MAVLink_param_value_message) -> str:
    """PARAM_VALUE's name as text (16 chars, NUL-padded when shorter)."""
    pid = msg.param_id
    return (pid.decode("ascii", "replace") if isinstance(pid, bytes) else str(pid)).rstrip("\x00")


class Params:
    """The parameter part of ``core``'s link."""

    def __init__(self, core: LinkCore) -> None:
        self._core = core

    async def read(self, names: Iterable[str], *, timeout_s: float = 3.0,
                   retry_s: float = 0.5) -> dict[str, float]:
        """The values of ``names`` the autopilot reports within ``timeout_s`` (integer types as int);
        a name missing from the result got no answer (unknown to the autopilot, or the link lost it)."""
        core = self._core
        core._check_fault()
        wanted = set(names)
        got: dict[str, float] = {}
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        with core.subscriptions.subscribe("PARAM_VALUE", component=core.autopilot_component_id,
                                          system=-1, maxsize=256) as sub:
            while wanted - got.keys() and loop.time() < deadline:
                for name in sorted(wanted - got.keys()):
                    core._send(mavlink.MAVLink_param_request_read_message(
                        core.target_system, core.autopilot_component_id, name.encode("ascii"), -1))
                resend_at = min(deadline, loop.time() + retry_s)
                while wanted - got.keys() and loop.time() < resend_at:
                    try:
                        msg = await sub.get(timeout_s=max(0.0, resend_at - loop.time()))
                    except LinkTimeout:
                        break
                    name = param_id(msg)
                    if name in wanted:
                        got[name] = decode_bytewise(msg.param_value, msg.param_type)
        return got
