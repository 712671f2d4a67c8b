"""Typed configuration (swarm_ctl.config): Table 1 defaults, field-naming errors, YAML loading."""

from __future__ import annotations

import math

import pytest
from pydantic import ValidationError

from swarm_ctl.config import CoreConfig, EstimatorConfig, load_yaml, validate
from swarm_ctl.errors import ConfigError


def test_defaults_are_table_1():
    cfg = CoreConfig()
    cam = cfg.camera
    assert (cam.width_px, cam.height_px) == (640, 480)
    assert (cam.cu_px, cam.cv_px) == (320.5, 240.5)
    assert (cam.fx_px, cam.fy_px) == (381.36, 381.36)
    assert (cfg.swarm.k_gain, cfg.control.lambda_gain) == (10.0, 1.0)
    assert (cfg.swarm.spacing_m, cfg.control.desired_distance_m) == (200.0, 100.0)
    assert cfg.control.dt_s == 0.1
    assert cfg.control.altitude_m == 50.0
    assert math.degrees(cam.model().hfov_rad) == pytest.approx(80.0, abs=0.01)


def test_estimator_defaults_are_sane():
    est = CoreConfig().estimator
    assert est.pixel_noise_px > 0 and est.gate_chi2 == pytest.approx(13.8)
    assert est.ground_prior and est.ground_down_m == 0.0


@pytest.mark.parametrize(
    ("data", "field"),
    [
        ({"camera": {"fx_px": -1.0}}, "camera.fx_px"),
        ({"camera": {"width_px": 0}}, "camera.width_px"),
        ({"camera": {"mount": "turret"}}, "camera.mount"),
        ({"camera": {"pitch_deg": 10.0}}, "camera.pitch_deg"),
        ({"camera": {"pitch_deg": float("nan")}}, "camera.pitch_deg"),
        ({"camera": {"mount_detect_s": 0.0}}, "camera.mount_detect_s"),
        ({"control": {"lamda_gain": 1.0}}, "control.lamda_gain"),  # unknown key (typo) is refused
        ({"control": {"dt_s": 5.0}}, "control.dt_s"),
        ({"control": {"mode": "magic"}}, "control.mode"),
        ({"estimator": {"pixel_noise_px": float("nan")}}, "estimator.pixel_noise_px"),
        ({"estimator": {"gate_chi2": "big"}}, "estimator.gate_chi2"),
        ({"swarm": {"spacing_m": 10.0, "min_separation_m": 15.0}}, "swarm"),
        ({"limits": {"gimbal_pitch_min_deg": 10.0}}, "limits.gimbal_pitch_min_deg"),
        ({"bogus": 1}, "bogus"),
    ],
)
def test_bad_fields_raise_config_error_naming_the_dotted_field(data, field):
    with pytest.raises(ConfigError) as info:
        validate(CoreConfig, data)
    assert info.value.field == field
    assert str(info.value).startswith(field + ":")
    assert isinstance(info.value, ValueError)


def test_validate_accepts_none_and_partial_sections():
    assert validate(CoreConfig, None) == CoreConfig()
    cfg = validate(CoreConfig, {"control": {"lambda_gain": 2.0}})
    assert cfg.control.lambda_gain == 2.0 and cfg.control.desired_distance_m == 100.0


def test_sections_are_frozen():
    cfg = EstimatorConfig()
    with pytest.raises(ValidationError):
        cfg.pixel_noise_px = 5.0  # type: ignore[misc]


def test_load_yaml_ok_and_empty(tmp_path):
    p = tmp_path / "core.yaml"
    p.write_text("control:\n  lambda_gain: 0.5\nestimator:\n  ground_prior: false\n")
    cfg = load_yaml(p)
    assert cfg.control.lambda_gain == 0.5 and cfg.estimator.ground_prior is False
    empty = tmp_path / "empty.yaml"
    empty.write_text("")
    assert load_yaml(empty) == CoreConfig()


def test_load_yaml_errors_name_the_file(tmp_path):
    missing = tmp_path / "nope.yaml"
    with pytest.raises(ConfigError, match="nope.yaml") as info:
        load_yaml(missing)
    assert "not found" in str(info.value)

    broken = tmp_path / "broken.yaml"
    broken.write_text("control: [1, 2\n")
    with pytest.raises(ConfigError, match="broken.yaml") as info:
        load_yaml(broken)
    assert "YAML" in str(info.value)

    listy = tmp_path / "list.yaml"
    listy.write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match="list.yaml.*mapping"):
        load_yaml(listy)

    badfield = tmp_path / "bad.yaml"
    badfield.write_text("swarm:\n  k_gain: -3\n")
    with pytest.raises(ConfigError) as info:
        load_yaml(badfield)
    assert str(badfield) in info.value.field and info.value.field.endswith("swarm.k_gain")
