"""Two ptys joined back to back (what ``socat pty,raw pty,raw`` does): a serial cable on one machine.

A program that opens a serial *device path* itself — PX4's mavlink module (``mavlink start -d
/dev/pts/N``), mavlink-router, a GCS — cannot be handed a pty's master side. :class:`PtyRelay` makes
two ptys, copies what one master reads to the other, and names both slave devices: PX4 opens
:attr:`PtyRelay.device_a`, the agent opens ``serial://`` + :attr:`PtyRelay.device_b`.

``rate_bytes_s`` optionally paces each direction to a line rate (a 57600-baud UART moves 5760 B/s
at 8N1); unpaced, a pty moves bytes as fast as both ends read. Each side keeps a slave descriptor
of its own open, so a client that closes and reopens its device (an agent restarting) finds the
cable still plugged in. Bytes through each direction are counted.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
import tty


def _raw_pty() -> tuple[int, int, str]:
    master, slave = os.openpty()
    tty.setraw(slave)
    os.set_blocking(master, False)
    return master, slave, os.ttyname(slave)


class PtyRelay:
    """Open with :meth:`start` inside a running loop; :meth:`close` to unplug."""

    def __init__(self, rate_bytes_s: float = math.inf) -> None:
        self._ma, self._sa, self.device_a = _raw_pty()
        self._mb, self._sb, self.device_b = _raw_pty()
        self.rate_bytes_s = rate_bytes_s
        self.bytes_a_to_b = 0
        self.bytes_b_to_a = 0
        self._tasks: list[asyncio.Task] = []
        self._closed = False
        self._chunk = 65536 if math.isinf(rate_bytes_s) else max(16, int(rate_bytes_s * 0.01))

    @classmethod
    async def start(cls, rate_bytes_s: float = math.inf) -> PtyRelay:
        relay = cls(rate_bytes_s)
        loop = asyncio.get_running_loop()
        relay._tasks = [
            loop.create_task(relay._pump(relay._ma, relay._mb, "bytes_a_to_b")),
            loop.create_task(relay._pump(relay._mb, relay._ma, "bytes_b_to_a")),
        ]
        return relay

    async def _pump(self, src: int, dst: int, counter: str) -> None:
        loop = asyncio.get_running_loop()
        readable = asyncio.Event()
        loop.add_reader(src, readable.set)
        try:
            while not self._closed:
                await readable.wait()
                readable.clear()
                try:
                    # paced: a few ms of line time per read, so bytes flow as on a UART (a big read
                    # followed by a long sleep would deliver them in bursts, seconds late)
                    data = os.read(src, self._chunk)
                except BlockingIOError:
                    continue
                except OSError:  # EIO: no slave open on that side (cannot happen: we hold one)
                    await asyncio.sleep(0.05)
                    continue
                await self._write_all(dst, data)
                if not math.isinf(self.rate_bytes_s):
                    await asyncio.sleep(len(data) / self.rate_bytes_s)
                    readable.set()  # more may be waiting: the reader fired once for all of it
                setattr(self, counter, getattr(self, counter) + len(data))
        finally:
            with contextlib.suppress(ValueError, OSError):
                loop.remove_reader(src)

    async def _write_all(self, fd: int, data: bytes) -> None:
        view = memoryview(data)
        while view and not self._closed:
            try:
                n = os.write(fd, view)
            except BlockingIOError:
                await asyncio.sleep(0.001)  # the far end is not reading: its tty buffer is full
                continue
            except OSError:
                return
            view = view[n:]

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for t in self._tasks:
            t.cancel()
        for fd in (self._ma, self._sa, self._mb, self._sb):
            with contextlib.suppress(OSError):
                os.close(fd)


def main(argv: list[str] | None = None) -> int:
    """``python -m sim_bridge.pty_relay [--rate BYTES_S]``: print the two devices, relay until SIGTERM."""
    import argparse
    import signal

    ap = argparse.ArgumentParser(prog="python -m sim_bridge.pty_relay", description=main.__doc__)
    ap.add_argument("--rate", type=float, default=math.inf, help="pace each direction to BYTES_S")
    args = ap.parse_args(argv)

    async def run() -> None:
        relay = await PtyRelay.start(args.rate)
        print(relay.device_a, relay.device_b, flush=True)
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        await stop.wait()
        relay.close()

    asyncio.run(run())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
