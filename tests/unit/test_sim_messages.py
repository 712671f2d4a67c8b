"""Every message the emulator can send (streams and REQUEST_MESSAGE answers) builds and encodes,
and decodes back with the same id — including the raw frames pymavlink cannot encode."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import common as M

from sim_bridge.mavlink import builders
from sim_bridge.mavlink.fields import RawMessage
from sim_bridge.mavlink.fleet_payloads import VECTORISED
from sim_bridge.mavlink.framing import pack_v2
from sim_bridge.mavlink.msgids import GIMBAL_IDS
from sim_bridge.runner import RunnerConfig, SimRunner
from sim_bridge.scenario import resolve_scenario


@pytest.fixture(scope="module")
def vehicle():
    sim = SimRunner(RunnerConfig(scenario=resolve_scenario("px4_sitl")))
    sim.geo.update(0, sim.fleet.reported_pos_ned_m())  # what the physics step does
    return sim.vehicles[0]


@pytest.mark.parametrize("msgid", sorted(builders.BUILDABLE))
def test_builds_encodes_and_decodes(vehicle, msgid):
    msg = builders.build(msgid, vehicle, 5.0)
    if msgid in GIMBAL_IDS:  # px4_sitl has no gimbal, as PX4 SITL: none of these
        assert msg is None
        return
    assert msg is not None
    mav = M.MAVLink(None, srcSystem=1, srcComponent=1)
    frame = pack_v2(msg, mav)
    parser = M.MAVLink(None)
    parser.robust_parsing = True
    out = parser.parse_buffer(frame)
    assert out and len(out) == 1
    got = out[0]
    if got.get_type().startswith("UNKNOWN_"):  # no pymavlink decoder: frame intact
        assert got.get_type() == f"UNKNOWN_{msgid}"
    else:
        assert got.get_msgId() == msgid


def test_raw_frames_have_px4_crc():
    """CURRENT_MODE as PX4 sends it in HOLD (captured frame's payload + CRC extra 193)."""
    raw = RawMessage(436, "CURRENT_MODE", 193, bytes.fromhex("0000040300000403"))
    mav = M.MAVLink(None, srcSystem=1, srcComponent=1)
    frame = pack_v2(raw, mav)
    assert frame[7:10] == bytes((436 & 0xFF, 436 >> 8, 0))
    body = frame[1:-2]
    assert int.from_bytes(frame[-2:], "little") == M.x25crc(body + bytes((193,))).crc


@pytest.mark.parametrize("scenario", ["px4_sitl", "paper"])
def test_streamed_payloads_are_byte_identical_to_pymavlink(scenario):
    """The streamed form (``build_payload``, framed by ``pack_v2``) of every message, on the ground
    and in the air with a gimbal, equals pymavlink's own ``msg.pack(mav)`` of the built message."""
    sim = SimRunner(RunnerConfig(scenario=resolve_scenario(scenario)))
    sim._physics_step(0.02)
    sim.geo.update(1, sim.fleet.reported_pos_ned_m())
    sim.snap.update(1, sim.fleet)
    checked = 0
    for v in sim.vehicles:
        for msgid in sorted(builders.BUILDABLE):
            v.ping_seq = 41  # PING counts its builds: the same sequence for both forms
            msg = builders.build(msgid, v, 7.25)
            v.ping_seq = 41
            fast = builders.build_payload(msgid, v, 7.25)
            assert (msg is None) == (fast is None), msgid
            if msg is None:
                continue
            for seq in (0, 200):
                a = M.MAVLink(None, srcSystem=v.sysid, srcComponent=1)
                b = M.MAVLink(None, srcSystem=v.sysid, srcComponent=1)
                a.seq = b.seq = seq
                assert pack_v2(fast, a) == msg.pack(b), (scenario, msgid)
            checked += 1
    assert checked >= 3 * 30


def test_fleet_wide_builders_equal_the_per_vehicle_ones():
    """FleetStreams (one numpy pass per message id and tick) gives every vehicle the very bytes of
    the per-vehicle builder — over random states: in the air, on the ground, NaN setpoints, negative
    yaw, motors on and off."""
    import numpy as np

    from sim_bridge.scenario import with_vehicle_count

    sim = SimRunner(RunnerConfig(scenario=with_vehicle_count(resolve_scenario("paper"), 12)))
    f = sim.fleet
    rng = np.random.default_rng(7)
    for trial in range(25):
        f.pos_ned_m[:] = rng.normal(0, 300, (f.n, 3))
        f.pos_ned_m[: f.n // 3, 2] = 0.0
        f.vel_ned_m_s[:] = rng.normal(0, 6, (f.n, 3))
        f.roll_rad[:], f.pitch_rad[:] = rng.normal(0, 0.3, f.n), rng.normal(0, 0.3, f.n)
        f.yaw_rad[:] = rng.uniform(-np.pi, np.pi, f.n)
        f.yaw_rate_rad_s[:] = rng.normal(0, 0.5, f.n)
        f.sp_pos_ned_m[:] = rng.normal(0, 100, (f.n, 3))
        f.sp_pos_ned_m[rng.random((f.n, 3)) < 0.3] = np.nan
        f.sp_vel_ned_m_s[:] = rng.normal(0, 3, (f.n, 3))
        f.sp_yaw_rad[:] = np.where(rng.random(f.n) < 0.3, np.nan, rng.uniform(-3, 3, f.n))
        f.motors_on[:] = rng.random(f.n) < 0.5
        sim.geo.update(trial + 1, f.reported_pos_ned_m())  # step 0 is the runner's initial snapshot
        sim.snap.update(trial + 1, f)
        t = 3.0 + 17.123 * trial
        sim.fleet_streams.begin_tick(t)
        for v in sim.vehicles:
            for msgid in sorted(VECTORISED):
                fast = sim.fleet_streams.payload(msgid, v.i)
                ref = builders.build_payload(msgid, v, t)
                assert (fast.msgid, fast.crc_extra, fast.data) == (ref.msgid, ref.crc_extra, ref.data), (
                    trial, v.i, msgid)


def test_fleet_wide_payloads_rebuild_state_per_physics_step_and_time_per_tick():
    """Within one physics step the state fields are reused and only the time field follows the
    tick; a new physics step rebuilds them — both equal the per-vehicle builder at that moment."""
    sim = SimRunner(RunnerConfig(scenario=resolve_scenario("paper")))
    fs, v = sim.fleet_streams, sim.vehicles[1]

    def check(t: float) -> None:
        fs.begin_tick(t)
        for msgid in sorted(VECTORISED):
            assert fs.payload(msgid, v.i).data == builders.build_payload(msgid, v, t).data, (t, msgid)

    sim.geo.update(1, sim.fleet.reported_pos_ned_m())
    sim.snap.update(1, sim.fleet)
    check(5.00)
    check(5.01)  # same step, next tick: new time, same state
    sim._physics_step(0.02)
    sim.fleet.yaw_rad[:] += 0.5  # a state change the next snapshot must carry
    sim.geo.update(2, sim.fleet.reported_pos_ned_m())
    sim.snap.update(2, sim.fleet)
    check(5.02)
