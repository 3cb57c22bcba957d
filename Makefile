# Quick start:  make demo   (set-up + the main job)
#               make test   (set-up + the whole suite)
#               make test-unit (set-up + tests/unit only: no nodes, no DDS)
#               make lint   (set-up + ruff, configured in pyproject.toml)
SHELL := /bin/bash
.DEFAULT_GOAL := help
ROOT := $(CURDIR)
RUN := source $(ROOT)/.venv/bin/activate && source $(ROOT)/ros2_ws/install/setup.bash &&

.PHONY: help setup demo test test-unit lint bench bags clean

help:
	@echo "make demo   set up (venv, apt, colcon) and run the demo"
	@echo "make test   set up and run the whole test suite"
	@echo "make test-unit  set up and run tests/unit only (plain Python: no nodes, no DDS, no ros2 run)"
	@echo "make lint   set up and run ruff over the Python sources (tests/unit/test_lint.py runs the same)"
	@echo "make bench  set up and run the benchmarks (prints figures)"
	@echo "make bags   re-record bags/ through the real nodes and replay_check them"

setup:
	@bash scripts/setup.sh

demo: setup
	@$(RUN) ros2 run uesf_bringup demo

# Two pytest-xdist workers, one test file each at a time (module fixtures are made once); every
# worker runs in a DDS domain of its own (tests/conftest.py).  `make test JOBS=0`: one process.
JOBS ?= 2
PYTEST := python -m pytest -p no:cacheprovider -n $(JOBS) --dist loadfile

test: setup
	@$(RUN) $(PYTEST) tests

# The fast part: tests/unit/<package>/ (tests/integration/ holds the nodes, DDS and bags).
test-unit: setup
	@$(RUN) $(PYTEST) tests/unit

# tests/unit/test_lint.py runs this same command, so `make test` (and CI) keeps the gate.
lint: setup
	@source $(ROOT)/.venv/bin/activate && ruff check --no-cache src tests benchmarks scripts

bench: setup
	@$(RUN) bash benchmarks/run_all.sh

bags: setup
	@$(RUN) bash bags/regenerate.sh

clean:
	rm -rf ros2_ws/build ros2_ws/install ros2_ws/log outputs
