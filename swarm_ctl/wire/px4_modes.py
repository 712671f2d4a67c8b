"""PX4 flight modes: HEARTBEAT ``custom_mode`` encode/decode and MAV_CMD_DO_SET_MODE parameters.

PX4 packs its mode into the 32-bit ``custom_mode`` of HEARTBEAT (``px4_custom_mode.h``)::

    custom_mode = reserved:u16 | main_mode:u8 << 16 | sub_mode:u8 << 24

Main modes: MANUAL 1, ALTCTL 2, POSCTL 3, AUTO 4 (sub: READY 1, TAKEOFF 2, LOITER 3, MISSION 4,
RTL 5, LAND 6, RTGS 7, FOLLOW_TARGET 8, PRECLAND 9), ACRO 5, OFFBOARD 6, STABILIZED 7, RATTITUDE 8.
A mode is requested with MAV_CMD_DO_SET_MODE: param1 = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
param2 = main mode, param3 = sub mode.

The numbers come from pymavlink's PX4 tables (``mavutil.px4_map`` and the
``PX4_CUSTOM_MAIN_MODE_*`` / ``PX4_CUSTOM_SUB_MODE_*`` constants); nothing here is a bare literal.
Importing ``mavutil`` only reads its tables; none of its blocking connection code is used.
"""

from __future__ import annotations

import enum

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

# PX4 ``px4_custom_mode.h``: PX4_CUSTOM_SUB_MODE_AUTO_PRECLAND (pymavlink 2.4.50 lacks it).
PX4_CUSTOM_SUB_MODE_AUTO_PRECLAND = getattr(mavutil, "PX4_CUSTOM_SUB_MODE_AUTO_PRECLAND",
                                            mavutil.PX4_CUSTOM_SUB_MODE_AUTO_FOLLOW_TARGET + 1)

_MAIN_SHIFT = 16
_SUB_SHIFT = 24
_BYTE = 0xFF


def encode_custom_mode(main_mode: int, sub_mode: int = 0) -> int:
    """``custom_mode = main_mode << 16 | sub_mode << 24`` (reserved low 16 bits are zero)."""
    for name, value in (("main_mode", main_mode), ("sub_mode", sub_mode)):
        if not 0 <= int(value) <= _BYTE:
            raise ValueError(f"{name} must be in 0..255, got {value!r}")
    return (int(main_mode) << _MAIN_SHIFT) | (int(sub_mode) << _SUB_SHIFT)


def decode_custom_mode(custom_mode: int) -> tuple[int, int]:
    """``(main_mode, sub_mode) = ((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)``."""
    c = int(custom_mode)
    if not 0 <= c <= 0xFFFFFFFF:
        raise ValueError(f"custom_mode must be a uint32, got {custom_mode!r}")
    return (c >> _MAIN_SHIFT) & _BYTE, (c >> _SUB_SHIFT) & _BYTE


