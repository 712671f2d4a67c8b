"""Agent against the emulator over real loopback UDP: lifecycle, wire contract, failsafes.

The emulator runs in a subprocess at ``SIM_SPEED`` × real time; the mission runs in the test's
event loop (``Mission``, as ``swarm-ctl mission start`` does). Waits are on in-process state with
deadlines; rates are measured against the agent's *vehicle* clock, never the wall clock.
"""

import asyncio
import os
import signal
import subprocess
import sys
import time
from collections import Counter

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from swarm_ctl.agent.lifecycle import Phase
from swarm_ctl.agent.mission import Mission
from swarm_ctl.agent.safety import Mode
from swarm_ctl.agent.streams import UNUSED_STREAMS
from swarm_ctl.config import MissionConfig, load_yaml
from swarm_ctl.geometry.frames import LocalGeodetic
from swarm_ctl.link.codec import ACCEL_XY_BITS, VELOCITY_YAW_RATE_TYPE_MASK
from tests.integration.test_agent_harness import (
    ROOT,
    Tap,
    emulator,
    mission_yaml,
    wait_until,
    write_scenario,
)
from tests.ports import free_udp_ports

pytestmark = pytest.mark.timeout(90)


def _mission(tmp_path, ports, **kw) -> Mission:
    bus_port = free_udp_ports(1)[0]
    path = mission_yaml(tmp_path / "mission.yaml", ports, log_dir=tmp_path / "logs", bus_port=bus_port, **kw)
    cfg = load_yaml(path, MissionConfig)
    return Mission(cfg, name="t", runtime=str(tmp_path / "rt"), handle_signals=False)


async def _record_modes(agent, modes: list) -> None:
    """Append (monotonic s, mode, altitude above home) of the agent's link mirror every 20 ms."""
    while True:
        st = agent.link.state
        modes.append((time.monotonic(), st.mode_name, st.altitude_above_home_m or 0.0))
        await asyncio.sleep(0.02)


def _tracking(a) -> bool:
    return a.phase is Phase.TRACKING and a.decision.mode is Mode.TRACK and a.stats.detections > 5


def test_one_vehicle_start_offboard_track_stop_landed_with_wire_checks(tmp_path):
    agent_port, tap_port = free_udp_ports(2)
    scen = write_scenario(tmp_path / "scen.yaml", n=1)

    async def main():
        tap = await Tap(tap_port, agent_port, emu_ids=[]).open()
        mission = _mission(tmp_path, [agent_port])
        agent = mission.agents[0]
        task = asyncio.create_task(mission.run())
        try:
            await wait_until(lambda: _tracking(agent), 40, "vehicle1 tracking in OFFBOARD")
            assert agent.link.state.mode_name == "OFFBOARD" and agent.link.state.armed
            await wait_until(lambda: agent.perception.have_estimate and agent.last_errors["e_a"] is not None,
                             10, "estimate")
            # setpoint rate on the wire, per second of *vehicle* time (10 Hz nominal = 1/Δt)
            t0, n0, k0 = agent.clock.now(), len(tap.setpoints), len(tap.emu_ids)
            await wait_until(lambda: agent.clock.now() - t0 >= 3.0, 10, "3 s of vehicle time")
            span = agent.clock.now() - t0
            rate = (len(tap.setpoints) - n0) / span
            assert 7.0 <= rate <= 14.0, rate
            # the streams the agent reads at telemetry_rate_hz (50), the ones it never reads stopped
            got = Counter(i for _, i in tap.emu_ids[k0:])
            for name in ("LOCAL_POSITION_NED", "ATTITUDE"):
                assert 35.0 <= got[getattr(mavlink2, f"MAVLINK_MSG_ID_{name}")] / span <= 65.0, (name, got)
            for name in UNUSED_STREAMS:
                assert got[getattr(mavlink2, f"MAVLINK_MSG_ID_{name}")] == 0, (name, got)
            masks = {(m, f) for _, m, f, _ in tap.setpoints}
            # velocity + yaw rate + the drag feed-forward (missions: with a gimbal) = 0x0507, LOCAL_NED
            assert masks == {(VELOCITY_YAW_RATE_TYPE_MASK & ~ACCEL_XY_BITS, 1)}
            assert all(np.all(np.isfinite(v)) for *_, v in tap.setpoints)
            assert all(np.all(np.isfinite(a)) for a in tap.setpoint_accels)
            assert tap.gimbal > 0
            mission.request_stop("test")
            rc = await asyncio.wait_for(task, 40)
        finally:
            if not task.done():
                task.cancel()
            tap.close()
        assert rc == 0
        assert agent.phase is Phase.LANDED and agent.link.state.armed is False
        st = agent.status()
        assert st["end_result"] == "landed" and st["setpoints"] > 20

    with emulator(scen, tap_port, 1):
        asyncio.run(main())
    # the per-step log exists and carries the metrics
    from swarm_ctl.agent.steplog import read_steps
    rows = read_steps(tmp_path / "logs" / "vehicle1.jsonl")
    tracked = [r for r in rows if r["mode"] == "track" and r["e_a"] is not None]
    assert tracked and {"e_x", "e_y", "e_z", "cmd_vel_ned_m_s", "meas_vel_ned_m_s", "target_cov_trace",
                        "neighbours"} <= set(tracked[-1])


