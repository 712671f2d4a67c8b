# Everything a fresh machine with only python3 needs lives here.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# Pinned, hashed install set (runtime + dev + build backend), refreshed by `make lock`.
LOCK := requirements.lock
# The tool that writes the lock (only `make lock` needs it; installs need python3 + pip only).
UV_VERSION := 0.13.8
LOCK_VENV := .venv-lock

.PHONY: all install test demo bench lint sweep clean lock

all: test

# Dependencies exactly as locked (every file hash-checked, nothing resolved), then the project
# itself (editable, so it cannot be hashed) without dependencies and with the locked setuptools.
$(STAMP): pyproject.toml $(LOCK)
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --require-hashes --no-deps -r $(LOCK)
	$(BIN)/python -m pip install --quiet --no-deps --no-build-isolation -e .
	touch $(STAMP)

install: $(STAMP)

# Most tests wait on real time (emulators, sockets), so they run in parallel (one worker per file, so
# module fixtures are shared); real-time measurements (marker `realtime`: the real-PX4 flights and
# client flows, the emulator's step-response calibration) need the machine to themselves, so they run
# alone afterwards. Both parts always run; either failing fails.
TEST_JOBS ?= 2
test: $(STAMP)
	@rc=0; \
	$(BIN)/python -m pytest -q -n $(TEST_JOBS) --dist loadfile -m "not realtime" --durations=12 tests || rc=$$?; \
	$(BIN)/python -m pytest -q -m realtime --durations=6 tests || rc=$$?; \
	exit $$rc

demo: $(STAMP)
	$(BIN)/swarm-ctl demo

bench: $(STAMP)
	$(BIN)/python tools/bench.py

sweep: $(STAMP)
	$(BIN)/swarm-ctl sweep --opt spread=true

lint: $(STAMP)
	$(BIN)/ruff check swarm_ctl sim_bridge tests tools

# Refresh the lock: newest versions allowed by pyproject.toml (+ requirements/build.in) for
# CPython >= 3.11 on every platform, with the hashes of every file of each pinned release.
lock:
	$(PYTHON) -m venv $(LOCK_VENV)
	$(LOCK_VENV)/bin/python -m pip install --quiet 'uv==$(UV_VERSION)'
	$(LOCK_VENV)/bin/uv pip compile pyproject.toml requirements/build.in --extra dev --universal \
		--python-version 3.11 --generate-hashes --upgrade --custom-compile-command 'make lock' -o $(LOCK)

clean:
	rm -rf $(VENV) $(LOCK_VENV) build *.egg-info .pytest_cache runs
