"""Helpers shared by the test modules (no fixtures with side effects; import what you use)."""

from __future__ import annotations

import asyncio
import functools
import importlib.util
import sys
import time
from pathlib import Path
from types import ModuleType

TOOLS = Path(__file__).resolve().parents[1] / "tools"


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


def load_tool(name: str) -> ModuleType:
    """``tools/<name>.py`` as a module (``tools/`` goes on sys.path, so its sibling imports resolve)."""
    if str(TOOLS) not in sys.path:
        sys.path.insert(0, str(TOOLS))
    spec = importlib.util.spec_from_file_location(name, TOOLS / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    assert spec.loader is not None
    spec.loader.exec_module(mod)
    return mod