@pytest.mark.parametrize("part", ["drag", "lead"])
def test_the_acceleration_feed_forward_goes_out_with_every_setpoint(tmp_path, part):
    """Each SET_POSITION_TARGET_LOCAL_NED carries its acceleration feed-forward with AX/AY used
    (0x0507), and the emulator (which models it, as PX4 adds it to its velocity loop) flies it.
    drag: ``control.drag_feedforward_1_s`` d (without its low-pass) sends a_ff = d·v_xy; lead:
    ``control.lead_feedforward_gain`` κ = 1 (without its low-pass) the setpoint's rate of change
    (v_k − v_{k−1})/Δt, Δt the agent's interval between setpoints (≈ the 0.1 s control period)."""
    agent_port, tap_port = free_udp_ports(2)
    scen = write_scenario(tmp_path / "scen.yaml", n=1)
    d, kappa = (0.8, 0.0) if part == "drag" else (0.0, 1.0)

    async def main():
        tap = await Tap(tap_port, agent_port).open()
        mission = _mission(tmp_path, [agent_port],
                           control=f"drag_feedforward_1_s: {d}, drag_feedforward_filter_s: 0, "
                                   f"lead_feedforward_gain: {kappa}, lead_feedforward_filter_s: 0")
        agent = mission.agents[0]
        task = asyncio.create_task(mission.run())
        try:
            await wait_until(lambda: _tracking(agent), 40, "vehicle1 tracking in OFFBOARD")
            n0 = len(tap.setpoints)
            await wait_until(lambda: len(tap.setpoints) > n0 + 30, 10, "30 tracking setpoints")
            sent = list(zip(tap.setpoints[n0:], tap.setpoint_accels[n0:], strict=True))
            assert {m for (_, m, _, _), _ in sent} == {VELOCITY_YAW_RATE_TYPE_MASK & ~ACCEL_XY_BITS}
            if part == "drag":
                for (*_, v), a in sent:
                    assert a == pytest.approx((d * v[0], d * v[1]), abs=1e-4)
            else:
                leads = []
                for ((*_, v0), _), ((*_, v1), a) in zip(sent[:-1], sent[1:], strict=True):
                    dv = np.subtract(v1[:2], v0[:2])
                    if np.linalg.norm(dv) > 0.02:  # a changing setpoint: a_ff ∥ Δv, |a_ff| = |Δv|/Δt
                        dt = float(np.linalg.norm(dv) / max(np.linalg.norm(a), 1e-9))
                        assert np.dot(a, dv) > 0.99 * np.linalg.norm(a) * np.linalg.norm(dv)
                        leads.append(dt)
                assert len(leads) > 10 and 0.07 < float(np.median(leads)) < 0.13
            assert agent.link.state.mode_name == "OFFBOARD"
            mission.request_stop("test")
            rc = await asyncio.wait_for(task, 40)
        finally:
            if not task.done():
                task.cancel()
            tap.close()
        assert rc == 0 and agent.phase is Phase.LANDED

    with emulator(scen, tap_port, 1):
        asyncio.run(main())


