"""Cost of MAVLink 2 signing on the swarm bus, per message (medians; never fails on a number).

Measures one agent's publication as the bus sends it (GLOBAL_POSITION_INT + FOLLOW_TARGET +
HEARTBEAT packed by ``SwarmBus._send_many``'s codec) unsigned vs signed, and the receive side
(pymavlink parse + :class:`swarm_ctl.wire.signing.SignatureCheck`) unsigned vs signed, on the same
frames. ``python tools/bench_signing.py [--n 20000]`` (holds ``$SWARM_CTL_BENCH_LOCK`` when set, see
``tools/_procs.py``).
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from _procs import bench_lock
from pymavlink.dialects.v20 import common as mavlink2

from swarm_ctl.bus.codec import OwnState, encode_own_state, encode_status
from swarm_ctl.geometry.frames import Home, LocalGeodetic
from swarm_ctl.wire.signing import SignatureCheck, enable_signing, refresh_timestamp

KEY = bytes(range(32))


def _messages():
    own = OwnState(np.array([10.0, -5.0, -50.0]), np.array([1.0, 2.0, 0.0]),
                   target_pos_ned_m=np.array([100.0, 20.0, 0.0]), target_vel_ned_m_s=np.array([1.0, 0, 0]),
                   target_cov=np.eye(6), sees_target=True)
    geo = LocalGeodetic.about(Home(47.397742, 8.545594, 488.0))
    return encode_own_state(own, geo, 123456) + [encode_status(own)]


def _paired_us(plain, signed, per: int, repeats: int = 11) -> tuple[float, float, float]:
    """CPU µs per message (thread time: another process's load does not count) of ``plain()`` and
    ``signed()`` (each returns how many publications of ``per`` messages it made), run alternately ``repeats``
    times: medians of each and of the paired differences."""
    a, b = [], []
    for _ in range(repeats):
        for fn, out in ((plain, a), (signed, b)):
            t0 = time.thread_time()
            n = fn()
            out.append((time.thread_time() - t0) / (n * per) * 1e6)
    diff = statistics.median(y - x for x, y in zip(a, b, strict=True))
    return statistics.median(a), statistics.median(b), diff


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, default=20000, help="publications per run (5 runs)")
    args = ap.parse_args(argv if argv is not None else [])
    msgs = _messages()
    per = len(msgs)
    plain = mavlink2.MAVLink(None, srcSystem=1, srcComponent=191)
    signed = mavlink2.MAVLink(None, srcSystem=1, srcComponent=191)
    enable_signing(signed, KEY, 1)

    def pack(mav, sign: bool):
        def run() -> int:
            for _ in range(args.n):
                if sign:
                    refresh_timestamp(mav)
                for m in msgs:
                    m.pack(mav)
                    mav.seq = (mav.seq + 1) % 256
            return args.n
        return run

    tx_plain, tx_signed, tx_d = _paired_us(pack(plain, False), pack(signed, True), per)

    # receive: one agent's publications through a key-less parser (as BusHub does), without and
    # with the signature check; fresh frames for every run so the replay rule passes, as on the bus
    n_rx = max(args.n // 4, 1000)
    parser = mavlink2.MAVLink(None)

    def frames(sign: bool) -> list[bytes]:
        mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=191)
        if sign:
            enable_signing(mav, KEY, 1)
        out = []
        for _ in range(n_rx):
            if sign:
                refresh_timestamp(mav)
            out.append(b"".join(m.pack(mav) for m in msgs))
        return out

    def rx(sign: bool):
        def run() -> int:
            bufs = pending[sign]
            check = SignatureCheck(KEY, window_s=5.0, expected_link_id=lambda s, _c: s) if sign else None
            t0 = time.thread_time()
            for buf in bufs:
                for m in parser.parse_buffer(buf):
                    if check is not None and (why := check.check(m)) is not None:
                        raise AssertionError(f"a genuine frame was rejected: {why}")
            spent[sign] = time.thread_time() - t0
            return n_rx
        return run

    spent: dict[bool, float] = {}
    pending: dict[bool, list[bytes]] = {}
    rx_a, rx_b = [], []
    for _ in range(11):  # alternate, frames made right before each timed pass (outside the timing)
        for sign, out in ((False, rx_a), (True, rx_b)):
            pending[sign] = frames(sign)
            rx(sign)()
            out.append(spent[sign] / (n_rx * per) * 1e6)
    rxp, rxs = statistics.median(rx_a), statistics.median(rx_b)
    rx_d = statistics.median(y - x for x, y in zip(rx_a, rx_b, strict=True))
    sizes = (len(frames(False)[0]), len(frames(True)[0]))
    print(f"bus message pack (CPU), unsigned / signed: {tx_plain:.1f} / {tx_signed:.1f} µs; signing adds "
          f"{tx_d:.1f} µs per message (median of paired runs; {per} messages per publication)")
    print(f"bus message receive (CPU), parse / parse + signature check: {rxp:.1f} / {rxs:.1f} µs; the check "
          f"adds {rx_d:.1f} µs per message")
    print(f"frame size: +13 bytes per message ({sizes[0]} -> {sizes[1]} bytes per publication)")


if __name__ == "__main__":
    import sys

    with bench_lock():
        main(sys.argv[1:])
