"""PX4 parameters the emulator honours, and the MAVLink parameter protocol for them.

Names, defaults and ranges follow PX4's parameter reference (docs.px4.io "Parameter Reference";
``src/modules/commander/commander_params.c``, ``src/modules/mc_pos_control/multicopter_*_params.c``,
``src/modules/navigator/{mission,rtl,geofence}_params.c``).

Besides the parameters the emulator *honours* (:data:`PARAM_SPECS`), it serves every parameter a
fresh PX4 SITL (SIH quadrotor) lists, with PX4's type and default (``data/px4_params.json``, 905
parameters, dumped from real PX4 by ``tools/px4_reference.py --params``); those are stored and
echoed, and change nothing here.

Protocol as measured on PX4 SITL (``sim_bridge/conformance/data/px4_reference.json``, group ``params``):

* PARAM_REQUEST_LIST -> every parameter as PARAM_VALUE (``param_index`` 0..count−1, by name);
* PARAM_REQUEST_READ by name (``param_index = −1``) or by index -> one PARAM_VALUE; unknown: silence;
* PARAM_SET -> applied and echoed **twice** (PX4 answers the set and then publishes the change);
  a value of the wrong MAV_PARAM_TYPE gets no answer and is not applied; a value outside the
  documented range *is* applied (PX4 does not check ranges on MAVLink sets) — here the physics
  then uses the value clamped to the range.

INT32 values travel byte-wise in the float field (PX4 and MAVSDK use
MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE, advertised in AUTOPILOT_VERSION).
"""

from __future__ import annotations

import functools
import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink2

from swarm_ctl.wire.params import decode_bytewise, encode_bytewise  # noqa: F401 - re-exported (probes, tests)

REAL32 = mavlink2.MAV_PARAM_TYPE_REAL32
INT32 = mavlink2.MAV_PARAM_TYPE_INT32


@dataclass(frozen=True, slots=True)
class ParamSpec:
    """One parameter: name (≤ 16 chars), MAV_PARAM_TYPE, default, inclusive range, what it does here."""

    name: str
    type: int
    default: float
    min: float
    max: float
    doc: str


#: the parameters the emulator honours (PX4 defaults and ranges)
PARAM_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("COM_OF_LOSS_T", REAL32, 1.0, 0.0, 60.0, "offboard signal timeout (s) before the failsafe"),
    ParamSpec(
        "COM_OBL_RC_ACT",
        INT32,
        0,
        0,
        7,
        "offboard-loss action: 0 Position, 1 Altitude, 2 Manual, 3 Return, 4 Land, 5 Hold, "
        "6 Terminate, 7 Disarm",
    ),
    ParamSpec("COM_DISARM_PRFLT", REAL32, 10.0, -1.0, 20.0, "auto-disarm if armed but not taken off (s)"),
    ParamSpec("COM_DISARM_LAND", REAL32, 2.0, -1.0, 20.0, "auto-disarm after landing (s)"),
    ParamSpec("MPC_XY_VEL_MAX", REAL32, 12.0, 0.0, 20.0, "maximum horizontal speed (m/s)"),
    ParamSpec("MPC_XY_CRUISE", REAL32, 5.0, 3.0, 20.0, "horizontal speed of auto modes (RTL) (m/s)"),
    ParamSpec("MPC_Z_VEL_MAX_UP", REAL32, 3.0, 0.5, 8.0, "maximum climb rate (m/s)"),
    ParamSpec("MPC_Z_VEL_MAX_DN", REAL32, 1.5, 0.5, 4.0, "maximum descent rate (m/s)"),
    ParamSpec("MPC_ACC_HOR", REAL32, 3.0, 2.0, 15.0, "horizontal acceleration of auto modes (m/s²)"),
    ParamSpec("MPC_ACC_HOR_MAX", REAL32, 5.0, 2.0, 15.0,
              "maximum horizontal acceleration (m/s²) of the velocity setpoint in HOLD and the auto "
              "modes; an offboard velocity setpoint gets none (PX4 SITL: 6.0 m/s² pulling away to 8 m/s, "
              "8.0 braking)"),
    ParamSpec("MPC_TILTMAX_AIR", REAL32, 45.0, 20.0, 89.0,
              "maximum tilt in the air (deg): the horizontal thrust g·tan(tilt), SIH's level top speed "
              "g·tan(tilt)/1.0 /s of drag (45°: 9.8 m/s)"),
    ParamSpec("MPC_TKO_SPEED", REAL32, 1.5, 1.0, 5.0, "takeoff climb rate (m/s)"),
    ParamSpec("MPC_TKO_RAMP_T", REAL32, 3.0, 0.1, 5.0, "takeoff: climb-rate ramp-up time (s)"),
    ParamSpec("MPC_LAND_SPEED", REAL32, 0.7, 0.6, 4.0, "landing descent rate (m/s)"),
    ParamSpec("MPC_YAWRAUTO_MAX", REAL32, 60.0, 5.0, 360.0, "maximum yaw rate (deg/s)"),
    ParamSpec("MIS_TAKEOFF_ALT", REAL32, 2.5, 0.0, 80.0, "takeoff altitude above home (m)"),
    ParamSpec("RTL_RETURN_ALT", REAL32, 30.0, 0.0, 150.0, "RTL return altitude above home (m)"),
    ParamSpec(
        "GF_ACTION",
        INT32,
        2,
        0,
        5,
        "geofence action: 0 none, 1 warning, 2 Hold, 3 Return, 4 Terminate, 5 Land",
    ),
    ParamSpec(
        "GF_MAX_HOR_DIST", REAL32, 0.0, 0.0, 10000.0, "geofence horizontal radius from home (m, 0 = off)"
    ),
    ParamSpec("GF_MAX_VER_DIST", REAL32, 0.0, 0.0, 10000.0, "geofence height above home (m, 0 = off)"),
    ParamSpec("MNT_RATE_PITCH", REAL32, 30.0, 1.0, 360.0, "gimbal pitch rate limit (deg/s)"),
    ParamSpec("BAT1_CAPACITY", REAL32, -1.0, -1.0, 100000.0, "battery capacity (mAh, -1 unknown)"),
    ParamSpec("SYS_HITL", INT32, 0, -1, 2, "read-only here: not HITL"),
    ParamSpec("MAV_SYS_ID", INT32, 1, 1, 250, "read-only here: the vehicle's system id"),
)