class FlightMode(enum.Enum):
    """Named PX4 flight modes; the value is ``(main_mode, sub_mode)``.

    ``HOLD`` is PX4's AUTO.LOITER ("Hold" in QGroundControl), ``POSITION`` is POSCTL.
    """

    MANUAL = (mavutil.PX4_CUSTOM_MAIN_MODE_MANUAL, 0)
    ALTCTL = (mavutil.PX4_CUSTOM_MAIN_MODE_ALTCTL, 0)
    POSITION = (mavutil.PX4_CUSTOM_MAIN_MODE_POSCTL, 0)
    ACRO = (mavutil.PX4_CUSTOM_MAIN_MODE_ACRO, 0)
    STABILIZED = (mavutil.PX4_CUSTOM_MAIN_MODE_STABILIZED, 0)
    RATTITUDE = (mavutil.PX4_CUSTOM_MAIN_MODE_RATTITUDE, 0)
    OFFBOARD = (mavutil.PX4_CUSTOM_MAIN_MODE_OFFBOARD, 0)
    READY = (mavutil.PX4_CUSTOM_MAIN_MODE_AUTO, mavutil.PX4_CUSTOM_SUB_MODE_AUTO_READY)
    TAKEOFF = (mavutil.PX4_CUSTOM_MAIN_MODE_AUTO, mavutil.PX4_CUSTOM_SUB_MODE_AUTO_TAKEOFF)
    HOLD = (mavutil.PX4_CUSTOM_MAIN_MODE_AUTO, mavutil.PX4_CUSTOM_SUB_MODE_AUTO_LOITER)
    MISSION = (mavutil.PX4_CUSTOM_MAIN_MODE_AUTO, mavutil.PX4_CUSTOM_SUB_MODE_AUTO_MISSION)
    RTL = (mavutil.PX4_CUSTOM_MAIN_MODE_AUTO, mavutil.PX4_CUSTOM_SUB_MODE_AUTO_RTL)
    LAND = (mavutil.PX4_CUSTOM_MAIN_MODE_AUTO, mavutil.PX4_CUSTOM_SUB_MODE_AUTO_LAND)
    RTGS = (mavutil.PX4_CUSTOM_MAIN_MODE_AUTO, mavutil.PX4_CUSTOM_SUB_MODE_AUTO_RTGS)
    FOLLOW_TARGET = (mavutil.PX4_CUSTOM_MAIN_MODE_AUTO, mavutil.PX4_CUSTOM_SUB_MODE_AUTO_FOLLOW_TARGET)
    PRECLAND = (mavutil.PX4_CUSTOM_MAIN_MODE_AUTO, PX4_CUSTOM_SUB_MODE_AUTO_PRECLAND)

    @property
    def main_mode(self) -> int:
        return self.value[0]

    @property
    def sub_mode(self) -> int:
        return self.value[1]

    @property
    def custom_mode(self) -> int:
        """HEARTBEAT ``custom_mode`` of this mode."""
        return encode_custom_mode(self.main_mode, self.sub_mode)

    @classmethod
    def from_custom_mode(cls, custom_mode: int) -> FlightMode | None:
        """The mode a HEARTBEAT ``custom_mode`` reports, or None for a combination PX4 does not define.

        Non-AUTO main modes ignore the sub mode byte (PX4 leaves it 0, but tolerate noise there).
        """
        main, sub = decode_custom_mode(custom_mode)
        if main != mavutil.PX4_CUSTOM_MAIN_MODE_AUTO:
            sub = 0
        return _BY_VALUE.get((main, sub))


_BY_VALUE: dict[tuple[int, int], FlightMode] = {m.value: m for m in FlightMode}

# Cross-check against pymavlink's name -> (base_mode, main, sub) table so the two can never drift.
_PX4_MAP_NAMES = {"POSCTL": FlightMode.POSITION, "LOITER": FlightMode.HOLD,
                  "FOLLOWME": FlightMode.FOLLOW_TARGET}
for _name, (_base, _main, _sub) in mavutil.px4_map.items():
    _mode = _PX4_MAP_NAMES.get(_name) or FlightMode.__members__.get(_name)
    if _mode is not None and _mode.value != (_main, _sub):  # pragma: no cover - table drift
        raise ImportError(f"pymavlink px4_map[{_name!r}] = {(_main, _sub)} disagrees with {_mode}")


def do_set_mode_params(mode: FlightMode) -> tuple[float, float, float]:
    """MAV_CMD_DO_SET_MODE (176) params 1–3: ``(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub)``."""
    return float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(mode.main_mode), float(mode.sub_mode)


def mode_name(custom_mode: int) -> str:
    """Readable name of a HEARTBEAT ``custom_mode`` (``"OFFBOARD"``, or ``"main=9 sub=0"`` when unknown)."""
    mode = FlightMode.from_custom_mode(custom_mode)
    if mode is not None:
        return mode.name
    main, sub = decode_custom_mode(custom_mode)
    return f"main={main} sub={sub}"


class OffboardLossAction(enum.IntEnum):
    """PX4's COM_OBL_RC_ACT: where the commander goes when the offboard setpoints stop for COM_OF_LOSS_T
    (``commander_params.c``; ``failsafe.cpp`` maps them). POSITION, ALTITUDE and STABILIZED are manual
    modes: without RC, PX4 takes its manual-control-loss fallback instead (measured: descends and lands)."""

    POSITION = 0
    ALTITUDE = 1
    STABILIZED = 2
    RETURN = 3
    LAND = 4
    HOLD = 5
    TERMINATE = 6
    DISARM = 7
