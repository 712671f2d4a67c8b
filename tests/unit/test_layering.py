"""Which package may import which: every import of ``swarm_ctl/`` and ``sim_bridge/``, read with ``ast``.

Every import counts — top level, inside functions (lazy), under ``if TYPE_CHECKING`` — because each is a
dependency of the code, whenever it runs. The layering, bottom up:

* ``swarm_ctl.errors`` — the exceptions; imports nothing of ours.
* ``swarm_ctl.wire`` — what the agent and the emulator share on the wire (UDP MAVLink endpoint, signing,
  PX4 modes, camera-frame transport, rate-limited logging): only ``swarm_ctl.errors`` of ours.
* the **maths** — ``swarm_ctl.geometry``, ``control``, ``estimation``, ``metrics`` (and the emulator's target
  motions, which the pure simulation reuses): numpy / scipy / filterpy / pymap3d, the stdlib without I/O,
  each other, ``swarm_ctl.config`` (parameters) and ``errors``; never an event loop, a socket, MAVLink, MAVSDK
  or the layers above (wire, link, agent, bus, report).
* ``swarm_ctl.config`` — validated parameters: the maths' data, no I/O layer (a vehicle URL is checked by
  ``swarm_ctl.wire.url``, the one URL parser).
* the **product** — link, agent, bus, CLI — never imports the emulator: the two meet on the wire.
  ``mavsdk`` is imported by the MAVSDK backend of the link only (:data:`MAVSDK_ALLOWED`).
* the **emulator** ``sim_bridge`` — of ``swarm_ctl`` only ``wire``, ``geometry``, ``errors`` and ``config``.
* the **harness** — ``swarm_ctl.demo``, ``swarm_ctl.report``, ``swarm_ctl.sim`` — starts the emulator, so it
  alone in ``swarm_ctl`` may import ``sim_bridge``.

And no module imports itself through others (no cycle in the module graph, found as strongly connected
components). The rules are data (:data:`RULES`); :func:`layering_violations` checks any tree, so the last
test builds a small tree with one forbidden import of each kind and sees each reported.
"""

from __future__ import annotations

import ast
import functools
import sys
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
FIRST_PARTY = ("swarm_ctl", "sim_bridge")

#: the only modules that may import mavsdk (the link's MAVSDK backend)
MAVSDK_ALLOWED = {"swarm_ctl.link.mavsdk_backend"}
#: the modules of swarm_ctl that start the emulator, so may import sim_bridge
HARNESS = ("swarm_ctl.demo", "swarm_ctl.report", "swarm_ctl.sim")
#: what sim_bridge may import of swarm_ctl
EMULATOR_USES = ("swarm_ctl.wire", "swarm_ctl.geometry", "swarm_ctl.errors", "swarm_ctl.config")
MATHS = ("swarm_ctl.geometry", "swarm_ctl.control", "swarm_ctl.estimation", "swarm_ctl.metrics")
#: the emulator's target motions: pure maths too (swarm_ctl.sim and the sweeps reuse them)
PURE_EMULATOR = ("sim_bridge.world.target", "sim_bridge.world.route", "sim_bridge.world.motion_core")
#: event loops, sockets, processes, MAVLink, MAVSDK, the camera stack: what pure code never imports
IO_LAYERS = ("asyncio", "socket", "selectors", "ssl", "subprocess", "multiprocessing", "concurrent", "signal",
             "threading", "http", "urllib", "uvloop", "pymavlink", "mavsdk", "grpc", "cv2")
PRODUCT_LAYERS = ("swarm_ctl.wire", "swarm_ctl.link", "swarm_ctl.agent", "swarm_ctl.bus", "swarm_ctl.report",
                  "swarm_ctl.demo", "swarm_ctl.cli", "sim_bridge")


@dataclass(frozen=True)
class Rule:
    """For the modules under ``modules`` (dotted prefixes) except ``unless``: the first-party modules they may
    import (None: any), the third-party top-level packages (None: any), and what they never import."""

    why: str
    modules: tuple[str, ...]
    first_party: tuple[str, ...] | None = None
    third_party: tuple[str, ...] | None = None
    forbidden: tuple[str, ...] = ()
    unless: tuple[str, ...] = ()