def test_offboard_takeoff_arms_enters_offboard_on_the_ground_and_climbs_straight_to_the_handover(tmp_path):
    """``takeoff_mode: offboard`` (the default): no NAV_TAKEOFF; armed, OFFBOARD on the ground, and the
    agent's own setpoints climb straight up at ``limits.max_speed_up_m_s`` (nothing horizontal) to
    ``takeoff_handover_m``; above it the law flies, and the climb goes on to the mission altitude."""
    agent_port, tap_port = free_udp_ports(2)
    scen = write_scenario(tmp_path / "scen.yaml", n=1, altitude_m=30.0)

    async def main():
        tap = await Tap(tap_port, agent_port).open()
        tap.truth = []
        mission = _mission(tmp_path, [agent_port], altitude_m=30.0, extra="takeoff_handover_m: 12.0")
        agent = mission.agents[0]
        modes: list[tuple[float, str, float]] = []  # (monotonic s, mode, altitude above home)
        watcher = asyncio.create_task(_record_modes(agent, modes))
        task = asyncio.create_task(mission.run())
        try:
            await wait_until(lambda: _tracking(agent), 40, "vehicle1 tracking in OFFBOARD")
            await wait_until(lambda: (agent.link.state.altitude_above_home_m or 0.0) > 20.0, 30,
                             "climbing on past the handover")
            mission.request_stop("test")
            rc = await asyncio.wait_for(task, 40)
        finally:
            watcher.cancel()
            if not task.done():
                task.cancel()
            tap.close()
        assert rc == 0
        assert mavlink2.MAV_CMD_NAV_TAKEOFF not in {cmd for _, cmd in tap.commands}
        assert "TAKEOFF" not in {m for _, m, _ in modes}
        ob = [(t, h) for t, m, h in modes if m == "OFFBOARD"]
        assert ob and ob[0][1] < 1.0  # OFFBOARD while still on the ground
        # every setpoint the agent sent from OFFBOARD up to the handover height: straight up at 3 m/s
        t_truth = np.array([t for t, _, _ in tap.truth])
        h_truth = -np.array([xyz[2] for _, _, xyz in tap.truth])
        t_handover = t_truth[np.argmax(h_truth >= 12.0)]
        climb = [v for ts, *_, v in tap.setpoints if ob[0][0] <= ts < t_handover - 0.2]
        assert len(climb) > 10
        assert all(abs(v[0]) < 1e-6 and abs(v[1]) < 1e-6 and abs(v[2] + 3.0) < 1e-6 for v in climb), climb[:3]
        # and the vehicle flew it (the emulator's truth): no horizontal drift below the handover
        xy = np.array([xyz[:2] for _, _, xyz in tap.truth])
        low = t_truth < t_handover
        assert np.max(np.hypot(*(xy[low] - xy[0]).T)) < 0.5
        # above it the law's setpoints, horizontal among them
        later = [v for ts, *_, v in tap.setpoints if ts > t_handover + 0.1]
        assert later and max(np.hypot(v[0], v[1]) for v in later) > 0.5

    with emulator(scen, tap_port, 1):
        asyncio.run(main())


def test_mission_stop_during_the_offboard_climb_out_lands_and_disarms(tmp_path):
    """``mission stop`` while the OFFBOARD take-off still climbs straight up: the agent leaves
    OFFBOARD with the end action (land) and the vehicle is on the ground, disarmed, never having
    flown the law's setpoints."""
    agent_port = free_udp_ports(1)[0]
    scen = write_scenario(tmp_path / "scen.yaml", n=1, altitude_m=40.0)

    async def main():
        mission = _mission(tmp_path, [agent_port], altitude_m=40.0, extra="takeoff_handover_m: 30.0")
        agent = mission.agents[0]
        peak = 0.0
        task = asyncio.create_task(mission.run())
        try:
            await wait_until(lambda: agent.phase is Phase.TAKEOFF
                             and (agent.link.state.altitude_above_home_m or 0.0) > 8.0, 40, "climbing out")
            mission.request_stop("test")
            while not task.done():
                peak = max(peak, agent.link.state.altitude_above_home_m or 0.0)
                await asyncio.sleep(0.02)
            rc = await asyncio.wait_for(task, 60)
        finally:
            if not task.done():
                task.cancel()
        assert rc == 0
        assert agent.phase is Phase.LANDED and agent.link.state.armed is False
        assert agent.end_result == "landed" and peak < 30.0

    with emulator(scen, agent_port, 1):
        asyncio.run(main())


