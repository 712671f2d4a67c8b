"""The link's side of MAVLink 2 signing: provisioning, the receive check, refusing the vehicle.

With ``LinkConfig.signing_key`` set, signing is *required* on the link. :class:`LinkSigning`
builds the SETUP_SIGNING the link sends each heartbeat period until the autopilot's HEARTBEATs
arrive signed, checks every received frame (signature, then a per-stream monotonic timestamp)
before anything else sees it, counts the rejected ones by reason, and decides when a vehicle
that keeps sending unsigned HEARTBEATs is refused (:class:`SigningError`). The keys, codecs and
the check itself are :mod:`swarm_ctl.wire.signing`; signing our own output is done in the codec
when the link starts (:func:`swarm_ctl.wire.signing.enable_signing`).
"""

from __future__ import annotations

import collections
import logging
from collections.abc import Callable

from pymavlink.dialects.v20 import common as mavlink

from swarm_ctl.errors import LinkError
from swarm_ctl.wire.signing import SignatureCheck, signing_timestamp

log = logging.getLogger(__name__)

MAVLinkMessage = mavlink.MAVLink_message


class SigningError(LinkError):
    """Signing is required on this link and the vehicle does not sign (or signs with another key)."""


class LinkSigning:
    """Required signing on one link. ``notify()`` wakes the link's waiters (``wait_ready`` decides
    on a refusal when an unsigned autopilot HEARTBEAT arrives, which changes no state)."""

    def __init__(self, *, name: str, key: bytes, target_system: int, autopilot_component_id: int,
                 refuse_after: int, notify: Callable[[], None]) -> None:
        self.name = name
        self.key = key
        self.target_system = target_system
        self.autopilot_component_id = autopilot_component_id
        self.refuse_after = refuse_after
        self._notify = notify
        self._check = SignatureCheck(key)
        #: rejected frames, reason -> count
        self.rejected: collections.Counter[str] = collections.Counter()
        self.signed_autopilot_hb = 0
        self._unsigned_autopilot_hb = 0

    def setup_signing_message(self) -> mavlink.MAVLink_setup_signing_message:
        """SETUP_SIGNING (256) to the autopilot: our key and timestamp (repeated each heartbeat period
        until the autopilot's HEARTBEATs arrive signed). It travels in clear: provision over a trusted
        link (docs/LINK.md)."""
        return mavlink.MAVLink_setup_signing_message(self.target_system, self.autopilot_component_id,
                                                     list(self.key), signing_timestamp())

    def accept(self, msg: MAVLinkMessage) -> bool:
        """Check one received frame; a rejected one is counted (and never handled or delivered)."""
        if msg.get_msgId() < 0:
            return False  # BAD_DATA / unknown: the endpoint counts those
        reason = self._check.check(msg)
        autopilot_hb = (msg.get_srcSystem() == self.target_system and msg.get_msgId() == 0
                        and msg.get_srcComponent() == self.autopilot_component_id)
        if reason is None:
            if autopilot_hb and not self.signed_autopilot_hb:
                log.info("%s: the autopilot signs its messages (signing verified)", self.name)
            self.signed_autopilot_hb += autopilot_hb
            return True
        if not self.rejected:
            log.warning("%s: dropping a %s frame from %d/%d (%s); signing is required on this link",
                        self.name, msg.get_type(), msg.get_srcSystem(), msg.get_srcComponent(), reason)
        self.rejected[reason] += 1
        if autopilot_hb and reason == "unsigned":
            self._unsigned_autopilot_hb += 1
            self._notify()  # wait_ready() decides whether to refuse the vehicle
        return False

    def summary(self) -> str:
        rej = ", ".join(f"{n} {k}" for k, n in sorted(self.rejected.items())) or "none"
        return f"{self.signed_autopilot_hb} signed autopilot HEARTBEATs, rejected: {rej}"

    def refusal(self) -> str | None:
        """Why the vehicle is refused under required signing (None: not (yet) decided)."""
        if self.signed_autopilot_hb:
            return None
        if self._unsigned_autopilot_hb >= self.refuse_after:
            return (f"{self.name}: signing is required (link_signing) but system {self.target_system} does "
                    f"not sign: {self._unsigned_autopilot_hb} unsigned HEARTBEATs after SETUP_SIGNING "
                    "(PX4 has no MAVLink signing; ArduPilot does — docs/LINK.md)")
        return None

    @property
    def status(self) -> dict[str, object]:
        """For status output: verified?, rejections by reason."""
        return {"required": True, "verified": self.signed_autopilot_hb > 0,
                "rejected_by_reason": dict(sorted(self.rejected.items()))}