RULES: tuple[Rule, ...] = (
    Rule("the exceptions import nothing of ours", ("swarm_ctl.errors",), first_party=()),
    Rule("the shared wire layer stands on the exceptions only", ("swarm_ctl.wire",),
         first_party=("swarm_ctl.wire", "swarm_ctl.errors")),
    Rule("the maths is pure", MATHS + PURE_EMULATOR,
         first_party=MATHS + PURE_EMULATOR + ("swarm_ctl.config", "swarm_ctl.errors"),
         third_party=("numpy", "scipy", "filterpy", "pymap3d"), forbidden=IO_LAYERS + PRODUCT_LAYERS),
    Rule("the parameters are data, no I/O layer (vehicle URLs are checked by the wire's own parser)",
         ("swarm_ctl.config",),
         first_party=("swarm_ctl.config", "swarm_ctl.errors", "swarm_ctl.geometry", "swarm_ctl.wire.url"),
         forbidden=IO_LAYERS),
    Rule("the pure simulation has no I/O layer", ("swarm_ctl.sim",), forbidden=IO_LAYERS),
    Rule("the emulator meets swarm_ctl only through the shared wire, geometry, errors and config",
         ("sim_bridge",), first_party=("sim_bridge", *EMULATOR_USES)),
    Rule("in swarm_ctl only the harness starts the emulator", ("swarm_ctl",), forbidden=("sim_bridge",),
         unless=HARNESS),
    Rule("MAVSDK only in the link's MAVSDK backend", FIRST_PARTY, forbidden=("mavsdk",),
         unless=tuple(MAVSDK_ALLOWED)),
)

#: Violations accepted for now, each with its key (none today). A new one fails the suite; an entry that no
#: longer occurs fails it too, so the set cannot go stale.
KNOWN_VIOLATIONS: set[str] = set()


def _under(name: str, prefixes) -> bool:
    return any(name == p or name.startswith(p + ".") for p in prefixes)


def module_names(root: Path) -> dict[str, Path]:
    """Dotted name -> file of every module of the first-party packages under ``root``."""
    out = {}
    for pkg in FIRST_PARTY:
        for path in sorted((root / pkg).rglob("*.py")):
            parts = list(path.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(parts)] = path
    return out


def imports_of(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """Every module ``name`` imports anywhere in its file (``from pkg import sub`` names ``pkg.sub``)."""
    is_pkg = path.name == "__init__.py"
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = name.split(".") if is_pkg else name.split(".")[:-1]
                base = base[:len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if mod == "__future__":
                continue
            subs = {f"{mod}.{a.name}" for a in node.names} & modules.keys()
            out.update(subs or {mod})
            if len(subs) < len(node.names):  # names defined in the package itself
                out.add(mod)
    return out


def import_graph(root: Path) -> dict[str, set[str]]:
    modules = module_names(root)
    return {name: imports_of(name, path, modules) for name, path in modules.items()}


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (or a module importing itself), sorted
    (Tarjan's algorithm, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out = []
    for start in sorted(graph):
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start] & graph.keys())))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on_stack.add(start)
        while work:
            node, edges = work[-1]
            nxt = next(edges, None)
            if nxt is not None:
                if nxt not in index:
                    index[nxt] = low[nxt] = len(index)
                    stack.append(nxt)
                    on_stack.add(nxt)
                    work.append((nxt, iter(sorted(graph[nxt] & graph.keys()))))
                elif nxt in on_stack:
                    low[node] = min(low[node], index[nxt])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                scc = []
                while True:
                    m = stack.pop()
                    on_stack.discard(m)
                    scc.append(m)
                    if m == node:
                        break
                if len(scc) > 1 or node in graph[node]:
                    out.append(sorted(scc))
    return sorted(out)


def _loop(graph: dict[str, set[str]], scc: list[str]) -> str:
    """One import loop through the component, for the message: a -> b -> a."""
    members = set(scc)
    path, seen = [scc[0]], {scc[0]}
    while True:
        nxt = sorted(graph[path[-1]] & members)
        back = scc[0] in nxt and len(path) > 1
        step = next((m for m in nxt if m not in seen), None)
        if back or step is None:
            return " -> ".join(path + [scc[0]])
        path.append(step)
        seen.add(step)


def rule_violations(graph: dict[str, set[str]], rules=RULES) -> dict[str, str]:
    """``"<module> imports <target>"`` -> the rule it breaks."""
    stdlib = sys.stdlib_module_names
    out = {}
    for name in sorted(graph):
        for rule in rules:
            if not _under(name, rule.modules) or _under(name, rule.unless):
                continue
            for target in sorted(graph[name]):
                top = target.split(".")[0]
                # a module the rule names as allowed wins over a forbidden prefix (the pure motions
                # under the forbidden sim_bridge)
                bad = _under(target, rule.forbidden) and not _under(target, rule.first_party or ())
                if top in FIRST_PARTY:
                    bad = bad or (rule.first_party is not None and not _under(target, rule.first_party))
                elif top not in stdlib:
                    bad = bad or (rule.third_party is not None and top not in rule.third_party)
                if bad:
                    out.setdefault(f"{name} imports {target}", rule.why)
    return out


