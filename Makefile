# harmonic_nav: the two commands are `make run` and `make test`; both set up first.
SHELL := /bin/bash
PYTHON ?= python3.11
VENV := .venv
PY := $(VENV)/bin/python
WS := ros2_ws
STAMP_VENV := $(VENV)/.requirements-stamp
STAMP_WS := $(WS)/install/.build-stamp
SRC_FILES := $(shell find src -name '*.py' -o -name 'package.xml' -o -name 'setup.cfg' -o -path '*/resource/*' | grep -v __pycache__)
ENV ?= two_room
TRIALS ?=
PYTEST_ARGS ?=

.PHONY: setup run test test-all bench clean

setup: $(STAMP_WS)

$(STAMP_VENV): requirements.txt
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	@echo "[setup] installing pinned requirements into $(VENV)" >&2
	@$(PY) -m pip install -q --disable-pip-version-check -r requirements.txt
	@touch $@

$(STAMP_WS): $(STAMP_VENV) $(SRC_FILES)
	@echo "[setup] colcon build in $(WS)" >&2
	@mkdir -p $(WS) && cd $(WS) && ../$(VENV)/bin/colcon --log-base log build --symlink-install --base-paths ../src \
		--event-handlers console_cohesion- summary- >/dev/null
	@touch $@

# Without the ROS 2 wheels (published for x86_64 only) the main job runs the headless trainer.
HEADLESS = $(shell $(PY) -c 'import rclpy' 2>/dev/null || echo --headless)

run: setup
	./hnav run --env $(ENV) $(if $(TRIALS),--trials $(TRIALS)) $(HEADLESS)

test: setup
	./scripts/run_tests.sh $(PYTEST_ARGS)

test-all: setup
	./scripts/run_tests.sh --runslow $(PYTEST_ARGS)

# every benchmark, its JSON summary in runs/bench/, and the performance section of docs/PERFORMANCE.md rewritten
# (NOSOAK=1: without the 2,000-trial ROS soak, about 7 of the ~30 minutes)
bench: setup
	./scripts/with_env.sh python tools/bench_report.py --write $(if $(NOSOAK),--no-soak)

clean:
	rm -rf $(WS)/build $(WS)/install $(WS)/log