def test_navigator_takeoff_prestream_streams_during_the_climb_and_hands_over_at_the_height(tmp_path):
    """``takeoff_mode: navigator`` with ``takeoff_prestream``: setpoints flow from the take-off
    command on (PX4 ignores them outside OFFBOARD), so OFFBOARD is asked for once
    ``takeoff_handover_m`` is reached, without the prestream wait after it; the vehicle still climbs
    in TAKEOFF until then and tracks afterwards."""
    agent_port, tap_port = free_udp_ports(2)
    scen = write_scenario(tmp_path / "scen.yaml", n=1, altitude_m=30.0)

    async def main():
        tap = await Tap(tap_port, agent_port).open()
        tap.truth = []
        # handover at 12 m: PX4's climb there (≈ 9.5 s of vehicle time) outlasts the link's own
        # wall-clock stream check (1.2 s wall) at SIM_SPEED, which then adds nothing
        mission = _mission(tmp_path, [agent_port], altitude_m=30.0,
                           extra="takeoff_mode: navigator\ntakeoff_prestream: true\ntakeoff_handover_m: 12.0")
        agent = mission.agents[0]
        modes: list[tuple[float, str, float]] = []  # (monotonic s, mode, altitude above home)
        watcher = asyncio.create_task(_record_modes(agent, modes))
        task = asyncio.create_task(mission.run())
        try:
            await wait_until(lambda: _tracking(agent), 40, "vehicle1 tracking in OFFBOARD")
            mission.request_stop("test")
            rc = await asyncio.wait_for(task, 40)
        finally:
            watcher.cancel()
            if not task.done():
                task.cancel()
            tap.close()
        assert rc == 0
        takeoff = [t for t, m, _ in modes if m == "TAKEOFF"]
        assert takeoff and any(m == "OFFBOARD" for _, m, _ in modes)
        # setpoints streamed while PX4 was still taking off (low: below the handover height)
        low = [t for t, m, h in modes if m == "TAKEOFF" and h < 4.0]
        assert any(low[0] <= ts <= low[-1] for ts, *_ in tap.setpoints)
        # OFFBOARD was *requested* at about the handover height (the emulator's own altitude when the
        # DO_SET_MODE left the agent), not metres above it after a prestream wait (1.2 s wall = 7 s
        # of vehicle time at SIM_SPEED, ≈ 10 m of PX4's 1.5 m/s climb: ≈ 22 m)
        t_req = next(t for t, cmd in tap.commands if cmd == mavlink2.MAV_CMD_DO_SET_MODE and t > takeoff[0])
        t_truth = np.array([t for t, _, _ in tap.truth])
        h_req = -float(np.interp(t_req, t_truth, np.array([xyz[2] for _, _, xyz in tap.truth])))
        assert 11.5 <= h_req <= 15.0, h_req

    with emulator(scen, tap_port, 1):
        asyncio.run(main())


