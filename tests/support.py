"""Helpers shared by the test modules (no fixtures with side effects; import what you use)."""

from __future__ import annotations

import asyncio
import functools
import time


def run_async(timeout_s: float = 30.0):
    """Run an ``async def`` test in a fresh event loop with an overall deadline."""

    def deco(fn):
        @functools.wraps(fn)
        def wrapper(*args, **kwargs):
            return asyncio.run(asyncio.wait_for(fn(*args, **kwargs), timeout_s))

        return wrapper

    return deco


def wait_until(pred, timeout_s: float, period_s: float = 0.1):
    """Poll ``pred()`` until it returns something truthy (returned) or ``timeout_s`` passes (None).

    For state held by another process (a PID, a log file, a control socket), where there is no event
    to wait on; in-process code waits on events instead.
    """
    deadline = time.monotonic() + timeout_s
    while True:
        got = pred()
        if got:
            return got
        if time.monotonic() >= deadline:
            return None
        time.sleep(period_s)
