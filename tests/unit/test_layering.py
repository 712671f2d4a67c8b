"""Layering rules, checked in a fresh interpreter per rule (imports are process-global):

* the pure maths (geometry, control, estimation, metrics, the pure simulation) imports no I/O layer
  (asyncio, MAVLink, MAVSDK) and nothing of the emulator;
* the product (agent, link, CLI) never imports the emulator: the two meet on the wire;
* the emulator's target motions are pure too (the pure simulation reuses them).
"""

from __future__ import annotations

import subprocess
import sys

IO_LAYERS = ("asyncio", "pymavlink", "mavsdk", "grpc")
PURE_CORE = ("swarm_ctl.geometry.frames", "swarm_ctl.geometry.camera", "swarm_ctl.control.ibvs",
             "swarm_ctl.control.swarm", "swarm_ctl.control.saturation", "swarm_ctl.estimation.target_ukf",
             "swarm_ctl.metrics", "swarm_ctl.sim")
PRODUCT = ("swarm_ctl.cli", "swarm_ctl.agent.agent", "swarm_ctl.agent.mission", "swarm_ctl.agent.cli_mission",
           "swarm_ctl.link.vehicle_link", "swarm_ctl.link.mavsdk_backend", "swarm_ctl.agent.detector",
           "swarm_ctl.bus")


def loaded_after(modules: tuple[str, ...], roots: tuple[str, ...]) -> list[str]:
    """Top-level packages in ``roots`` that importing ``modules`` loads (fresh interpreter)."""
    code = (f"import sys, importlib\nfor m in {modules!r}: importlib.import_module(m)\n"
            f"print(' '.join(sorted({{m.split('.')[0] for m in sys.modules}} & set({roots!r}))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    return out.stdout.split()


def test_pure_maths_imports_no_io_layer_and_no_emulator():
    assert loaded_after(PURE_CORE, IO_LAYERS + ("sim_bridge",)) == []


def test_the_emulator_target_motions_are_pure():
    # not even the stdlib socket module (the core's config pulls it in through pydantic, not us)
    assert loaded_after(("sim_bridge.world.target",), IO_LAYERS + ("socket", "_socket")) == []


def test_the_product_never_imports_the_emulator():
    assert loaded_after(PRODUCT, ("sim_bridge",)) == []
