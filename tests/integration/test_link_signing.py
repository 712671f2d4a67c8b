"""Vehicle-link signing over real loopback UDP: an autopilot that signs (the scripted peer answering
SETUP_SIGNING as ArduPilot does) is accepted and an unsigned impostor is dropped; one that does not
sign — the scripted peer, the emulator, and real PX4 SITL (which has no MAVLink signing) — is
refused with SigningError when signing is required."""

from __future__ import annotations

import asyncio
import dataclasses

import pytest
from pymavlink.dialects.v20 import common as mavlink

from sim_bridge.px4_sitl import Px4Sitl, px4_sitl_missing_reason
from swarm_ctl.link import LinkConfig, VehicleLink
from swarm_ctl.link.signing import SigningError
from swarm_ctl.wire.signing import SignatureCheck, enable_signing, is_signed_frame
from swarm_ctl.wire.udp import MavlinkEndpoint
from tests.integration.test_link_scripted import FAST, SYSID, ScriptedPX4
from tests.support import run_async

KEY = bytes(range(40, 72))
SIGNED = dataclasses.replace(FAST, signing_key=KEY)


@dataclasses.dataclass
class SigningPX4(ScriptedPX4):
    """The scripted PX4-like peer plus MAVLink signing as ArduPilot implements it: SETUP_SIGNING
    (256) addressed to it installs the key; from then on it signs everything it sends."""

    signing_setups: list = dataclasses.field(default_factory=list)

    def _on_msg(self, msg, addr):
        if msg.get_type() == "SETUP_SIGNING" and msg.target_system == self.sysid:
            self.signing_setups.append(msg)
            enable_signing(self.ep.codec(self.sysid, 1), bytes(msg.secret_key), 0)
            return
        super()._on_msg(msg, addr)


async def _pair(peer: ScriptedPX4, config: LinkConfig):
    link = await VehicleLink("udpin://127.0.0.1:0", SYSID, config=config).start()
    await peer.start(link.endpoint.local_address)
    return link, peer


@run_async(20)
async def test_signing_autopilot_is_accepted_and_an_unsigned_impostor_dropped():
    link, peer = await _pair(SigningPX4(), SIGNED)
    impostor = await MavlinkEndpoint.open(("127.0.0.1", 0), remote=link.endpoint.local_address)
    try:
        st = await link.wait_ready(5.0)
        assert st.home is not None and bytes(peer.signing_setups[0].secret_key) == KEY
        assert link.signing_status["verified"] is True
        # everything we send is signed with the key (the peer's own parser does not check)
        chk = SignatureCheck(KEY)
        assert peer.received_heartbeats and all(
            is_signed_frame(m.get_msgbuf()) and chk.check(m) is None for m in peer.received_heartbeats[-3:])
        # an unsigned frame claiming to be the autopilot: dropped, counted, state unchanged
        n0 = link.signing_rejected["unsigned"]
        fake = mavlink.MAVLink_local_position_ned_message(1, 500.0, 500.0, -99.0, 0, 0, 0)
        for _ in range(5):
            impostor.send(fake, SYSID, 1)
        await asyncio.sleep(0.2)
        assert link.signing_rejected["unsigned"] >= n0 + 5
        assert link.state.pos_ned_m[0] == pytest.approx(1.0)  # the peer's genuine position
        await link.set_message_interval("ATTITUDE", 10.0)     # signed commands are ACKed
    finally:
        impostor.close()
        peer.stop()
        await link.close()


@run_async(20)
async def test_autopilot_that_does_not_sign_is_refused():
    link, peer = await _pair(ScriptedPX4(), SIGNED)  # ignores SETUP_SIGNING, like PX4
    try:
        with pytest.raises(SigningError, match="does not sign"):
            await link.wait_ready(10.0)
        assert link.signing_status["verified"] is False
        assert link.signing_rejected["unsigned"] > 0
    finally:
        peer.stop()
        await link.close()


_PX4_MISSING = px4_sitl_missing_reason()


@pytest.mark.skipif(_PX4_MISSING is not None, reason=f"real PX4 SITL not available: {_PX4_MISSING}")
@pytest.mark.timeout(90)
def test_real_px4_sitl_does_not_sign_after_setup_signing():
    """Measured on PX4 SITL (commit a70a558): SETUP_SIGNING is ignored, PX4 keeps sending unsigned
    frames, and it ACKs our signed commands without checking them (no MAVLink signing in PX4)."""

    async def main(port: int, sysid: int) -> None:
        link = await VehicleLink(f"udpout://127.0.0.1:{port}", sysid,
                                 config=LinkConfig(signing_key=KEY)).start()
        try:
            with pytest.raises(SigningError, match="does not sign"):
                await link.wait_ready(40.0)
            assert link.signing_rejected["unsigned"] > 10 and not link.signing_status["verified"]
        finally:
            await link.close()

    with Px4Sitl() as sitl:
        p = sitl.start(1)[0]
        asyncio.run(asyncio.wait_for(main(p.api_local, p.system_id), 60))
