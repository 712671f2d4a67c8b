"""Issue 21 (pure parts): ground commands and the agent report through pymavlink's real encoding,
the agent's answer to each command, the ground-lost failsafe, the config rules and the views."""

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from swarm_ctl.agent.cli_agent import one_vehicle_config
from swarm_ctl.agent.ground import ACCEPTED, DENIED, UNSUPPORTED, respond, system_status
from swarm_ctl.agent.lifecycle import Phase
from swarm_ctl.agent.safety import FailsafeMachine, Mode, SafetyInputs
from swarm_ctl.bus.ground import (
    ACTIONS,
    COMMANDS,
    ack_message,
    action_of,
    addressed_to,
    command_message,
    ground_heartbeat,
    is_ground,
)
from swarm_ctl.bus.status import AgentReport, decode_into, encode_report, report_counters
from swarm_ctl.config import FailsafeConfig, MissionConfig, validate
from swarm_ctl.errors import ConfigError
from swarm_ctl.ground.station import CommandOutcome
from swarm_ctl.ground.view import outcome_dict, outcome_lines, status_dict, status_lines
from swarm_ctl.wire.signing import enable_signing


def _wire(msgs, system_id=1, component_id=191, key=None):
    """Pack with pymavlink (signed when ``key``), parse back: what a receiver gets."""
    tx = mavlink2.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
    if key is not None:
        enable_signing(tx, key, system_id)
    buf = b"".join(m.pack(tx) for m in msgs)
    rx = mavlink2.MAVLink(None)
    return rx.parse_buffer(buf)


@pytest.mark.parametrize("action", ACTIONS)
def test_every_ground_action_is_a_standard_command_long_and_decodes_back(action):
    (msg,) = _wire([command_message(action, 2, 191, confirmation=3)], system_id=255, component_id=190)
    assert msg.get_type() == "COMMAND_LONG" and msg.command == COMMANDS[action][0]
    assert (msg.target_system, msg.target_component, msg.confirmation) == (2, 191, 3)
    assert action_of(msg) == action and is_ground(msg)
    assert addressed_to(msg, 2, 191) and not addressed_to(msg, 3, 191) and not addressed_to(msg, 2, 1)
    (to_all,) = _wire([command_message(action, 0, 0)], system_id=255)
    assert addressed_to(to_all, 7, 191)


def test_command_numbers_and_refusals():
    assert COMMANDS["start"][0] == 300 and COMMANDS["stop"][0] == 189 and COMMANDS["land"][0] == 21
    assert COMMANDS["rtl"][0] == 20 and COMMANDS["hold"][0] == 193
    (resume,) = _wire([mavlink2.MAVLink_command_long_message(1, 191, 193, 0, 1, 0, 0, 0, 0, 0, 0)])
    assert action_of(resume) is None  # DO_PAUSE_CONTINUE(continue): not an action the agents take
    (other,) = _wire([mavlink2.MAVLink_command_long_message(1, 191, 400, 0, 1, 0, 0, 0, 0, 0, 0)])
    assert action_of(other) is None
    with pytest.raises(ValueError, match="unknown ground action 'fly'"):
        command_message("fly", 1, 191)
    with pytest.raises(ValueError, match="0..255"):
        command_message("land", 256, 191)
    (ack,) = _wire([ack_message(21, ACCEPTED, 255, 190)])
    assert (ack.command, ack.result, ack.target_system, ack.target_component) == (21, 0, 255, 190)
    (hb,) = _wire([ground_heartbeat()], system_id=255)
    assert hb.type == mavlink2.MAV_TYPE_GCS and is_ground(hb)


