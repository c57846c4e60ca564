# dfactory: two commands do everything — `make run` and `make test`.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test lint typecheck pytest system-deps clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	# torch first: the CPU build on disk satisfies the range, so no CUDA build is fetched
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e '.[dev]'
	touch $(STAMP)

system-deps:
	bash scripts/provision-system.sh

run: $(STAMP)
	$(BIN)/dfactory up

lint: $(STAMP)
	$(BIN)/ruff check kit cli backend bots viewer workers sim_fleet tests
	$(BIN)/ruff format --check kit cli backend bots viewer workers sim_fleet tests
	$(BIN)/lint-imports --no-logo

typecheck: $(STAMP)
	$(BIN)/mypy

pytest: $(STAMP) system-deps
	MUJOCO_GL=egl $(BIN)/pytest -q

test: $(STAMP) system-deps lint typecheck pytest

clean:
	rm -rf $(VENV) var .pytest_cache .mypy_cache .ruff_cache
