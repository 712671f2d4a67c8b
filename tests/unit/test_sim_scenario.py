"""Scenario schema: defaults = paper, errors name the field, duplicate ids refused, bundled files load."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim_bridge.scenario import (
    CONFIGS_DIR,
    Scenario,
    load_scenario,
    resolve_scenario,
    scenario_names,
    with_vehicle_count,
)
from swarm_ctl.config import validate
from swarm_ctl.errors import ConfigError


def _dump(sc: Scenario) -> dict:
    d = sc.model_dump()
    d.pop("name")
    d.pop("description")
    return d


def test_defaults_are_the_paper():
    sc = Scenario()
    starts = sc.vehicle_starts()
    assert [s.system_id for s in starts] == [1, 2, 3]
    np.testing.assert_allclose([s.pos_ned_m for s in starts], [[300, 0, -50], [0, 50, -50], [0, -100, -50]])
    np.testing.assert_allclose([s.yaw_rad for s in starts], np.radians([-120, -120, 150]))
    assert all(s.start_state == "airborne_hold" for s in starts)
    assert sc.target.motion.kind == "paper" and sc.target.start == "on_first_offboard"
    assert sc.target.system_id == 200
    assert sc.camera.intrinsics.fx_px == 381.36 and sc.physics.rate_hz == 50.0
    assert _dump(resolve_scenario("paper")) == _dump(sc)
    assert _dump(resolve_scenario(None)) == _dump(sc)


def test_bundled_scenarios_load():
    names = scenario_names()
    assert {"paper", "ground_start", "figure_eight", "random_start"} <= set(names)
    for name in names:
        sc = resolve_scenario(name)
        assert sc.vehicle_starts()
        assert resolve_scenario(CONFIGS_DIR / f"{name}.yaml") == sc
    fe = resolve_scenario("figure_eight")
    assert fe.target.motion.speed_m_s <= 8.0 and fe.camera.miss_probability == 0.2
    assert fe.camera.pixel_noise_px == 2.0
    assert all(s.pos_ned_m[2] == 0.0 for s in resolve_scenario("ground_start").vehicle_starts())


def test_bad_field_is_named(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("camera:\n  miss_probability: 1.5\n")
    with pytest.raises(ConfigError) as e:
        load_scenario(p)
    assert "camera.miss_probability" in e.value.field
    p.write_text("target:\n  motion: {kind: circle, radius_m: -1}\n")
    with pytest.raises(ConfigError, match="radius_m"):
        load_scenario(p)
    p.write_text("physics:\n  rate_hz: .nan\n")
    with pytest.raises(ConfigError, match="physics.rate_hz"):
        load_scenario(p)
    p.write_text("vehicles:\n  colour: red\n")
    with pytest.raises(ConfigError, match="vehicles.colour"):
        load_scenario(p)
    with pytest.raises(ConfigError, match="no scenario"):
        resolve_scenario("no_such_scenario")


def test_duplicate_system_ids_refused(tmp_path):
    p = tmp_path / "dup.yaml"
    p.write_text("vehicles:\n  items:\n    - {system_id: 4}\n    - {system_id: 4, north_m: 10}\n")
    with pytest.raises(ConfigError, match="duplicate system id 4"):
        load_scenario(p)
    with pytest.raises(ConfigError, match="collides"):
        validate(Scenario, {"target": {"system_id": 2}})
    # implicit ids (first_system_id + index) clash with an explicit one too
    with pytest.raises(ConfigError, match="duplicate"):
        validate(Scenario, {"vehicles": {"items": [{}, {"system_id": 1}]}})


def test_vehicle_count_override_layouts():
    sc = with_vehicle_count(Scenario(), 6)
    starts = sc.vehicle_starts()
    assert [s.system_id for s in starts] == [1, 2, 3, 4, 5, 6]
    pos = np.array([s.pos_ned_m for s in starts])
    np.testing.assert_allclose(np.linalg.norm(pos[:, :2], axis=1), 150.0)
    np.testing.assert_allclose(pos[:, 2], -50.0)
    # each heading points at the ring centre
    for s in starts:
        assert math.cos(s.yaw_rad - math.atan2(-s.pos_ned_m[1], -s.pos_ned_m[0])) == pytest.approx(1.0)
    for layout in ("line", "grid", "random"):
        sc = validate(Scenario, {"vehicles": {"count": 9, "items": [], "layout": layout}})
        pos = np.array([s.pos_ned_m for s in sc.vehicle_starts()])
        d = np.linalg.norm(pos[:, None, :2] - pos[None, :, :2], axis=-1) + np.eye(9) * 1e9
        assert d.min() >= 19.9
    a = resolve_scenario("random_start").vehicle_starts()
    b = resolve_scenario("random_start").vehicle_starts()
    np.testing.assert_allclose([s.pos_ned_m for s in a], [s.pos_ned_m for s in b])
    with pytest.raises(ConfigError, match="count"):
        validate(Scenario, {"vehicles": {"count": 2}})


def test_cli_vehicles_override_warns_when_it_replaces_listed_vehicles(caplog):
    """``sim-bridge run --scenario follow_bench --vehicles 3`` flies a 150 m ring, not the scenario's
    three vehicles 20 m south of the target: the CLI says so (a generated-layout scenario: silent)."""
    import argparse
    import logging

    from sim_bridge.cli import _scenario

    with caplog.at_level(logging.WARNING, logger="sim_bridge"):
        sc = _scenario(argparse.Namespace(scenario="follow_bench", vehicles=3, seed=None))
    assert len(sc.vehicles.items) == 0 and sc.vehicles.count == 3
    assert any("replaces the 3 vehicle(s) the scenario lists" in r.getMessage() for r in caplog.records)
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="sim_bridge"):
        _scenario(argparse.Namespace(scenario="px4_sitl", vehicles=3, seed=None))
    assert not [r for r in caplog.records if "replaces" in r.getMessage()]
