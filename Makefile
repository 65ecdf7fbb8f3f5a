# Two commands do everything on a fresh machine: `make demo` and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
TESTSTAMP := $(VENV)/.installed-test

.PHONY: demo test lint bench clean

# Wheels only (nothing is compiled on this machine) and no byte-compiling of every installed module up front
# (Python compiles what it imports, once): the install is most of `make demo`'s first run. The venv's own pip
# is recent enough for an editable pyproject install, so it is not upgraded first.
PIP_INSTALL := $(BIN)/python -m pip install -q --only-binary=:all: --no-compile

$(BIN)/python:
	$(PY) -m venv $(VENV)

$(STAMP): pyproject.toml | $(BIN)/python
	$(PIP_INSTALL) -e .
	touch $@

$(TESTSTAMP): pyproject.toml | $(BIN)/python
	$(PIP_INSTALL) -e '.[test]'
	touch $@ $(STAMP)

demo: $(STAMP)
	$(BIN)/uwbswarm demo

lint: $(TESTSTAMP)
	$(BIN)/ruff check src tests benchmarks examples
	$(BIN)/mypy

test: lint
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/python -m pip install -q -r benchmarks/requirements.txt
	for b in benchmarks/*.py; do echo "== $$b"; $(BIN)/python $$b || exit 1; done

clean:
	rm -rf $(VENV) build *.egg-info src/*.egg-info .pytest_cache .mypy_cache .ruff_cache