_READ_ONLY = frozenset({"SYS_HITL", "MAV_SYS_ID"})


_DATA = Path(__file__).resolve().parent / "data" / "px4_params.json"


@functools.cache
def px4_table() -> tuple[tuple[str, ...], dict[str, int], dict[str, float]]:
    """PX4's listed parameters (name order, types, defaults) + the honoured ones, shared by every vehicle."""
    types: dict[str, int] = {}
    defaults: dict[str, float] = {}
    if _DATA.exists():
        for name, ptype, value in json.loads(_DATA.read_text()):
            types[name] = int(ptype)
            defaults[name] = float(value)
    for spec in PARAM_SPECS:
        types[spec.name] = spec.type
        defaults[spec.name] = float(spec.default)
    return tuple(sorted(types)), types, defaults


class ParamStore:
    """One vehicle's parameter values; ``on_change(name, value)`` is called after a successful set.

    The table (names, types, defaults) is shared; a vehicle stores only what was set (≈ nothing per
    vehicle at 100 vehicles). ``on_change`` gets honoured values clamped to their range.
    """

    def __init__(
        self,
        overrides: dict[str, float] | None = None,
        on_change: Callable[[str, float], None] | None = None,
        specs: tuple[ParamSpec, ...] = PARAM_SPECS,
    ) -> None:
        self._specs = {s.name: s for s in specs}
        self._order, self._types, self._defaults = px4_table()
        self._index = {n: k for k, n in enumerate(self._order)}
        self._values: dict[str, float] = {}
        for name, value in (overrides or {}).items():
            if name not in self._types:
                raise KeyError(f"unknown parameter {name!r}")
            self._values[name] = float(value)
        self.on_change = on_change

    def __len__(self) -> int:
        return len(self._order)

    def __getitem__(self, name: str) -> float:
        """The value the emulator *uses* (honoured parameters clamped to their range)."""
        v = self._values.get(name)
        if v is None:
            return self._defaults[name]
        spec = self._specs.get(name)
        return min(max(v, spec.min), spec.max) if spec is not None else v

    def spec(self, name: str) -> ParamSpec | None:
        return self._specs.get(name)

    def names(self) -> list[str]:
        """The honoured parameters (the ones with an effect here)."""
        return list(self._specs)

    def all_names(self) -> tuple[str, ...]:
        return self._order

    def set(self, name: str, value: float) -> bool:
        """Set if known, writable, finite (INT32: integral); return whether it was applied."""
        if name not in self._types or name in _READ_ONLY:
            return False
        v = float(value)
        if not math.isfinite(v):
            return False
        if self._types[name] != REAL32 and v != int(v):
            return False
        self._values[name] = v
        if self.on_change is not None and name in self._specs:
            self.on_change(name, self[name])
        return True

    def force(self, name: str, value: float) -> None:
        """Set a read-only value from inside the emulator (e.g. MAV_SYS_ID)."""
        self._values[name] = float(value)

    # ---- protocol ---------------------------------------------------------------------------
    def value_message(self, name: str) -> mavlink2.MAVLink_param_value_message:
        ptype = self._types[name]
        v = self._values.get(name, self._defaults[name])
        return mavlink2.MAVLink_param_value_message(
            name.encode(), encode_bytewise(v, ptype), ptype, len(self._order), self._index[name]
        )

    def handle(self, msg) -> list[mavlink2.MAVLink_param_value_message]:
        """Answer PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET (already addressed to us).

        Returns the PARAM_VALUE messages to send (empty for an unknown name or index, or a set of the
        wrong type: PX4 stays silent).
        """
        t = msg.get_type()
        if t == "PARAM_REQUEST_LIST":
            return [self.value_message(n) for n in self._order]
        if t == "PARAM_REQUEST_READ":
            if msg.param_index >= 0:
                if msg.param_index >= len(self._order):
                    return []
                return [self.value_message(self._order[msg.param_index])]
            name = _name(msg.param_id)
            return [self.value_message(name)] if name in self._types else []
        if t == "PARAM_SET":
            name = _name(msg.param_id)
            ptype = self._types.get(name)
            if ptype is None or msg.param_type != ptype:
                return []
            if not self.set(name, decode_bytewise(msg.param_value, ptype)):
                return [self.value_message(name)]
            reply = self.value_message(name)
            return [reply, reply]
        return []


def _name(raw) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return str(raw).rstrip("\x00")
