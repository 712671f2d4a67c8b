"""Probe group ``flight``: arming, take-off, OFFBOARD, offboard loss, landing — timing bands and modes."""

from __future__ import annotations

import asyncio
import math

from pymavlink.dialects.v20 import common as mavlink2

from sim_bridge.conformance.session import Obs, Session, clean_text, time_band

M = mavlink2

async def probe_flight(s: Session) -> Obs:
    """Arm, take off, offboard entry with one setpoint, velocity steps, setpoint validation, offboard
    loss, land, auto-disarm, mode after disarm."""
    obs: Obs = {}
    api = s.api
    await s.wait_ready()
    obs["ready"] = True
    t0 = api.now()
    obs["arm.ack"] = await s.command(M.MAV_CMD_COMPONENT_ARM_DISARM, [1])
    obs["takeoff.ack"] = await s.command(
        M.MAV_CMD_NAV_TAKEOFF, [0, 0, 0, math.nan, math.nan, math.nan, math.nan]
    )
    t_cmd = api.now()
    mode_takeoff = await api.wait_mode(4, 2, s.wall(3.0))
    obs["takeoff.mode_seen"] = mode_takeoff is not None
    air = await api.wait_type(
        "EXTENDED_SYS_STATE", s.wall(5.0), lambda m: m.landed_state != M.MAV_LANDED_STATE_ON_GROUND
    )
    obs["takeoff.leave_ground_s"] = time_band(
        None if air is None else s.elapsed(t_cmd), (0.5, 1.0, 2.0, 3.0, 5.0)
    )
    hold = await api.wait(
        lambda m: (
            m.get_type() == "HEARTBEAT"
            and m.get_srcComponent() == 1
            and (m.custom_mode >> 16) & 0xFF == 4
            and (m.custom_mode >> 24) & 0xFF == 3
        ),
        s.wall(15.0),
    )
    obs["takeoff.to_hold_s"] = time_band(None if hold is None else s.elapsed(t_cmd), (2, 3, 4, 5, 6, 8, 10))
    lp = api.last("LOCAL_POSITION_NED")
    obs["takeoff.alt_at_hold_m"] = round(-lp.z * 2) / 2 if lp else None
    await s.sleep(2.0)
    lp = api.last("LOCAL_POSITION_NED")
    obs["takeoff.alt_2s_later_m"] = round(-lp.z * 2) / 2 if lp else None
    obs["takeoff.texts"] = await s.texts_during(t0)
    ext = api.last("EXTENDED_SYS_STATE")
    obs["hold.landed_state"] = ext.landed_state if ext else None
    # OFFBOARD with one setpoint only, at once (MAVSDK's flow); then a 20 Hz stream
    hdg = api.last("ATTITUDE").yaw
    api.setpoint_velocity(0, 0, 0, hdg)
    t1 = api.now()
    obs["offboard_one_setpoint.ack"] = await s.set_mode(6, 0, window_s=s.wall(0.1))
    stream = {"v": (0.0, 0.0, 0.0), "yaw": hdg, "nan": False}

    async def streamer():
        while True:
            vn, ve, vd = stream["v"]
            api.setpoint_velocity(math.nan if stream["nan"] else vn, ve, vd, stream["yaw"])
            await s.sleep(0.05)

    task = asyncio.get_running_loop().create_task(streamer())
    try:
        ob = await api.wait_mode(6, 0, s.wall(2.0))
        obs["offboard_one_setpoint.entered_s"] = time_band(None if ob is None else s.elapsed(t1), (1.6,))
        lp0 = api.last("LOCAL_POSITION_NED")
        stream["v"] = (2.0, 0.0, 0.0)
        await s.sleep(3.0)
        lp1 = api.last("LOCAL_POSITION_NED")
        obs["step_north_2m_s.dist_3s_m"] = round(lp1.x - lp0.x)
        obs["step_north_2m_s.speed_3s_m_s"] = round(lp1.vx * 2) / 2
        obs["step_north_2m_s.east_drift_small"] = abs(lp1.y - lp0.y) < 0.5
        stream["v"] = (0.0, 0.0, 0.0)
        await s.sleep(2.0)
        lp2 = api.last("LOCAL_POSITION_NED")
        obs["stop.speed_2s_m_s"] = round(math.hypot(lp2.vx, lp2.vy) * 2) / 2
        stream["yaw"] = hdg + math.pi / 2
        await s.sleep(2.0)
        att = api.last("ATTITUDE")
        obs["yaw_step_90.err_2s_deg"] = (
            round(abs(math.degrees((att.yaw - hdg - math.pi / 2 + math.pi) % (2 * math.pi) - math.pi)) / 10)
            * 10
        )
        # a NaN in one axis: refused; the stream of NaN setpoints does not keep OFFBOARD
        t2 = api.now()
        stream["nan"] = True
        await s.sleep(2.0)
        obs["nan_axis.mode_2_5s"] = await s.mode_next()
        obs["nan_axis.texts"] = await s.texts_during(t2)
        stream["nan"] = False
        await s.sleep(0.5)
        obs["nan_axis.mode_after_resume"] = await s.mode_next()
        # offboard loss: stop the stream
        t3 = api.now()
    finally:
        task.cancel()
    fs = await api.wait_type("STATUSTEXT", s.wall(3.0), lambda m: "ailsafe" in clean_text(m.text))
    obs["loss.failsafe_text_s"] = time_band(None if fs is None else s.elapsed(t3), (0.5, 1.0, 1.3, 2.0))
    left = await api.wait(
        lambda m: (
            m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1 and (m.custom_mode >> 16) & 0xFF != 6
        ),
        s.wall(3.0),
    )
    obs["loss.left_offboard_s"] = time_band(None if left is None else s.elapsed(t3), (1.0, 3.5))
    await s.sleep(0.5)
    obs["loss.mode"] = await s.mode_next()
    obs["loss.texts"] = await s.texts_during(t3)
    obs["hold_again.ack"] = await s.set_mode(4, 3)
    # land, auto-disarm, mode after
    t4 = api.now()
    obs["land.ack"] = await s.command(M.MAV_CMD_NAV_LAND, [0, 0, 0, math.nan, math.nan, math.nan, math.nan])
    landed = await api.wait_type(
        "EXTENDED_SYS_STATE", s.wall(20.0), lambda m: m.landed_state == M.MAV_LANDED_STATE_ON_GROUND
    )
    obs["land.landed_s"] = time_band(None if landed is None else s.elapsed(t4), (2, 4, 6, 8, 12, 16))
    t5 = api.now()
    disarmed = await api.wait(
        lambda m: (
            m.get_type() == "HEARTBEAT"
            and m.get_srcComponent() == 1
            and not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
        ),
        s.wall(6.0),
    )
    obs["land.disarm_after_landed_s"] = time_band(None if disarmed is None else s.elapsed(t5), (1, 2, 3, 4))
    await s.mode_next()
    obs["land.mode_after_disarm"] = await s.mode_next()
    obs["land.texts"] = await s.texts_during(t4)
    obs["rearm.ack"] = await s.command(M.MAV_CMD_COMPONENT_ARM_DISARM, [1])
    obs["rearm.disarm.ack"] = await s.command(M.MAV_CMD_COMPONENT_ARM_DISARM, [0])
    return obs
