"""Scenario files for ``sim-bridge``: one validated, frozen schema (see docs/WORLD.md for the reference).

A scenario is YAML with the sections ``home``, ``vehicles``, ``camera``, ``target``, ``physics`` and
``seed``; every section is frozen, forbids unknown keys and rejects NaN/inf, in the style of
:mod:`swarm_ctl.config`.  Errors are :class:`~swarm_ctl.errors.ConfigError` naming the dotted field
(e.g. ``configs/x.yaml: vehicles.items.1.system_id``).

Defaults are the paper's first simulation (Sec. V): 3 vehicles at (north, east) = (300, 0),
(0, 50), (0, −100) m, 50 m above home, headings −120°, −120°, 150° (paper θz = NED yaw), airborne
in HOLD; Table 1 camera; target ``v_q(t) = [|t sin t|, |t cos t|, 0]`` from the origin starting
when the first vehicle enters OFFBOARD.

Use :func:`resolve_scenario` (name or path -> :class:`Scenario`), :func:`load_scenario` (path),
:func:`with_vehicle_count` (the ``--vehicles N`` override) and :meth:`Scenario.vehicle_starts`
(resolved start poses).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from sim_bridge.world.route import route_path
from swarm_ctl.config import CameraConfig, load_yaml, validate
from swarm_ctl.errors import ConfigError, GeometryError

__all__ = [
    "Scenario", "HomeConfig", "VehicleSpec", "VehiclesConfig", "BoxConfig", "OcclusionConfig",
    "SimCameraConfig", "TargetConfig", "PhysicsConfig", "VehicleStart", "CONFIGS_DIR",
    "load_scenario", "resolve_scenario", "with_vehicle_count", "scenario_names",
]

#: the repository's top-level ``configs/`` folder (also found from an editable install)
CONFIGS_DIR = Path(__file__).resolve().parents[1] / "configs"


class _Section(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


SystemId = Annotated[int, Field(ge=1, le=255)]


class HomeConfig(_Section):
    """Home point (the NED origin); default PX4 SITL's Zurich home."""

    lat_deg: float = Field(47.397742, ge=-90, le=90)
    lon_deg: float = Field(8.545594, ge=-180, le=180)
    alt_m: float = Field(488.0, description="AMSL altitude of home (m)")


StartState = Literal["airborne_hold", "ground"]


class VehicleSpec(_Section):
    """One vehicle of an explicit list. ``altitude_m`` / ``start_state`` default to the section's."""

    system_id: SystemId | None = None
    north_m: float = 0.0
    east_m: float = 0.0
    heading_deg: float = 0.0
    start_state: StartState | None = None
    altitude_m: float | None = Field(None, gt=0)


