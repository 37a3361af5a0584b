# The README's two commands: `make demo` (main job) and `make test` (test suite).
PYTHON ?= python3
VENV ?= .venv
TORCH ?= torch==2.13.0
BIN := $(VENV)/bin
DATA_ROOT ?= $(shell [ -d ../shared/data ] && cd ../shared/data && pwd)
export PNS_DATA_ROOT ?= $(DATA_ROOT)

.PHONY: venv install install-test demo test lint clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --upgrade pip

$(VENV)/.installed: $(BIN)/python pyproject.toml
	$(BIN)/python -m pip install "$(TORCH)"
	$(BIN)/python -m pip install -e ".[dev]"
	$(BIN)/python -m pip install --no-deps "nuscenes-devkit==1.2.0"
	touch $@

venv install: $(VENV)/.installed

demo: $(VENV)/.installed
	$(BIN)/pns demo $(DEMO_ARGS)

test: $(VENV)/.installed
	$(BIN)/python -m pytest -q $(PYTEST_ARGS)

lint: $(VENV)/.installed
	$(BIN)/ruff check pns_plugin backbones adapters reproductions benchmarks tests examples

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .ruff_cache