def test_agent_report_round_trips_through_three_standard_messages():
    r = AgentReport(phase_code=6, control_mode_code=0, vehicle_custom_mode=6 << 16, armed=True,
                    vehicle_link_ok=True, sees_target=True, neighbours=2, battery_pct=87.4,
                    system_status=mavlink2.MAV_STATE_ACTIVE, lat_deg=47.3977419, lon_deg=8.5455938,
                    alt_amsl_m=538.4, **report_counters({"unsigned": 3, "bad signature": 70000, "replay": 2,
                                                         "outside window": 1, "garbage": 4}, 5))
    msgs = _wire(encode_report(r, 123456), key=bytes(32))
    assert [m.get_type() for m in msgs] == ["HEARTBEAT", "HIGH_LATENCY2", "SYS_STATUS"]
    got: dict[int, AgentReport] = {}
    assert all(decode_into(got, m, 10.0) for m in msgs)
    g = got[1]
    assert (g.phase_code, g.control_mode_code, g.vehicle_custom_mode, g.armed) == (6, 0, 6 << 16, True)
    assert g.vehicle_link_ok and g.sees_target and not g.waiting_start and not g.ground_lost and not g.failed
    assert g.neighbours == 2 and g.battery_pct == 87.0
    assert g.lat_deg == pytest.approx(47.3977419, abs=1e-7) and g.alt_amsl_m == 538.0
    # counters saturate at 65535; bus = every reason, replay = replay + outside window + link id
    assert (g.bus_rejected, g.ground_rejected, g.unsigned_rejected, g.bad_signature_rejected,
            g.replay_rejected) == (65535, 5, 3, 65535, 3)
    assert g.heartbeat_t_s == g.summary_t_s == g.counters_t_s == 10.0


def test_agent_report_unknowns_and_flags():
    r = AgentReport(waiting_start=True, ground_lost=True, failed=True, vehicle_link_ok=False,
                    system_status=mavlink2.MAV_STATE_STANDBY)
    got: dict[int, AgentReport] = {}
    for m in _wire(encode_report(r, 0), system_id=4):
        decode_into(got, m, 1.0)
    g = got[4]
    assert g.vehicle_custom_mode is None and g.battery_pct is None and g.lat_deg is None
    assert g.waiting_start and g.ground_lost and g.failed and not g.vehicle_link_ok and not g.armed
    assert g.system_status == mavlink2.MAV_STATE_STANDBY
    # an autopilot's HEARTBEAT is not an agent report
    (px4,) = _wire([mavlink2.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3)], system_id=5)
    assert not decode_into(got, px4, 1.0) and 5 not in got


@pytest.mark.parametrize(("action", "phase", "stopping", "want"), [
    ("start", Phase.WAITING, False, (ACCEPTED, "start")),
    ("start", Phase.CONNECTING, False, (ACCEPTED, "start")),
    ("start", Phase.TRACKING, False, (ACCEPTED, None)),          # a resend: nothing twice
    ("start", Phase.STOPPING, True, (DENIED, None)),
    ("start", Phase.LANDED, False, (DENIED, None)),
    ("stop", Phase.TRACKING, False, (ACCEPTED, "end")),
    ("stop", Phase.WAITING, False, (ACCEPTED, "end")),
    ("stop", Phase.STOPPING, True, (ACCEPTED, None)),
    ("stop", Phase.HOLDING, True, (ACCEPTED, "end")),          # holding for the ground: ends the agent
    ("land", Phase.HOLDING, True, (ACCEPTED, "land")),
    ("land", Phase.TRACKING, False, (ACCEPTED, "land")),
    ("rtl", Phase.TAKEOFF, False, (ACCEPTED, "rtl")),
    ("hold", Phase.STOPPING, True, (ACCEPTED, "hold")),         # during the end action: switch
    ("land", Phase.LANDED, False, (ACCEPTED, "land")),
    ("hold", Phase.LANDED, False, (DENIED, None)),
    ("land", Phase.FAILED, False, (DENIED, None)),
    (None, Phase.TRACKING, False, (UNSUPPORTED, None)),
])
def test_the_agents_answer_to_each_ground_command(action, phase, stopping, want):
    assert respond(action, phase, stopping) == want