class VehiclesConfig(_Section):
    """Vehicles: an explicit ``items`` list, or ``count`` vehicles placed by a generated ``layout``.

    Generated layouts (``count`` set and ``items`` empty), centred on ``layout_center_ne_m``:

    * ``ring``   vehicle i at bearing 2πi/N on a circle of ``layout_radius_m``, heading towards the centre;
    * ``line``   along east, ``layout_spacing_m`` apart, centred, heading north;
    * ``grid``   ⌈√N⌉ columns, ``layout_spacing_m`` apart, heading north;
    * ``random`` uniform in a disc of ``layout_radius_m`` (at least ``layout_min_separation_m`` apart),
      random headings, from the scenario seed.

    System ids: an item's ``system_id`` or ``first_system_id + index`` (PX4 SITL: instance i -> i + 1).
    """

    count: int | None = Field(None, ge=1, le=250)
    items: tuple[VehicleSpec, ...] = (
        VehicleSpec(system_id=1, north_m=300.0, east_m=0.0, heading_deg=-120.0),
        VehicleSpec(system_id=2, north_m=0.0, east_m=50.0, heading_deg=-120.0),
        VehicleSpec(system_id=3, north_m=0.0, east_m=-100.0, heading_deg=150.0),
    )
    layout: Literal["ring", "line", "grid", "random"] = "ring"
    layout_center_ne_m: tuple[float, float] = (0.0, 0.0)
    layout_radius_m: float = Field(150.0, gt=0)
    layout_spacing_m: float = Field(60.0, gt=0)
    layout_min_separation_m: float = Field(20.0, ge=0)
    first_system_id: SystemId = 1
    start_state: StartState = "airborne_hold"
    altitude_m: float = Field(50.0, gt=0, description="height above home of airborne starts")
    gimbal_pitch_deg: float = Field(-30.0, ge=-90, le=30, description="initial earth-frame gimbal pitch")
    gimbal: bool = Field(
        True, description="false: no gimbal (PX4 SITL's default): the camera is fixed at gimbal_pitch_deg, "
                          "levelled, yaw = heading; no GIMBAL_* messages; gimbal commands unanswered, as PX4")
    local_origin: Literal["own", "shared"] = Field(
        "own", description="own: each vehicle's LOCAL_POSITION_NED is about its spawn point (PX4's EKF "
        "origin); shared: about the scenario home for all (not what PX4 does)")

    @model_validator(mode="after")
    def _check(self) -> VehiclesConfig:
        if self.count is not None and self.items and len(self.items) != self.count:
            raise ValueError(f"count ({self.count}) disagrees with the {len(self.items)} listed items; "
                             "give items: [] to generate a layout")
        if self.count is None and not self.items:
            raise ValueError("give either count (generated layout) or a non-empty items list")
        ids = self.system_ids()
        seen: set[int] = set()
        for i, sid in enumerate(ids):
            if sid in seen:
                raise ValueError(f"duplicate system id {sid} (vehicle {i}); every vehicle needs its own")
            if sid > 255:
                raise ValueError(f"system id {sid} of vehicle {i} exceeds 255")
            seen.add(sid)
        return self

    @property
    def n(self) -> int:
        return len(self.items) if self.items else int(self.count or 0)

    def system_ids(self) -> list[int]:
        if self.items:
            return [it.system_id if it.system_id is not None else self.first_system_id + i
                    for i, it in enumerate(self.items)]
        return [self.first_system_id + i for i in range(self.n)]


class BoxConfig(_Section):
    """Target box (m): length along its heading, width, height above the ground (a car by default)."""

    length_m: float = Field(4.5, ge=0)
    width_m: float = Field(1.8, ge=0)
    height_m: float = Field(1.5, ge=0)


class OcclusionConfig(_Section):
    """No detections for ``system_ids`` (empty = every vehicle) while ``start_s <= t < end_s``.

    ``t`` is the target's motion clock (seconds since the target started; no occlusion before).
    """

    start_s: float = Field(ge=0)
    end_s: float = Field(gt=0)
    system_ids: tuple[SystemId, ...] = ()

    @model_validator(mode="after")
    def _check(self) -> OcclusionConfig:
        if self.end_s <= self.start_s:
            raise ValueError("end_s must be greater than start_s")
        return self


class SimCameraConfig(_Section):
    """Synthetic camera: intrinsics (Table 1), rate, detection errors, occlusions, rendering."""

    enabled: bool = Field(True, description="false: no camera component (e.g. behind `sim-bridge camera`)")
    intrinsics: CameraConfig = CameraConfig()
    rate_hz: float = Field(20.0, gt=0, le=200)
    pixel_noise_px: float = Field(0.0, ge=0, description="1-σ noise of the rectangle centre (per axis)")
    miss_probability: float = Field(0.0, ge=0, le=1)
    occlusions: tuple[OcclusionConfig, ...] = ()
    box: BoxConfig = BoxConfig()
    sensor_width_mm: float = Field(6.4, gt=0, description="for CAMERA_INFORMATION (f_mm = f_px·w_mm/W)")
    render: bool = False
    render_rate_hz: float = Field(5.0, gt=0, le=60)
    render_port: int = Field(5600, ge=1, le=65535, description="frames go to 127.0.0.1:render_port")
    jpeg_quality: int = Field(85, ge=10, le=100)
    video_base_port: int | None = Field(
        None, ge=1, le=65000,
        description="publish each vehicle's rendered frames as a standard stream instead: H.264 in "
                    "MPEG-TS over UDP to 127.0.0.1:video_base_port + i (ffplay, VLC, QGroundControl)")


