"""MissionConfig: errors name the field; SITL layout; defaults compose the core config."""

import pytest

from swarm_ctl.config import (
    MISSION_SECTION_DEFAULTS,
    CoreConfig,
    MissionConfig,
    load_yaml,
    sitl_vehicles,
    validate,
)
from swarm_ctl.errors import ConfigError

ONE = [{"url": "udpin://0.0.0.0:24540", "system_id": 1}]


def test_sitl_layout_ports_and_system_ids():
    v = sitl_vehicles(3, base_port=30000)
    assert [x.url for x in v] == [f"udpin://127.0.0.1:{30000 + i}" for i in range(3)]  # loopback by default
    assert [x.system_id for x in v] == [1, 2, 3]


def test_defaults_compose_core_and_follow_mission_altitude():
    m = validate(MissionConfig, {"vehicles": ONE, "altitude_m": 30})
    assert isinstance(m, CoreConfig)
    assert m.core().control.altitude_m == 30
    assert m.core().control.lambda_gain == 1.0 and m.swarm.spacing_m == 200.0  # paper Table 1
    assert m.end_action == "land" and m.bus.interface == "127.0.0.1"


def test_mission_setpoint_slews_faster_than_the_vehicle_accelerates():
    """A mission's velocity setpoint slews at 20 m/s² (PX4 caps the vehicle at MPC_ACC_HOR_MAX itself);
    the pure core, whose vehicles have no autopilot limit, slews at the vehicle's limit."""
    assert CoreConfig().limits.setpoint_slew_m_s2 == CoreConfig().limits.max_accel_xy_m_s2 == 5.0
    whole = validate(MissionConfig, {"vehicles": ONE})
    assert whole.limits.setpoint_slew_m_s2 == whole.core().limits.setpoint_slew_m_s2 == 20.0
    # a limits section given in part keeps it; the vehicle's own limit stays what the braking shapes use
    part = validate(MissionConfig, {"vehicles": ONE, "limits": {"max_accel_xy_m_s2": 3.0}})
    assert part.limits.setpoint_slew_m_s2 == 20.0 and part.limits.max_accel_xy_m_s2 == 3.0
    with pytest.raises(ConfigError, match="setpoint_accel_xy_m_s2"):
        validate(MissionConfig, {"vehicles": ONE, "limits": {"setpoint_accel_xy_m_s2": 0}})


def test_mission_defaults_survive_a_section_given_in_part():
    """A mission's own defaults (MISSION_SECTION_DEFAULTS) hold for every field a section leaves out:
    ``estimator: {accel_noise_m_s2: 1}`` used to drop detection_height_m back to the core's 0."""
    assert MISSION_SECTION_DEFAULTS["estimator"]["detection_height_m"] == 0.75
    assert CoreConfig().estimator.detection_height_m == 0.0  # the pure core keeps the paper's
    whole = validate(MissionConfig, {"vehicles": ONE})
    part = validate(MissionConfig, {"vehicles": ONE, "estimator": {"accel_noise_m_s2": 1.0}})
    assert whole.estimator.detection_height_m == part.estimator.detection_height_m == 0.75
    assert part.estimator.accel_noise_m_s2 == 1.0
    # the mission's target model is CA, the paper case's CV; a file can set it back, a typo is named
    assert whole.estimator.motion_model == part.estimator.motion_model == "ca"
    assert CoreConfig().estimator.motion_model == "cv"
    back = validate(MissionConfig, {"vehicles": ONE, "estimator": {"motion_model": "cv"}})
    assert back.estimator.motion_model == "cv"
    with pytest.raises(ConfigError) as exc:
        validate(MissionConfig, {"vehicles": ONE, "estimator": {"motion_model": "imm2"}})
    assert exc.value.field == "estimator.motion_model"
    explicit = validate(MissionConfig, {"vehicles": ONE, "estimator": {"detection_height_m": 0.0}})
    assert explicit.estimator.detection_height_m == 0.0
    with pytest.raises(ConfigError) as exc:
        validate(MissionConfig, {"vehicles": ONE, "estimator": {"detection_height_m": -1}})
    assert exc.value.field == "estimator.detection_height_m"


