# bayesbrdf developer entry points. `make demo` and `make test` are the README's two commands.
SHELL := /bin/bash
VENV := .venv
BIN := $(VENV)/bin
PYTHON_FOUND = $(shell scripts/find-python)
export BAYESBRDF_DATA ?= $(abspath ../shared/data)

.PHONY: venv demo test test-slow lint notebooks clean

$(BIN)/.installed: pyproject.toml
	@test -x $(BIN)/python || $(PYTHON_FOUND) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test,bench]'
	@touch $@

venv: $(BIN)/.installed

demo: venv
	$(BIN)/bayesbrdf demo

test: venv
	$(BIN)/ruff check bayesbrdf tests scripts
	$(BIN)/python -m pytest -m "not slow" -q

test-slow: venv
	$(BIN)/python -m pytest -m slow -q

lint: venv
	$(BIN)/ruff check bayesbrdf tests scripts
	$(BIN)/ruff format --check bayesbrdf tests scripts

clean:
	rm -rf $(VENV) build *.egg-info

notebooks: venv
	$(BIN)/python scripts/run_notebooks.py