class PaperMotionConfig(_Section):
    kind: Literal["paper"] = "paper"
    start_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)


class LineMotionConfig(_Section):
    kind: Literal["line"]
    start_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    heading_deg: float = 0.0
    speed_m_s: float = Field(5.0, ge=0)


class CircleMotionConfig(_Section):
    kind: Literal["circle"]
    center_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    radius_m: float = Field(50.0, gt=0)
    speed_m_s: float = Field(5.0, ge=0)
    phase0_deg: float = 180.0
    clockwise: bool = True


class FigureEightMotionConfig(_Section):
    kind: Literal["figure_eight"]
    center_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    half_length_m: float = Field(60.0, gt=0)
    speed_m_s: float = Field(8.0, ge=0, description="peak speed (at the crossing point)")
    heading_deg: float = 0.0


class RandomWalkMotionConfig(_Section):
    kind: Literal["random_walk"]
    start_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    mean_vel_ne_m_s: tuple[float, float] = (0.0, 0.0)
    speed_sigma_m_s: float = Field(3.0, ge=0)
    tau_s: float = Field(10.0, gt=0)
    dt_s: float = Field(0.1, gt=0, le=1)
    max_speed_m_s: float = Field(10.0, gt=0)


class StopAndGoMotionConfig(_Section):
    kind: Literal["stop_and_go"]
    start_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    heading_deg: float = 0.0
    speed_m_s: float = Field(5.0, gt=0)
    accel_m_s2: float = Field(2.0, gt=0)
    go_s: float = Field(10.0, ge=0)
    stop_s: float = Field(5.0, ge=0)


class RouteMotionConfig(_Section):
    """A car on a street route: straight legs between waypoints, corners rounded by fillets of
    ``turn_radius_m``, from rest at the first point to rest at the end (see docs/WORLD.md)."""

    kind: Literal["route"]
    points_ne_m: tuple[tuple[float, float], ...] = Field(description="[north, east] waypoints (m), ≥ 2")
    speed_m_s: float = Field(8.0, gt=0, description="cruise speed of every leg")
    leg_speeds_m_s: tuple[Annotated[float, Field(gt=0)], ...] | None = Field(
        None, description="one cruise speed per leg (a closed route's closing leg last); overrides speed_m_s")
    turn_radius_m: float = Field(10.0, gt=0, description="radius of the fillet rounding every corner")
    max_lat_accel_m_s2: float = Field(3.0, gt=0, description="on a fillet v ≤ √(a_lat · turn_radius_m)")
    accel_m_s2: float = Field(2.0, gt=0, description="longitudinal acceleration and braking limit")
    closed: bool = Field(False, description="return to the first point and drive the loop `laps` times")
    laps: int = Field(1, ge=1)

    @field_validator("points_ne_m")
    @classmethod
    def _points(cls, pts: tuple[tuple[float, float], ...]) -> tuple[tuple[float, float], ...]:
        if len(pts) < 2:
            raise ValueError(f"a route needs at least 2 points, got {len(pts)}")
        for i in range(1, len(pts)):
            if math.dist(pts[i - 1], pts[i]) < 1e-9:
                raise ValueError(f"point {i} equals point {i - 1}: consecutive points must differ")
        return pts

    @model_validator(mode="after")
    def _check(self) -> RouteMotionConfig:
        n_legs = len(self.points_ne_m) - (0 if self.closed else 1)
        if self.leg_speeds_m_s is not None and len(self.leg_speeds_m_s) != n_legs:
            closing = "; a closed route's leg back to the first point counts" if self.closed else ""
            raise ValueError(f"leg_speeds_m_s: {len(self.leg_speeds_m_s)} speeds for {n_legs} legs "
                             f"(one per leg{closing})")
        if self.laps > 1 and not self.closed:
            raise ValueError(f"laps: {self.laps} laps need closed: true (an open route is driven once)")
        try:
            route_path(self.points_ne_m, self.turn_radius_m, closed=self.closed, laps=self.laps)
        except GeometryError as exc:
            raise ValueError(str(exc)) from None
        return self


