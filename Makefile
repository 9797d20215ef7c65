# bayesbrdf developer entry points. `make demo` and `make test` are the README's two commands.
SHELL := /bin/bash
VENV ?= .venv
BIN := $(VENV)/bin
PYTHON_FOUND = $(shell scripts/find-python)
# The pinned versions the suite is run green on; `make test CONSTRAINTS= VENV=.venv-latest`
# tests against the newest releases instead.
CONSTRAINTS ?= constraints.txt
export BAYESBRDF_DATA ?= $(abspath ../shared/data)

.PHONY: venv demo test test-slow lint docs notebooks constraints clean

$(BIN)/.installed: pyproject.toml $(CONSTRAINTS)
	@test -x $(BIN)/python || $(PYTHON_FOUND) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet $(if $(CONSTRAINTS),-c $(CONSTRAINTS)) \
		-e '.[test,bench,docs,lint]'
	@touch $@

venv: $(BIN)/.installed

demo: venv
	$(BIN)/bayesbrdf demo

test: venv
	$(BIN)/python -m pytest -m "not slow" -q --durations=15

test-slow: venv
	$(BIN)/python -m pytest -m slow -q

lint: venv
	$(BIN)/ruff check bayesbrdf tests scripts docs
	$(BIN)/ruff format --check bayesbrdf tests scripts docs
	$(BIN)/lint-imports
	$(BIN)/mypy
	$(BIN)/nbstripout --verify notebooks/*.ipynb

docs: venv
	$(BIN)/sphinx-build -W --keep-going -q -b html docs docs/_build/html

notebooks: venv
	$(BIN)/python scripts/run_notebooks.py

constraints: venv
	{ sed -n 1,2p constraints.txt; $(BIN)/python -m pip freeze --exclude-editable | sort -f; } \
		> constraints.txt.new && mv constraints.txt.new constraints.txt

clean:
	rm -rf $(VENV) build *.egg-info docs/_build