@pytest.mark.parametrize("data, field", [
    ({}, "vehicles"),
    ({"vehicles": []}, "vehicles"),
    ({"vehicles": [{"url": "tcp:/x", "system_id": 1}]}, "vehicles.0.url"),
    ({"vehicles": [{"url": "udpin://0.0.0.0:14540", "system_id": 0}]}, "vehicles.0.system_id"),
    ({"vehicles": ONE + [{"url": "udpin://0.0.0.0:24541", "system_id": 1}]}, "vehicles"),
    ({"vehicles": ONE, "end_action": "explode"}, "end_action"),
    ({"vehicles": ONE, "failsafe": {"target_lost_s": -1}}, "failsafe.target_lost_s"),
    ({"vehicles": ONE, "failsafe": {"target_lost_action": "panic"}}, "failsafe.target_lost_action"),
    ({"vehicles": ONE, "geofence": {"min_altitude_m": 50, "max_altitude_m": 40}}, "geofence"),
    ({"vehicles": ONE, "bus": {"port": 70000}}, "bus.port"),
    ({"vehicles": ONE, "bogus": 1}, "bogus"),
    ({"vehicles": ONE, "control": {"lambda_gain": 0}}, "control.lambda_gain"),
    ({"vehicles": ONE, "control": {"centring_gain": -1}}, "control.centring_gain"),
])
def test_errors_name_the_field(data, field):
    with pytest.raises(ConfigError) as exc:
        validate(MissionConfig, data)
    assert exc.value.field == field


def test_altitude_outside_fence_band_is_refused():
    with pytest.raises(ConfigError, match="altitude_m"):
        validate(MissionConfig, {"vehicles": ONE, "altitude_m": 500})


def test_yaml_error_names_file_and_field(tmp_path):
    p = tmp_path / "m.yaml"
    p.write_text("vehicles:\n  - url: udpin://0.0.0.0:24540\n    system_id: 1\n"
                 "failsafe:\n  low_battery_pct: 120\n")
    with pytest.raises(ConfigError) as exc:
        load_yaml(p, MissionConfig)
    assert str(p) in str(exc.value) and "failsafe.low_battery_pct" in str(exc.value)


def test_shipped_mission_configs_validate():
    from pathlib import Path
    files = sorted(Path(__file__).resolve().parents[2].glob("configs/mission_*.yaml"))
    assert files
    for f in files:
        assert isinstance(load_yaml(f, MissionConfig), MissionConfig)


def test_vehicle_urls_of_every_transport_validate_and_a_bad_one_names_its_field():
    from swarm_ctl.config import MissionConfig, validate
    from swarm_ctl.errors import ConfigError

    ok = validate(MissionConfig, {"vehicles": [
        {"url": "serial:///dev/ttyUSB0:921600", "system_id": 1},
        {"url": "tcp://127.0.0.1:5760", "system_id": 2},
        {"url": "tcpin://0.0.0.0:5761", "system_id": 3},
        {"url": "udpout://127.0.0.1:14581", "system_id": 4}]})
    assert [v.url for v in ok.vehicles][0] == "serial:///dev/ttyUSB0:921600"
    for bad, why in [("serial://ttyUSB0", "absolute device path"), ("usb:///dev/x", "scheme must be"),
                     ("tcp://127.0.0.1:0", "server's port"), ("udpin://127.0.0.1:0", "not 0")]:
        try:
            validate(MissionConfig, {"vehicles": [{"url": "udpin://127.0.0.1:14540", "system_id": 1},
                                                  {"url": bad, "system_id": 2}]}, source="m.yaml")
        except ConfigError as exc:
            assert "vehicles.1.url" in str(exc) and why in str(exc), str(exc)
        else:
            raise AssertionError(f"{bad} accepted")


def test_a_udpout_bind_port_is_checked_per_vehicle_and_refused_with_mavsdk():
    from swarm_ctl.config import MissionConfig, validate
    from swarm_ctl.errors import ConfigError

    two = [{"url": "udpout://127.0.0.1:14580?bind=14540", "system_id": 1},
           {"url": "udpout://127.0.0.1:14581?bind=14541", "system_id": 2}]
    assert validate(MissionConfig, {"vehicles": two}).vehicles[1].url.endswith("?bind=14541")
    # one process cannot bind one port twice; a field file flown one vehicle per machine may
    clash = validate(MissionConfig, {"vehicles": [two[0], {"url": "udpout://127.0.0.1:14581?bind=14540",
                                                           "system_id": 2}]}, source="m.yaml")
    with pytest.raises(ConfigError, match=r"vehicles\.1\.url: bind port 14540 is already vehicles\.0"):
        clash.check_one_process()
    with pytest.raises(ConfigError, match=r"vehicles\.0\.url: MAVSDK cannot bind"):
        validate(MissionConfig, {"vehicles": two, "link": "mavsdk"}, source="m.yaml")
    assert validate(MissionConfig, {"vehicles": [{"url": "udpin://127.0.0.1:14540", "system_id": 1}],
                                    "link": "mavsdk"}).link == "mavsdk"