def layering_violations(root: Path, rules=RULES) -> dict[str, str]:
    """Every broken rule and every cycle under ``root``: key (as in :data:`KNOWN_VIOLATIONS`) -> detail."""
    graph = import_graph(root)
    out = rule_violations(graph, rules)
    for scc in cycles(graph):
        out[f"cycle: {', '.join(scc)}"] = _loop(graph, scc)
    return out


@functools.cache
def _repository_violations() -> dict[str, str]:
    return layering_violations(ROOT)


def test_the_layering_holds():
    found = _repository_violations()
    new = {k: v for k, v in found.items() if k not in KNOWN_VIOLATIONS}
    assert not new, "\n".join(f"{k}  ({v})" for k, v in sorted(new.items()))


def test_known_violations_still_occur_else_leave_the_set():
    gone = KNOWN_VIOLATIONS - _repository_violations().keys()
    assert not gone, f"fixed, remove from KNOWN_VIOLATIONS: {sorted(gone)}"


def test_the_checker_sees_every_module_and_lazy_and_typing_only_imports(tmp_path):
    graph = import_graph(ROOT)
    assert {"swarm_ctl.wire.udp", "sim_bridge.runner", "swarm_ctl.link"} <= graph.keys()
    assert len(graph) > 60
    _tree(tmp_path, {
        "swarm_ctl/__init__.py": "",
        "swarm_ctl/report/__init__.py": "",
        "swarm_ctl/report/a.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from . import b\n",
        "swarm_ctl/report/b.py": "def f():\n    from swarm_ctl.report import a\n    from .a import x\n",
        "sim_bridge/__init__.py": "",
    })
    g = import_graph(tmp_path)
    assert g["swarm_ctl.report.a"] == {"typing", "swarm_ctl.report.b"}
    assert g["swarm_ctl.report.b"] == {"swarm_ctl.report.a"}


def _tree(root: Path, files: dict[str, str]) -> None:
    for rel, text in files.items():
        p = root / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)


def test_the_checker_fails_on_forbidden_imports_and_cycles(tmp_path):
    _tree(tmp_path, {
        "swarm_ctl/__init__.py": "",
        "swarm_ctl/errors.py": "",
        "swarm_ctl/geometry/__init__.py": "",
        "swarm_ctl/geometry/frames.py": "import math\nimport numpy as np\nfrom swarm_ctl.errors import X\n",
        "swarm_ctl/geometry/loop.py": "def run():\n    import asyncio\n",            # maths: an event loop
        "swarm_ctl/control/__init__.py": "",
        "swarm_ctl/control/law.py": "from swarm_ctl.link import vehicle_link\n",     # maths: the link
        "swarm_ctl/link/__init__.py": "",
        "swarm_ctl/link/vehicle_link.py": "import mavsdk\n",  # mavsdk outside the backend
        "swarm_ctl/link/mavsdk_backend.py": "import mavsdk\n",  # allowed
        "swarm_ctl/agent/__init__.py": "",
        "swarm_ctl/agent/agent.py": "from sim_bridge import runner\n",                # product: the emulator
        "swarm_ctl/agent/a.py": "from swarm_ctl.agent import b\n",                    # a 2-module cycle
        "swarm_ctl/agent/b.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
                                "    from swarm_ctl.agent.a import A\n",
        "swarm_ctl/demo.py": "from sim_bridge import runner\n",                      # harness: allowed
        "swarm_ctl/wire/__init__.py": "",
        "swarm_ctl/wire/udp.py": "import asyncio\nfrom swarm_ctl.config import C\n",  # wire: config
        "sim_bridge/__init__.py": "",
        "sim_bridge/runner.py": "import asyncio\nfrom swarm_ctl.wire import udp\n"
                                "from swarm_ctl.geometry import frames\n",
        "sim_bridge/bad.py": "def f():\n    from swarm_ctl.agent.agent import Agent\n",  # emulator: the agent
    })
    found = layering_violations(tmp_path)
    assert set(found) == {
        "swarm_ctl.geometry.loop imports asyncio",
        "swarm_ctl.control.law imports swarm_ctl.link.vehicle_link",
        "swarm_ctl.link.vehicle_link imports mavsdk",
        "swarm_ctl.agent.agent imports sim_bridge.runner",
        "swarm_ctl.wire.udp imports swarm_ctl.config",
        "sim_bridge.bad imports swarm_ctl.agent.agent",
        "cycle: swarm_ctl.agent.a, swarm_ctl.agent.b",
    }, found
    assert found["cycle: swarm_ctl.agent.a, swarm_ctl.agent.b"] == \
        "swarm_ctl.agent.a -> swarm_ctl.agent.b -> swarm_ctl.agent.a"
    assert found["swarm_ctl.geometry.loop imports asyncio"] == "the maths is pure"
