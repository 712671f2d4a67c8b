# Everything a fresh machine with only python3 needs lives here.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: all install test demo bench lint sweep clean

all: test

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

test: $(STAMP)
	$(BIN)/python -m pytest -q tests

demo: $(STAMP)
	$(BIN)/swarm-ctl demo

bench: $(STAMP)
	$(BIN)/python tools/bench.py

sweep: $(STAMP)
	$(BIN)/swarm-ctl sweep --opt spread=true

lint: $(STAMP)
	$(BIN)/ruff check swarm_ctl sim_bridge tests tools

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache runs