MotionConfig = Annotated[
    PaperMotionConfig | LineMotionConfig | CircleMotionConfig | FigureEightMotionConfig
    | RandomWalkMotionConfig | StopAndGoMotionConfig | RouteMotionConfig,
    Field(discriminator="kind"),
]


class TargetConfig(_Section):
    """The ground target: its own MAVLink system (MAV_TYPE_GROUND_ROVER) on the GCS link."""

    system_id: SystemId = 200
    motion: MotionConfig = PaperMotionConfig()
    start: Literal["immediately", "on_first_offboard"] = "on_first_offboard"
    max_speed_m_s: float | None = Field(None, gt=0)
    max_accel_m_s2: float | None = Field(None, gt=0)


class PhysicsConfig(_Section):
    """Physics step and disturbances (consumed by the vehicle side of the emulator)."""

    rate_hz: float = Field(50.0, gt=0, le=1000)
    wind_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    wind_gust_sigma_m_s: float = Field(0.0, ge=0)
    gps_noise_m: float = Field(0.0, ge=0, description="1-σ horizontal/vertical position noise")
    latency_s: float = Field(0.0, ge=0, le=2.0, description="telemetry / camera output latency")


class Scenario(_Section):
    """A whole emulator scenario (defaults = the paper's first simulation)."""

    name: str = "paper"
    description: str = ""
    seed: int = Field(1, ge=0)
    home: HomeConfig = HomeConfig()
    vehicles: VehiclesConfig = VehiclesConfig()
    camera: SimCameraConfig = SimCameraConfig()
    target: TargetConfig = TargetConfig()
    physics: PhysicsConfig = PhysicsConfig()

    @model_validator(mode="after")
    def _check(self) -> Scenario:
        ids = self.vehicles.system_ids()
        if self.target.system_id in ids:
            raise ValueError(f"target.system_id {self.target.system_id} collides with a vehicle system id")
        for i, occ in enumerate(self.camera.occlusions):
            bad = set(occ.system_ids) - set(ids)
            if bad:
                raise ValueError(f"camera.occlusions.{i}.system_ids: no vehicle with system id {sorted(bad)}")
        return self

    def rng(self, stream: str) -> np.random.Generator:
        """An independent generator per consumer (``'target'``, ``'camera'``, ``'physics'``, ``'layout'``)."""
        key = int.from_bytes(stream.encode()[:8].ljust(8, b"\0"), "little")
        return np.random.default_rng([self.seed, key])

    def vehicle_starts(self) -> list[VehicleStart]:
        """Resolved start poses (NED about home; ``down = −altitude_m`` airborne, 0 on the ground)."""
        v = self.vehicles
        ids = v.system_ids()
        out: list[VehicleStart] = []
        if v.items:
            for sid, it in zip(ids, v.items, strict=True):
                state = it.start_state or v.start_state
                alt = it.altitude_m if it.altitude_m is not None else v.altitude_m
                down = -alt if state == "airborne_hold" else 0.0
                out.append(VehicleStart(sid, np.array([it.north_m, it.east_m, down]),
                                        math.radians(it.heading_deg), state,
                                        math.radians(v.gimbal_pitch_deg)))
            return out
        ne, yaw = _layout(v, self.rng("layout"))
        down = -v.altitude_m if v.start_state == "airborne_hold" else 0.0
        for i, sid in enumerate(ids):
            out.append(VehicleStart(sid, np.array([ne[i, 0], ne[i, 1], down]), float(yaw[i]), v.start_state,
                                    math.radians(v.gimbal_pitch_deg)))
        return out


@dataclass(frozen=True)
class VehicleStart:
    """Resolved start of one vehicle.

    ``pos_ned_m`` (3,) about home, ``yaw_rad``, ``start_state``, ``gimbal_pitch_rad`` (earth frame).
    """

    system_id: int
    pos_ned_m: np.ndarray
    yaw_rad: float
    start_state: str
    gimbal_pitch_rad: float