def test_three_vehicles_one_process_track_share_and_land(tmp_path):
    ports = free_udp_ports(3)
    scen = write_scenario(tmp_path / "scen.yaml", n=3)

    async def main():
        # re-filter even for the milliseconds a ray is late on loopback (the default waits for 20 ms)
        mission = _mission(tmp_path, ports, extra="estimator: {retrodiction_min_s: 0.0}")
        task = asyncio.create_task(mission.run())
        try:
            await wait_until(lambda: all(_tracking(a) for a in mission.agents), 60, "3 vehicles tracking")
            await wait_until(lambda: all(len(a._neighbour_ids) == 2 for a in mission.agents), 10,
                             "every vehicle sees both neighbours on the bus")
            await wait_until(lambda: all(a.stats.fused > 0 for a in mission.agents), 10,
                             "CI fusion of shares")
            # a neighbour's ray comes after the own frame of the same instant and the tick's prediction:
            # each filter applies it at the time it was taken, going back a few tens of milliseconds
            await wait_until(lambda: all(a.stats.neighbour_rays > 0 and a.stats.late_updates > 0
                                         for a in mission.agents), 10, "rays applied at their time")
            for a in mission.agents:
                tgt = a.status()["target"]
                assert tgt["late_updates"] > 0 and 0.0 < tgt["rewound_ms_max"] <= 500.0, tgt

            def consistent() -> bool:  # the three estimates agree (frames and fusion are right)
                # each agent estimates in its own vehicle's local frame (PX4: one EKF origin per
                # vehicle): compare through geodetic coordinates, in agent 0's frame
                ref = LocalGeodetic.about(mission.agents[0]._home)
                est = [ref.to_ned(*LocalGeodetic.about(a._home).to_geodetic(a.perception.ukf.pos_ned_m))[:2]
                       for a in mission.agents]
                return max(np.linalg.norm(e - est[0]) for e in est) < 5.0

            await wait_until(consistent, 15, "the three target estimates agree within 5 m")
            # separations through geodetic coordinates too (each vehicle's NED has its own origin)
            ref = LocalGeodetic.about(mission.agents[0]._home)
            pos = [ref.to_ned(*LocalGeodetic.about(a._home).to_geodetic(a.link.state.pos_ned_m))
                   for a in mission.agents]
            assert min(np.linalg.norm(pos[i] - pos[j]) for i in range(3) for j in range(i)) > 8.0
            mission.request_stop("test")
            rc = await asyncio.wait_for(task, 50)
        finally:
            if not task.done():
                task.cancel()
        assert rc == 0, mission.result_reason
        assert [a.phase for a in mission.agents] == [Phase.LANDED] * 3

    with emulator(scen, ports[0], 3):
        asyncio.run(main())


def test_link_cut_is_reported_and_tracking_resumes(tmp_path):
    agent_port, tap_port = free_udp_ports(2)
    scen = write_scenario(tmp_path / "scen.yaml", n=1, start_state="airborne_hold")

    async def main():
        tap = await Tap(tap_port, agent_port).open()
        mission = _mission(tmp_path, [agent_port], end_action="hold")
        agent = mission.agents[0]
        task = asyncio.create_task(mission.run())
        try:
            await wait_until(lambda: _tracking(agent), 30, "tracking")
            tap.cut = True
            await wait_until(lambda: agent.decision.mode is Mode.LINK_LOST, 10, "link lost reported")
            assert agent.status()["link"] == "lost"
            assert any("vehicle link lost" in e for e in agent.failsafe.history)
            tap.cut = False
            await wait_until(lambda: agent.decision.mode is Mode.TRACK and agent.status()["link"] == "ok", 20,
                             "tracking again after the link came back")
            assert any("link back" in e for e in agent.failsafe.history)
            mission.request_stop("test")
            rc = await asyncio.wait_for(task, 30)
        finally:
            if not task.done():
                task.cancel()
            tap.close()
        assert rc == 0 and agent.phase is Phase.HOLDING

    with emulator(scen, tap_port, 1):
        asyncio.run(main())


def test_detections_stop_target_lost_orbits_last_estimate(tmp_path):
    agent_port, tap_port = free_udp_ports(2)
    scen = write_scenario(tmp_path / "scen.yaml", n=1, start_state="airborne_hold")

    async def main():
        tap = await Tap(tap_port, agent_port).open()
        mission = _mission(tmp_path, [agent_port], end_action="hold",
                           extra="failsafe: {target_lost_s: 2.0, target_lost_action: orbit}")
        agent = mission.agents[0]
        task = asyncio.create_task(mission.run())
        try:
            await wait_until(lambda: _tracking(agent) and agent.perception.ukf.initialised, 30, "tracking")
            tap.drop_ids = {275}  # CAMERA_TRACKING_IMAGE_STATUS
            await wait_until(lambda: agent.decision.mode is Mode.TARGET_LOST_ORBIT, 15,
                             "target lost -> orbit")
            assert sum("target lost" in e for e in agent.failsafe.history) == 1
            n = len(tap.setpoints)
            await wait_until(lambda: len(tap.setpoints) > n + 10, 10, "orbit setpoints")
            v = np.array([s[3] for s in tap.setpoints[-5:]])
            assert np.all(np.hypot(v[:, 0], v[:, 1]) > 0.5)  # moving around the last estimate
            tap.drop_ids = set()
            await wait_until(lambda: agent.decision.mode is Mode.TRACK, 15, "re-acquired")
            mission.request_stop("test")
            assert await asyncio.wait_for(task, 30) == 0
        finally:
            if not task.done():
                task.cancel()
            tap.close()

    with emulator(scen, tap_port, 1):
        asyncio.run(main())