def test_system_status_for_the_ground():
    assert system_status(Phase.WAITING, Mode.SEARCH) == mavlink2.MAV_STATE_STANDBY
    assert system_status(Phase.TRACKING, Mode.TRACK) == mavlink2.MAV_STATE_ACTIVE
    assert system_status(Phase.TRACKING, Mode.LINK_LOST) == mavlink2.MAV_STATE_CRITICAL
    assert system_status(Phase.FAILED, Mode.TRACK) == mavlink2.MAV_STATE_EMERGENCY


def _step(fs, ground_age_s, t=10.0):
    return fs.step(SafetyInputs(t, 0.1, 0.1, True, None, (), 1, ground_age_s))


def test_ground_lost_is_off_by_default_and_then_ends_with_its_action():
    off = FailsafeMachine(FailsafeConfig(), "land")
    assert _step(off, 1e6).mode is Mode.TRACK  # default: fly on without a ground
    fs = FailsafeMachine(FailsafeConfig(ground_lost_s=5.0, ground_lost_action="rtl"), "land", "v1")
    assert _step(fs, None).mode is Mode.TRACK  # never heard: nothing lost
    assert _step(fs, 4.9).mode is Mode.TRACK
    d = _step(fs, 5.1)
    assert (d.mode, d.end_action, d.reason) == (Mode.END, "rtl", "ground lost")
    assert d.events == ("v1: ground lost (silent for 5.1 s > 5 s) -> rtl",)
    assert _step(fs, 0.0).mode is Mode.END  # latched: a ground heard again does not undo it
    default_action = FailsafeMachine(FailsafeConfig(ground_lost_s=5.0), "hold")
    assert _step(default_action, 6.0).end_action == "hold"  # null: the mission's end_action


VEHICLES = [{"url": "udpin://127.0.0.1:14540", "system_id": 1},
            {"url": "udpin://127.0.0.1:14541", "system_id": 2}]


@pytest.mark.parametrize(("bus", "where"), [
    ({"interface": "192.168.1.20"}, "192.168.1.20"),
    ({"interface": "0.0.0.0"}, "0.0.0.0"),
    ({"mode": "broadcast", "broadcast_address": "10.0.0.255"}, "10.0.0.255"),
])
def test_an_unsigned_bus_off_loopback_is_refused_naming_the_field(bus, where):
    with pytest.raises(ConfigError, match=rf"m.yaml: bus.allow_unsigned: .*on {where} \(not loopback\)"):
        validate(MissionConfig, {"vehicles": VEHICLES, "bus": bus}, source="m.yaml")
    allowed = validate(MissionConfig, {"vehicles": VEHICLES, "bus": {**bus, "allow_unsigned": True}})
    assert allowed.bus.allow_unsigned
    signed = validate(MissionConfig, {"vehicles": VEHICLES, "bus": {**bus, "signing": {"key_env": "K"}}})
    assert signed.bus.signing.enabled
    assert validate(MissionConfig, {"vehicles": VEHICLES}).bus.interface == "127.0.0.1"  # loopback: fine


def test_ground_lost_fields_are_checked():
    with pytest.raises(ConfigError, match="failsafe.ground_lost_s: Input should be greater than 0"):
        validate(MissionConfig, {"vehicles": VEHICLES, "failsafe": {"ground_lost_s": 0}})
    with pytest.raises(ConfigError, match="failsafe.ground_lost_action"):
        validate(MissionConfig, {"vehicles": VEHICLES, "failsafe": {"ground_lost_action": "panic"}})
    with pytest.raises(ConfigError, match="start: Input should be 'immediate' or 'ground'"):
        validate(MissionConfig, {"vehicles": VEHICLES, "start": "now"})


