"""Helpers shared by the test modules (no fixtures with side effects; import what you use)."""

from __future__ import annotations

import asyncio
import functools


def run_async(timeout_s: float = 30.0):
    """Run an ``async def`` test in a fresh event loop with an overall deadline."""

    def deco(fn):
        @functools.wraps(fn)
        def wrapper(*args, **kwargs):
            return asyncio.run(asyncio.wait_for(fn(*args, **kwargs), timeout_s))

        return wrapper

    return deco
