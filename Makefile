# Two commands on a fresh machine: `make demo` and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin

.PHONY: venv demo test lint typecheck bench clean

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	# the CPU build of torch lies on this disk; plain `torch` would pull a multi-GB CUDA build
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e ".[train,plot,dev,fetch,graph,fast,stats,ray]"

venv: $(BIN)/python

demo: venv
	$(BIN)/precondrl demo --steps 150000 --episodes 100

# two workers (pytest-xdist) for the tests that can share the cores, then the serial ones (a local Ray instance)
test: venv
	$(BIN)/python -m pytest -n 2 -m "not serial"
	$(BIN)/python -m pytest -m serial

lint: venv
	$(BIN)/ruff check src tests

typecheck: venv
	$(BIN)/mypy

bench: venv
	$(BIN)/precondrl bench overhead minigrid-om-1dlh

clean:
	rm -rf $(VENV) runs .pytest_cache .mypy_cache
