"""The MAVLink mission protocol (missions, geofence, rally points) as PX4 answers it — stored, not flown.

Measured on PX4 SITL (``sim_bridge/conformance/data/px4_reference.json``, group ``mission``):
MISSION_REQUEST_LIST is answered with MISSION_COUNT for every mission type (QGroundControl downloads
all three at connect); an upload (MISSION_COUNT n) is pulled item by item with MISSION_REQUEST_INT and
ends with MISSION_ACK ACCEPTED; an empty upload (n = 0) and MISSION_CLEAR_ALL are ACKed ACCEPTED; a download
serves MISSION_ITEM_INT for MISSION_REQUEST_INT / MISSION_REQUEST. Replies go to the requester.

The emulator stores the items (MAVSDK ``mission_raw`` upload/download round-trips) but does not
fly AUTO_MISSION (a request for MISSION mode is refused as "no mission" when empty).
"""

from __future__ import annotations

from collections.abc import Callable

from pymavlink.dialects.v20 import common as mavlink2

M = mavlink2
MISSION_TYPES = (M.MAV_MISSION_TYPE_MISSION, M.MAV_MISSION_TYPE_FENCE, M.MAV_MISSION_TYPE_RALLY)
MAX_ITEMS = 1000  # per type; an upload announcing more is refused (NO_SPACE)

Send = Callable[[object], None]


class MissionStore:
    """One vehicle's stored missions and the state of an upload in progress."""

    def __init__(self, sysid: int) -> None:
        self.sysid = sysid
        self._items: dict[int, list] = {t: [] for t in MISSION_TYPES}
        self._upload: tuple[int, int, list, int, int] | None = None  # (type, n, items, src sys, src comp)
        self.current_seq = 0

    def count(self, mission_type: int) -> int:
        return len(self._items.get(mission_type, ()))

    def items(self, mission_type: int) -> list:
        return list(self._items.get(mission_type, ()))

    def handle(self, msg, send: Send) -> bool:
        """Answer one MISSION_* message addressed to this vehicle; False if it is not a mission message."""
        t = msg.get_type()
        mt = getattr(msg, "mission_type", 0)
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if t == "MISSION_REQUEST_LIST":
            if mt not in self._items:
                send(self._ack(src, M.MAV_MISSION_UNSUPPORTED, mt))
            else:
                send(M.MAVLink_mission_count_message(src[0], src[1], self.count(mt), mt))
        elif t in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            items = self._items.get(mt)
            if items is None or not 0 <= msg.seq < len(items):
                send(self._ack(src, M.MAV_MISSION_INVALID_SEQUENCE, mt))
            else:
                it = items[msg.seq]
                send(
                    M.MAVLink_mission_item_int_message(
                        src[0],
                        src[1],
                        msg.seq,
                        it.frame,
                        it.command,
                        int(msg.seq == self.current_seq and mt == 0),
                        it.autocontinue,
                        it.param1,
                        it.param2,
                        it.param3,
                        it.param4,
                        it.x,
                        it.y,
                        it.z,
                        mt,
                    )
                )
        elif t == "MISSION_COUNT":
            if mt not in self._items:
                send(self._ack(src, M.MAV_MISSION_UNSUPPORTED, mt))
            elif msg.count > MAX_ITEMS:
                send(self._ack(src, M.MAV_MISSION_NO_SPACE, mt))
            elif msg.count == 0:
                self._items[mt] = []
                self._upload = None
                send(self._ack(src, M.MAV_MISSION_ACCEPTED, mt))
            else:
                self._upload = (mt, msg.count, [], *src)
                send(M.MAVLink_mission_request_int_message(src[0], src[1], 0, mt))
        elif t in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            up = self._upload
            if up is None or up[0] != mt:
                send(self._ack(src, M.MAV_MISSION_DENIED, mt))
                return True
            umt, n, got, *_ = up
            if msg.seq != len(got):  # a repeat or a gap: ask again for the one we need
                send(M.MAVLink_mission_request_int_message(src[0], src[1], len(got), umt))
                return True
            if t == "MISSION_ITEM":  # float coordinates (MISSION_FLOAT): store as MISSION_ITEM_INT
                msg = M.MAVLink_mission_item_int_message(
                    msg.target_system,
                    msg.target_component,
                    msg.seq,
                    msg.frame,
                    msg.command,
                    msg.current,
                    msg.autocontinue,
                    msg.param1,
                    msg.param2,
                    msg.param3,
                    msg.param4,
                    int(round(msg.x * 1e7)),
                    int(round(msg.y * 1e7)),
                    msg.z,
                    umt,
                )
            got.append(msg)
            if len(got) < n:
                send(M.MAVLink_mission_request_int_message(src[0], src[1], len(got), umt))
            else:
                self._items[umt] = got
                self._upload = None
                self.current_seq = 0
                send(self._ack(src, M.MAV_MISSION_ACCEPTED, umt))
        elif t == "MISSION_CLEAR_ALL":
            types = MISSION_TYPES if mt == M.MAV_MISSION_TYPE_ALL else (mt,)
            for k in types:
                if k in self._items:
                    self._items[k] = []
            self.current_seq = 0
            send(self._ack(src, M.MAV_MISSION_ACCEPTED, mt))
        elif t == "MISSION_SET_CURRENT":
            if 0 <= msg.seq < self.count(0):
                self.current_seq = msg.seq
        elif t == "MISSION_ACK":
            pass  # the end of a download
        else:
            return False
        return True

    @staticmethod
    def _ack(src: tuple[int, int], result: int, mt: int):
        return M.MAVLink_mission_ack_message(src[0], src[1], result, mt)