def test_one_agent_killed_the_others_keep_tracking(tmp_path):
    """Vehicles 1-2 in this process, vehicle 3 in its own process (CLI); SIGKILL the latter."""
    ports = free_udp_ports(3)
    scen = write_scenario(tmp_path / "scen.yaml", n=3, start_state="airborne_hold")
    bus_port = free_udp_ports(1)[0]
    logs = tmp_path / "logs"
    m12 = mission_yaml(tmp_path / "m12.yaml", ports[:2], log_dir=logs, bus_port=bus_port, end_action="hold",
                       extra="failsafe: {neighbour_lost_s: 2.0}")
    cfg12 = load_yaml(m12, MissionConfig)
    m3 = mission_yaml(tmp_path / "m3.yaml", ports, log_dir=logs, bus_port=bus_port, end_action="hold")
    # vehicle 3 alone: keep only its entry
    lines = m3.read_text().splitlines()
    m3.write_text("\n".join(lines[:1] + [lines[3]] + lines[4:]) + "\n")

    async def main(proc3):
        mission = Mission(cfg12, name="m12", runtime=str(tmp_path / "rt"), handle_signals=False)
        task = asyncio.create_task(mission.run())
        try:
            await wait_until(lambda: all(_tracking(a) for a in mission.agents), 40, "vehicles 1-2 tracking")
            await wait_until(lambda: all(3 in a._neighbour_ids for a in mission.agents), 30,
                             "vehicle 3 (other process) heard on the bus")
            proc3.send_signal(signal.SIGKILL)
            await wait_until(lambda: all(3 not in a._neighbour_ids for a in mission.agents), 20,
                             "vehicle 3 dropped after the timeout")
            assert all(any("neighbour 3 lost" in e for e in a.failsafe.history) for a in mission.agents)
            d0 = [a.stats.detections for a in mission.agents]
            await wait_until(lambda: all(a.stats.detections > d + 5
                                         for a, d in zip(mission.agents, d0, strict=True)),
                             10, "still detecting")
            assert all(a.decision.mode is Mode.TRACK for a in mission.agents)
            mission.request_stop("test")
            assert await asyncio.wait_for(task, 30) == 0
        finally:
            if not task.done():
                task.cancel()

    with emulator(scen, ports[0], 3):
        proc3 = subprocess.Popen([sys.executable, "-m", "swarm_ctl.agent.cli_mission", "start",
                                  "--config", str(m3), "--name", "m3", "--runtime-dir", str(tmp_path / "rt")],
                                 cwd=ROOT,
                                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=dict(os.environ))
        try:
            asyncio.run(main(proc3))
        finally:
            if proc3.poll() is None:
                proc3.kill()
            proc3.wait()


def test_mavsdk_backend_tracks_too(tmp_path):
    ports = free_udp_ports(1)
    scen = write_scenario(tmp_path / "scen.yaml", n=1, start_state="airborne_hold")

    async def main():
        mission = _mission(tmp_path, ports, end_action="hold", extra="link: mavsdk")
        agent = mission.agents[0]
        task = asyncio.create_task(mission.run())
        try:
            await wait_until(lambda: _tracking(agent), 30, "tracking over MAVSDK")
            mission.request_stop("test")
            assert await asyncio.wait_for(task, 30) == 0
        finally:
            if not task.done():
                task.cancel()
        assert agent.phase is Phase.HOLDING and type(agent.link).__name__ == "MavsdkVehicleLink"

    with emulator(scen, ports[0], 1):
        asyncio.run(main())
