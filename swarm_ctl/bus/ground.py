"""Ground commands on the swarm bus (pure): the ground station's COMMAND_LONG ↔ an agent's action.

A ground station (``swarm-ctl ground``) is one more sender on the bus: source system
:data:`GROUND_SYSTEM_ID` (255, MAVLink's GCS convention; ``--system-id`` changes it), component
:data:`GROUND_COMPONENT_ID` (190, MAV_COMP_ID_MISSIONPLANNER), MAVLink 2-signed with the mission key on
link id = its system id like every other bus sender, so the receivers' signature and replay checks
(:class:`~swarm_ctl.bus.hub.BusHub`) apply to its frames unchanged. It sends a GCS HEARTBEAT
(``type`` MAV_TYPE_GCS) at 1 Hz while it runs, and standard COMMAND_LONGs addressed to the agents'
component (``target_system`` = the vehicle's system id, ``target_component`` = ``bus.component_id``,
191); each agent answers with a standard COMMAND_ACK addressed back to the sender:

============  ===================================  ========================================================
action        command (id)                         what the agent does
============  ===================================  ========================================================
``start``     MAV_CMD_MISSION_START (300)          leaves its wait for the start: arm, take off, track
``stop``      MAV_CMD_DO_LAND_START (189)          the mission's end: its configured ``end_action``
``land``      MAV_CMD_NAV_LAND (21)                leaves OFFBOARD and lands now
``rtl``       MAV_CMD_NAV_RETURN_TO_LAUNCH (20)    leaves OFFBOARD and returns to launch now
``hold``      MAV_CMD_DO_PAUSE_CONTINUE (193),     leaves OFFBOARD and holds (PX4 Hold) now
              param1 = 0 (pause)
============  ===================================  ========================================================

``stop`` is DO_LAND_START because that is MAVLink's "go to the mission's own end sequence" command;
the sequence is the agent's ``end_action``. DO_PAUSE_CONTINUE with param1 = 1 (continue) and any
other command are answered MAV_RESULT_UNSUPPORTED. The ground resends an unacknowledged command with
``confirmation`` + 1; every action is idempotent on the agent, so a resend whose first ACK was lost
does no harm.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink2

GROUND_SYSTEM_ID = 255
GROUND_COMPONENT_ID = mavlink2.MAV_COMP_ID_MISSIONPLANNER

#: action -> (command id, params 1..7)
COMMANDS: dict[str, tuple[int, tuple[float, ...]]] = {
    "start": (mavlink2.MAV_CMD_MISSION_START, (0.0, 0.0)),
    "stop": (mavlink2.MAV_CMD_DO_LAND_START, ()),
    "land": (mavlink2.MAV_CMD_NAV_LAND, ()),
    "rtl": (mavlink2.MAV_CMD_NAV_RETURN_TO_LAUNCH, ()),
    "hold": (mavlink2.MAV_CMD_DO_PAUSE_CONTINUE, (0.0,)),
}
ACTIONS = tuple(COMMANDS)
_BY_COMMAND = {cmd: action for action, (cmd, _) in COMMANDS.items()}

RESULT_NAMES = {value: e.name.removeprefix("MAV_RESULT_") for value, e in mavlink2.enums["MAV_RESULT"].items()
                if not e.name.endswith("ENUM_END")}


def command_message(action: str, target_system: int, target_component: int,
                    confirmation: int = 0) -> mavlink2.MAVLink_command_long_message:
    """The COMMAND_LONG of ``action`` (one of :data:`ACTIONS`) addressed to one agent (or all: 0)."""
    if action not in COMMANDS:
        raise ValueError(f"unknown ground action {action!r} (one of {', '.join(ACTIONS)})")
    if not (0 <= target_system <= 255 and 0 <= target_component <= 255):
        raise ValueError("target system and component must be in 0..255")
    command, params = COMMANDS[action]
    p = list(params) + [0.0] * (7 - len(params))
    return mavlink2.MAVLink_command_long_message(target_system, target_component, command,
                                                 min(int(confirmation), 255), *p)


def action_of(msg: mavlink2.MAVLink_message) -> str | None:
    """The action a COMMAND_LONG asks for, or None when it is not one the agents carry out."""
    action = _BY_COMMAND.get(msg.command)
    if action == "hold" and msg.param1 != 0.0:  # DO_PAUSE_CONTINUE(1) = continue: not supported
        return None
    return action


def addressed_to(msg: mavlink2.MAVLink_message, system_id: int, component_id: int) -> bool:
    """A COMMAND_LONG for this agent: its system id or 0 (all), its component or 0 (all)."""
    return msg.target_system in (0, system_id) and msg.target_component in (0, component_id)


def ack_message(command: int, result: int, target_system: int,
                target_component: int) -> mavlink2.MAVLink_command_ack_message:
    """COMMAND_ACK of ``command`` with ``result`` (MAV_RESULT), addressed back to the sender."""
    return mavlink2.MAVLink_command_ack_message(command, result, 0, 0, target_system, target_component)


def ground_heartbeat() -> mavlink2.MAVLink_heartbeat_message:
    """The ground station's 1 Hz HEARTBEAT (MAV_TYPE_GCS): agents time their ``ground_lost_s`` on it."""
    return mavlink2.MAVLink_heartbeat_message(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0,
                                              mavlink2.MAV_STATE_ACTIVE, 3)


def is_ground(msg: mavlink2.MAVLink_message) -> bool:
    """A frame that shows a ground station is there: its HEARTBEAT (MAV_TYPE_GCS) or a COMMAND_LONG."""
    mid = msg.get_msgId()
    return (mid == mavlink2.MAVLINK_MSG_ID_COMMAND_LONG
            or (mid == mavlink2.MAVLINK_MSG_ID_HEARTBEAT and msg.type == mavlink2.MAV_TYPE_GCS))


def result_name(result: int) -> str:
    """``ACCEPTED`` / ``DENIED`` / … of a MAV_RESULT."""
    return RESULT_NAMES.get(int(result), f"result {result}")
