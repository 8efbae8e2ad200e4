# VLAS cell: `make setup` installs everything from a bare Debian 12 machine (idempotent),
# `make test` runs the whole suite, `make demo` runs the main job.
SHELL := /bin/bash
PY ?= python3
VENV := .venv
STAMP := .stamp
ENV := source ./env.sh &&

.PHONY: setup build test lint format demo demo-sim report clean
setup: $(STAMP)/debian $(STAMP)/venv build

$(STAMP)/debian: scripts/setup_debian.sh
	bash scripts/setup_debian.sh
	@mkdir -p $(STAMP) && touch $@

# torch first and pinned, so nothing that depends on it pulls another build.
$(STAMP)/venv: requirements.txt $(STAMP)/debian
	test -x $(VENV)/bin/python || $(PY) -m venv $(VENV)
	$(VENV)/bin/pip install -q --upgrade pip
	$(VENV)/bin/pip install -q torch==2.13.0
	$(VENV)/bin/pip install -q -r requirements.txt
	@mkdir -p $(STAMP) && touch $@

build: $(STAMP)/venv
	$(ENV) colcon build --symlink-install --event-handlers console_cohesion- summary-

lint:
	$(ENV) ruff check src tests bench scripts && ruff format --check src tests bench scripts

format:
	$(ENV) ruff format src tests bench scripts && ruff check --fix src tests bench scripts

test: setup
	$(ENV) $(MAKE) lint
	$(ENV) python -m pytest tests

# The voice demo on the whole cell (scripts/cell.py --demo): enroll, speak, run, record.
demo: setup
	$(ENV) python scripts/cell.py --demo --out out/demo_cell

# The sim cell with the scripted expert doing a task, and a video of the camera views.
demo-sim: setup
	$(ENV) python scripts/demo_sim.py --out out/demo

# Every benchmark, then docs/BENCHMARKS.md (about an hour on 2 cores).
report: setup
	$(ENV) python bench/report.py

clean:
	rm -rf build install log $(STAMP)
