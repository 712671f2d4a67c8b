"""LinkHealth: the rates of the streams the agent asked for, which the link cannot carry, bytes/s."""

from swarm_ctl.agent.cli_mission import _fmt_wire
from swarm_ctl.link.health import LinkHealth


def _feed(h: LinkHealth, mtype: str, rate_hz: float, t0: float, t1: float) -> None:
    n = int((t1 - t0) * rate_hz)
    for k in range(n):
        h.on_message(mtype, t0 + k / rate_hz)


def test_streams_at_their_rate_are_not_starved():
    h = LinkHealth()
    h.want("ATTITUDE", 50.0)
    h.want("LOCAL_POSITION_NED", 50.0)
    _feed(h, "ATTITUDE", 50.0, 0.0, 5.0)
    _feed(h, "LOCAL_POSITION_NED", 48.0, 0.0, 5.0)
    assert h.starved(5.0) == {}
    assert abs(h.rate_hz("ATTITUDE", 5.0) - 50.0) < 1.0


def test_a_stream_below_half_its_rate_is_starved_once_the_window_filled():
    h = LinkHealth()
    h.want("LOCAL_POSITION_NED", 50.0)
    _feed(h, "LOCAL_POSITION_NED", 6.6, 0.0, 1.0)  # PX4 at -r 5760 without the agent's budget
    assert h.starved(1.0) == {}  # the window (2 s) has not filled: no verdict yet
    _feed(h, "LOCAL_POSITION_NED", 6.6, 1.0, 5.0)
    got, want = h.starved(5.0)["LOCAL_POSITION_NED"]
    assert want == 50.0 and 5.0 < got < 8.0
    h.want("LOCAL_POSITION_NED", 0.0)  # stopped: no longer watched
    assert h.starved(5.0) == {}


def test_bytes_per_second_from_the_first_reading_on():
    h = LinkHealth()
    h.on_message("HEARTBEAT", 10.0)
    assert h.bytes_per_s(12.0, 11_000, 1_000) == (5_500.0, 500.0)  # since the first message
    assert h.bytes_per_s(14.0, 21_000, 1_000) == (5_000.0, 0.0)  # since the previous reading
    # status polled faster than 0.2 s apart: the rate still follows the bytes (the baseline is kept)
    for k in range(1, 11):
        got = h.bytes_per_s(14.0 + 0.05 * k, 21_000 + 400 * k, 1_000)  # now 8 kB/s
    assert got == (8_000.0, 0.0)


def test_the_status_line_says_plainly_what_the_link_cannot_carry():
    line = _fmt_wire({"transport": "serial", "bytes_in_s": 5700, "bytes_out_s": 600,
                      "streams_hz": {"LOCAL_POSITION_NED": 6.6},
                      "starved": {"LOCAL_POSITION_NED": (6.6, 50.0)},
                      "budget": {"bytes_s": 2000, "planned_bytes_s": 2300, "fits": False}})
    assert "THE LINK CANNOT CARRY WHAT THE AGENT NEEDS: LOCAL_POSITION_NED 6.6 of 50 Hz" in line
    assert "budget 2 kB/s" in line and "DO NOT FIT" in line
