"""The emulator's world on the wire, the kinematic model's calibration, and the CLI.

* the target is its own MAVLink system (id 200, MAV_TYPE_GROUND_ROVER) on the GCS link, with
  LOCAL_POSITION_NED / GLOBAL_POSITION_INT ground truth;
* the camera component (100) sends CAMERA_TRACKING_IMAGE_STATUS centred where the pinhole model
  says once the gimbal looks at the target;
* a 2 m/s north step follows PX4 SITL's measured response; the gimbal and yaw respect rate limits;
* ``sim-bridge run`` runs and stops by itself; bad input gives exit code 2 with a named error.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as M

from sim_bridge.cli import main as cli_main
from sim_bridge.ports import PortPlan
from sim_bridge.runner import RunnerConfig, SimRunner
from sim_bridge.scenario import resolve_scenario, with_vehicle_count
from sim_bridge.world.dynamics import Fleet
from swarm_ctl.geometry.frames import look_at_yaw_pitch
from swarm_ctl.wire.udp import MavlinkEndpoint
from tests.ports import free_udp_ports
from tests.support import run_async


async def recv_match(ep: MavlinkEndpoint, pred, timeout_s: float = 5.0):
    return await ep.recv_match(pred, timeout_s)


@pytest.mark.timeout(30)
@run_async(25.0)
async def test_target_system_and_camera_detections_on_the_wire():
    sc = with_vehicle_count(resolve_scenario("paper"), 2)
    base = free_udp_ports(2)[0]
    gcs_port = free_udp_ports(1)[0]
    offb = await MavlinkEndpoint.open(("127.0.0.1", base))
    gcs = await MavlinkEndpoint.open(("127.0.0.1", gcs_port))
    ports = PortPlan(base_port=base, gcs_port=gcs_port, local_port_base=0, gcs_local_port_base=0)
    try:
        async with SimRunner(RunnerConfig(scenario=sc, speed=4.0, ports=ports)) as sim:
            hb = await recv_match(gcs, lambda m: m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 200)
            assert hb.type == M.MAV_TYPE_GROUND_ROVER
            tpos = await recv_match(
                gcs, lambda m: m.get_type() == "LOCAL_POSITION_NED" and m.get_srcSystem() == 200
            )
            truth = sim.target.update(sim.sim_now()).pos_ned_m
            assert abs(tpos.x - truth[0]) < 1.0 and abs(tpos.y - truth[1]) < 1.0
            # both vehicles on the shared GCS port, told apart by system id
            ids = set()
            while ids != {1, 2}:
                m = await recv_match(
                    gcs,
                    lambda m: (
                        m.get_type() == "HEARTBEAT"
                        and m.get_srcComponent() == 1
                        and m.get_srcSystem() in (1, 2)
                    ),
                )
                ids.add(m.get_srcSystem())

            # point vehicle 1's gimbal at the (resting) target, earth-frame yaw lock
            cam = sim.fleet.pos_ned_m[0]
            yaw, pitch = look_at_yaw_pitch(cam, truth)
            first = await recv_match(offb, lambda m: m.get_type() == "HEARTBEAT")
            assert first.get_srcSystem() == 1
            offb.send(
                M.MAVLink_gimbal_manager_set_pitchyaw_message(
                    1, 1, M.GIMBAL_MANAGER_FLAGS_YAW_LOCK, 0, float(pitch), float(yaw), math.nan, math.nan
                ),
                255,
                190,
            )
            det = await recv_match(
                offb,
                lambda m: (
                    m.get_type() == "CAMERA_TRACKING_IMAGE_STATUS"
                    and abs(m.point_x - 0.5) < 0.02
                    and abs(m.point_y - 0.5) < 0.05
                ),
                timeout_s=8.0,
            )
            assert det.get_srcComponent() == 100 and det.tracking_mode == M.CAMERA_TRACKING_MODE_RECTANGLE
            assert (
                det.rec_top_x < det.point_x < det.rec_bottom_x
                and det.rec_top_y < det.point_y < det.rec_bottom_y
            )
            # look away: no more detections for this vehicle
            offb.send(
                M.MAVLink_gimbal_manager_set_pitchyaw_message(
                    1, 1, M.GIMBAL_MANAGER_FLAGS_YAW_LOCK, 0, 0.3, float(yaw) + math.pi, math.nan, math.nan
                ),
                255,
                190,
            )
            await recv_match(
                offb,
                lambda m: m.get_type() == "GIMBAL_DEVICE_ATTITUDE_STATUS" and _pitch(m.q) > 0.25,
                timeout_s=8.0,
            )
            t0 = (await recv_match(offb, lambda m: m.get_type() == "ATTITUDE")).time_boot_ms
            seen = []
            await recv_match(
                offb,
                lambda m: (
                    (seen.append(m.get_type()) or True)
                    and m.get_type() == "ATTITUDE"
                    and m.time_boot_ms > t0 + 1000
                ),
                timeout_s=5.0,
            )
            assert "CAMERA_TRACKING_IMAGE_STATUS" not in seen
    finally:
        offb.close()
        gcs.close()


def _pitch(q) -> float:
    w, x, y, z = q
    return math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))


def test_velocity_step_matches_px4_sitl():
    f = Fleet([[0.0, 0.0, -50.0]], 0.0)
    f.sp_pos_ned_m[0] = (np.nan, np.nan, -50.0)
    f.sp_vel_ned_m_s[0] = (2.0, 0.0, 0.0)
    dt = 0.02
    v, x = {}, {}
    for k in range(1, int(15 / dt) + 1):
        f.step(dt)
        for t in (5, 10, 15):
            if abs(k * dt - t) < 1e-9:
                v[t], x[t] = f.vel_ned_m_s[0, 0], f.pos_ned_m[0, 0]
    assert 1.6 <= v[5] <= 1.75  # PX4 SITL: ≈ 1.6–1.75 m/s after 5 s
    assert 1.8 <= v[10] <= 2.0 and 1.85 <= v[15] <= 2.0  # ≈ 1.9 m/s after 10–15 s
    assert 5.9 <= x[5] <= 7.6  # 5.9–7.6 m in the first 5 s
    assert abs(f.pos_ned_m[0, 2] + 50.0) < 0.05


def test_limits_ground_contact_and_rates():
    f = Fleet([[0.0, 0.0, -10.0], [0.0, 0.0, 0.0]], [0.0, 0.0], rng=np.random.default_rng(1))
    f.max_speed_xy_m_s[:] = 3.0
    f.sp_pos_ned_m[:] = np.nan
    f.sp_vel_ned_m_s[:] = (50.0, 0.0, 5.0)  # asks for too much, and to go down
    f.motors_on[:] = True
    f.sp_yaw_rad[:] = np.nan
    f.sp_yaw_rate_rad_s[:] = 10.0
    f.gimbal_sp_pitch_rad[:] = -math.pi / 2
    for _ in range(1000):
        f.step(0.02)
        assert np.all(np.hypot(f.vel_ned_m_s[:, 0], f.vel_ned_m_s[:, 1]) <= 3.0 + 1e-9)
        assert np.all(f.pos_ned_m[:, 2] <= 0.0)
        # the limit is on the rate PX4 commands; the tilt's heading change (shortest arc) adds a little
        assert np.all(np.abs(f.yaw_rate_rad_s) <= f.max_yaw_rate_rad_s + 0.01)
    assert np.all(f.on_ground) and np.all(f.vel_ned_m_s[:, :2] == 0.0)  # landed: no sliding
    assert np.allclose(f.gimbal_pitch_rad, -math.pi / 2)
    g = Fleet([[0.0, 0.0, -10.0]], 0.0)
    g.gimbal_sp_pitch_rad[0] = -math.pi / 2
    g.step(0.1)
    assert g.gimbal_pitch_rad[0] >= -math.radians(90.0) * 0.1 - 1e-9  # 90 deg/s rate limit
    with pytest.raises(ValueError):
        g.step(float("nan"))


def test_gps_noise_and_wind_are_seeded():
    def run(seed):
        f = Fleet(
            [[0.0, 0.0, -20.0]],
            0.0,
            rng=np.random.default_rng(seed),
            gps_noise_m=1.0,
            wind_ned_m_s=(5.0, 0.0, 0.0),
            wind_gust_sigma_m_s=2.0,
        )
        f.motors_on[:] = True
        for _ in range(100):
            f.step(0.02)
        return f.reported_pos_ned_m().copy(), f.pos_ned_m.copy()

    a, b, c = run(3), run(3), run(4)
    assert np.array_equal(a[0], b[0]) and not np.array_equal(a[0], c[0])
    assert a[1][0, 0] > 0.0  # wind pushed it north a little
    assert np.linalg.norm(a[0] - a[1]) > 0.0  # the report differs from the truth


def test_cli_runs_and_stops_by_itself(capsys):
    base = free_udp_ports(3)[0]
    rc = cli_main(
        [
            "run",
            "--duration",
            "1.0",
            "--speed",
            "4",
            "--base-port",
            str(base),
            "--gcs-port",
            "0",
            "--local-port-base",
            "0",
            "--gcs-local-port-base",
            "0",
            "--no-status",
        ]
    )
    assert rc == 0
    assert "simulated" in capsys.readouterr().out


def test_cli_bad_input_is_named(capsys):
    assert cli_main(["run", "--scenario", "no_such_scenario", "--duration", "1"]) == 2
    assert "no_such_scenario" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli_main(["run", "--speed", "-1"])


def test_geo_cache_matches_exact_conversion_to_wire_resolution():
    from sim_bridge.mavlink.snapshot import GeoCache
    from swarm_ctl.geometry.frames import ned_to_geodetic

    home = (47.397742, 8.545594, 488.0)
    g = GeoCache(*home)
    rng = np.random.default_rng(0)
    p = rng.uniform(-3000, 3000, (20, 3))
    p[:, 2] = -rng.uniform(0, 100, 20)
    for k in range(25):
        g.update(k, p)
        lat, lon, alt = ned_to_geodetic(p, *home)
        assert np.max(np.abs(np.round(lat * 1e7) - g.lat_e7)) <= 1  # 1e-7 deg
        assert np.max(np.abs(np.round(lon * 1e7) - g.lon_e7)) <= 1
        assert np.max(np.abs(np.round(alt * 1e3) - g.alt_mm)) <= 1  # 1 mm
        p = p + rng.uniform(-0.25, 0.25, (20, 3))  # ≤ 12.5 m/s at 50 Hz


@pytest.mark.timeout(20)
@run_async(15.0)
async def test_physics_latency_delays_telemetry():
    from swarm_ctl.config import validate

    sc0 = with_vehicle_count(resolve_scenario("paper"), 1)
    data = sc0.model_dump()
    data["physics"]["latency_s"] = 0.3
    sc = validate(type(sc0), data)
    base = free_udp_ports(1)[0]
    ep = await MavlinkEndpoint.open(("127.0.0.1", base))
    ports = PortPlan(base_port=base, gcs_port=0, local_port_base=0, gcs_local_port_base=0)
    try:
        async with SimRunner(RunnerConfig(scenario=sc, speed=2.0, ports=ports)) as sim:
            ages = []
            for _ in range(20):
                m = await recv_match(ep, lambda m: m.get_type() == "ATTITUDE")
                ages.append(sim.sim_now() * 1000 - m.time_boot_ms)
            assert 280 <= float(np.median(ages)) <= 1000, ages  # ≥ the configured 300 ms
    finally:
        ep.close()


@pytest.mark.timeout(20)
@run_async(15.0)
async def test_every_instance_keeps_its_own_port_beyond_ten():
    """Unlike PX4 SITL (instances ≥ 10 share 14549), vehicle i always sends to base_port + i."""
    n = 12
    sc = with_vehicle_count(resolve_scenario("paper"), n)
    base = free_udp_ports(n)[0]
    eps = [await MavlinkEndpoint.open(("127.0.0.1", base + k)) for k in (9, 10, 11)]
    ports = PortPlan(base_port=base, gcs_port=0, local_port_base=0, gcs_local_port_base=0)
    try:
        async with SimRunner(RunnerConfig(scenario=sc, speed=4.0, ports=ports)):
            for k, ep in zip((9, 10, 11), eps, strict=True):
                hb = await recv_match(ep, lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1)
                assert hb.get_srcSystem() == k + 1
    finally:
        for ep in eps:
            ep.close()
