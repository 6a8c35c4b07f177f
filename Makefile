# Two-command setup:  make venv  (or just: make test / make run)
# Everything lives in .venv in the repository root; nothing is installed globally.

PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
# All transitive versions are pinned in constraints.txt; PIP_CONSTRAINT also
# applies them inside pip's isolated build environment (setuptools, wheel).
PIP    := PIP_CONSTRAINT=$(CURDIR)/constraints.txt PIP_DISABLE_PIP_VERSION_CHECK=1 $(BIN)/python -m pip

# DDS traffic of every node, test and benchmark stays on this machine
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST

.PHONY: venv run test bench clean

venv: $(STAMP)

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

$(STAMP): $(BIN)/python requirements.txt requirements-test.txt constraints.txt setup.py setup.cfg pyproject.toml
	$(PIP) install --upgrade pip
	$(PIP) install -r requirements-test.txt
	$(PIP) install -e .
	# compile the kernels into the on-disk cache now, so that the first run does not
	$(BIN)/biped warmup
	touch $@

run: venv
	$(BIN)/biped run

test: venv
	$(BIN)/python -m pytest -q test

bench: venv
	$(BIN)/biped bench

clean:
	rm -rf $(VENV) build install log *.egg-info .pytest_cache
	find . -name __pycache__ -type d -prune -exec rm -rf {} +