def _layout(v: VehiclesConfig, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    n = v.n
    c = np.asarray(v.layout_center_ne_m, float)
    if v.layout == "ring":
        # bearing β_i = 2πi/N, p_i = c + R (cos β_i, sin β_i), heading towards the centre β_i + π
        b = 2 * np.pi * np.arange(n) / n
        ne = c + v.layout_radius_m * np.stack([np.cos(b), np.sin(b)], axis=1)
        yaw = (b + 2 * np.pi) % (2 * np.pi) - np.pi
        return ne, yaw
    if v.layout == "line":
        e = (np.arange(n) - (n - 1) / 2) * v.layout_spacing_m
        return c + np.stack([np.zeros(n), e], axis=1), np.zeros(n)
    if v.layout == "grid":
        cols = math.ceil(math.sqrt(n))
        r, k = np.divmod(np.arange(n), cols)
        rows = math.ceil(n / cols)
        s = v.layout_spacing_m
        ne = np.stack([(r - (rows - 1) / 2) * s, (k - (cols - 1) / 2) * s], axis=1)
        return c + ne, np.zeros(n)
    # random: rejection sampling in the disc with a minimum separation (bounded tries)
    pts: list[np.ndarray] = []
    tries = 0
    while len(pts) < n:
        tries += 1
        if tries > 10000 * n:
            raise ConfigError("vehicles.layout_min_separation_m",
                              f"cannot place {n} vehicles {v.layout_min_separation_m} m apart in radius "
                              f"{v.layout_radius_m} m")
        r = v.layout_radius_m * math.sqrt(rng.random())
        a = 2 * math.pi * rng.random()
        p = c + r * np.array([math.cos(a), math.sin(a)])
        if all(np.linalg.norm(p - q) >= v.layout_min_separation_m for q in pts):
            pts.append(p)
    return np.array(pts), rng.uniform(-np.pi, np.pi, n)


def load_scenario(path: str | Path) -> Scenario:
    """Load and validate a scenario YAML file (ConfigError naming file and field)."""
    sc = load_yaml(path, Scenario)
    assert isinstance(sc, Scenario)
    return sc


#: agent mission files share ``configs/``; they are named ``mission_*.yaml`` and are not scenarios
MISSION_PREFIX = "mission_"


def scenario_names() -> list[str]:
    """Names of the bundled scenarios: ``configs/*.yaml`` except the agent's ``mission_*.yaml``."""
    return sorted(p.stem for p in CONFIGS_DIR.glob("*.yaml") if not p.stem.startswith(MISSION_PREFIX))


def resolve_scenario(name_or_path: str | Path | None = None) -> Scenario:
    """Name or path -> Scenario.

    ``None`` -> the built-in paper defaults; a path (``*.yaml`` or existing) -> that file;
    else ``configs/<name>.yaml`` from :data:`CONFIGS_DIR`.
    """
    if name_or_path is None:
        return Scenario()
    p = Path(name_or_path)
    if p.exists():
        return load_scenario(p)
    if p.suffix in (".yaml", ".yml") or "/" in str(name_or_path):
        bundled = CONFIGS_DIR / p.name
        return load_scenario(bundled if p.parent == Path(".") and bundled.exists() else p)
    candidate = CONFIGS_DIR / f"{name_or_path}.yaml"
    if not candidate.exists():
        raise ConfigError("scenario", f"no scenario {name_or_path!r}; known: {', '.join(scenario_names())} "
                          f"(in {CONFIGS_DIR}) or give a path")
    return load_scenario(candidate)


def with_vehicle_count(scenario: Scenario, n: int) -> Scenario:
    """The ``--vehicles N`` override: N vehicles in the scenario's generated layout (default ``ring``).

    The explicit list is dropped (even when N equals its length, so the result does not depend on
    N); the rest of the section (altitude, start state, layout parameters) is kept.
    """
    data = scenario.model_dump()
    data["vehicles"]["count"] = n
    data["vehicles"]["items"] = []
    sc = validate(Scenario, data, source="--vehicles")
    assert isinstance(sc, Scenario)
    return sc
