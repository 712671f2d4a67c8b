"""requirements.lock covers pyproject.toml: every dependency (runtime + dev + build backend) pinned
with hashes at a version its specifier allows — else `make` (which installs the lock with
--no-deps) would leave it out. Fix a failure with `make lock`."""

import re
import tomllib
from pathlib import Path

from packaging.markers import default_environment
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

ROOT = Path(__file__).resolve().parents[2]


def _pins() -> dict[str, list[tuple[str, str, int]]]:
    """name -> [(version, marker text, number of hashes)] from the lock."""
    text = (ROOT / "requirements.lock").read_text()
    out: dict[str, list[tuple[str, str, int]]] = {}
    for block in re.split(r"\n(?=[A-Za-z0-9])", text):
        m = re.match(r"([A-Za-z0-9_.\-]+)==([^\s;\\]+)\s*(?:;\s*([^\\\n]+))?", block)
        if m:
            out.setdefault(canonicalize_name(m.group(1)), []).append(
                (m.group(2), (m.group(3) or "").strip(), block.count("--hash=sha256:")))
    return out


def test_every_dependency_is_pinned_with_hashes_at_an_allowed_version():
    pyproject = tomllib.loads((ROOT / "pyproject.toml").read_text())
    project = pyproject["project"]
    reqs = list(project["dependencies"]) + list(project["optional-dependencies"]["dev"])
    reqs += [ln for ln in (ROOT / "requirements" / "build.in").read_text().splitlines()
             if ln.strip() and not ln.startswith("#")]
    pins = _pins()
    env = default_environment()
    for line in reqs:
        req = Requirement(line)
        if req.marker is not None and not req.marker.evaluate(env):
            continue
        name = canonicalize_name(req.name)
        assert name in pins, f"{req.name} is not in requirements.lock: run `make lock`"
        live = [(v, n) for v, mk, n in pins[name] if not mk or Requirement(f"x; {mk}").marker.evaluate(env)]
        assert live, f"{req.name}: no pin for this Python/platform in requirements.lock"
        for version, n_hashes in live:
            assert req.specifier.contains(version, prereleases=True), \
                f"{req.name}=={version} (requirements.lock) does not satisfy {req.specifier}: run `make lock`"
            assert n_hashes >= 1, f"{req.name}: no hash in requirements.lock"


def test_the_lock_names_no_index_or_local_path():
    text = (ROOT / "requirements.lock").read_text()
    assert not re.search(r"^\s*-(-index-url|-extra-index-url|-find-links|i |f )", text, re.M)
    assert "file://" not in text and "/opt/" not in text