def test_agent_run_narrows_the_mission_to_its_vehicle():
    cfg = validate(MissionConfig, {"vehicles": VEHICLES})
    one = one_vehicle_config(cfg, 2, None, "m.yaml")
    assert [v.system_id for v in one.vehicles] == [2] and one.start == "ground"
    assert one_vehicle_config(cfg, 1, "immediate", "m.yaml").start == "immediate"
    file_says = validate(MissionConfig, {"vehicles": VEHICLES, "start": "immediate"})
    assert one_vehicle_config(file_says, 1, None, "m.yaml").start == "immediate"
    with pytest.raises(ConfigError, match=r"--vehicle: system id 3 is not one of m.yaml's vehicles "
                                          r"\(system ids 1, 2\)"):
        one_vehicle_config(cfg, 3, None, "m.yaml")


def test_views_say_which_vehicle_did_not_answer_or_was_not_heard():
    res = outcome_dict("land", {1: CommandOutcome(1, ACCEPTED, 1), 3: CommandOutcome(3, None, 10)}, 5.0)
    assert not res["ok"] and res["vehicles"]["1"] == {"result": "ACCEPTED", "attempts": 1}
    assert outcome_lines(res) == ["vehicle 1: ACCEPTED",
                                  "vehicle 3: no acknowledgement from vehicle 3 within 5 s (10 attempt(s))",
                                  "land: 1 of 2 vehicle(s) accepted"]
    heard = {1: AgentReport(phase_code=6, heartbeat_t_s=9.5, vehicle_link_ok=True),
             9: AgentReport(heartbeat_t_s=9.0)}
    bus = {"signed": True, "key_id": "abcd1234", "accepted": 5, "rejected": 0}
    st = status_dict(heard, [1, 2], 10.0, bus)
    assert not st["ok"] and list(st["vehicles"]) == ["1", "2", "9"]
    assert st["vehicles"]["1"]["phase"] == "tracking" and st["vehicles"]["1"]["heard_s_ago"] == 0.5
    lines = status_lines(st)
    assert lines[1] == "vehicle 2   NOT HEARD (no agent report on the bus)"
    assert lines[2].endswith("not in the mission file")
    assert lines[3].startswith("ground bus signed (key id abcd1234)")


def test_one_process_refuses_one_endpoint_twice_but_a_field_file_may_repeat_it():
    same = [{"url": "serial:///dev/ttyAMA0:921600", "system_id": i} for i in (1, 2)]
    cfg = validate(MissionConfig, {"vehicles": same})  # a field file: one vehicle per companion computer
    with pytest.raises(ConfigError, match=r"vehicles: duplicate url \['serial:///dev/ttyAMA0:921600'\]"):
        cfg.check_one_process()
    one_vehicle_config(cfg, 2, None, "m.yaml").check_one_process()


def test_the_systemd_unit_runs_the_agent_service_and_restarts_only_on_failure():
    import configparser
    import shlex
    from pathlib import Path

    from swarm_ctl.cli import build_parser

    unit = Path(__file__).resolve().parents[2] / "configs/systemd/swarm-ctl-agent@.service"
    ini = configparser.ConfigParser(strict=False, interpolation=None)
    ini.optionxform = str
    ini.read_string(unit.read_text())
    svc = ini["Service"]
    assert svc["Type"] == "simple" and svc["Restart"] == "on-failure" and svc["KillSignal"] == "SIGTERM"
    assert set(svc["RestartPreventExitStatus"].split()) == {"2", "3"}  # bad config, endpoint taken
    assert "mission.key" in ini["Unit"]["AssertPathExists"]
    argv = shlex.split(svc["ExecStart"].replace("%i", "2"))
    assert argv[0].endswith("/swarm-ctl")
    args = build_parser().parse_args(argv[1:])
    assert (args.command, args.agent_command, args.vehicle) == ("agent", "run", 2)
    assert int(svc["TimeoutStopSec"]) > MissionConfig.model_fields["deadlines"].default.stop_s
