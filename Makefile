# fusedge: `make demo` and `make test` are the whole quick start.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
DEMO_OUT ?= demo_out

.PHONY: install install-test demo lint test bench docs clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

# Runtime install: .venv/bin/fusedge exists afterwards.
$(BIN)/fusedge: $(BIN)/python pyproject.toml
	$(BIN)/python -m pip install --quiet -e .
	@touch $@

install: $(BIN)/fusedge

# Install with the test extras (pytest, xdist, hypothesis, ruff).
$(VENV)/.test-installed: $(BIN)/fusedge
	$(BIN)/python -m pip install --quiet -e ".[test]"
	@touch $@

install-test: $(VENV)/.test-installed

demo: install
	$(BIN)/fusedge demo --out $(DEMO_OUT)

# Lint (pyflakes' rules, [tool.ruff] in pyproject.toml) before the tests: an unused import fails CI.
lint: install-test
	$(BIN)/ruff check src tests benchmarks docs

test: lint
	$(BIN)/python -m pytest -n 2 tests

# The documentation site (MkDocs Material): figures made by the code, then a strict build into site/.
$(VENV)/.docs-installed: $(BIN)/fusedge
	$(BIN)/python -m pip install --quiet -e ".[docs]"
	@touch $@

docs: $(VENV)/.docs-installed
	$(BIN)/python docs/figures/make_figures.py
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict

bench: install
	$(BIN)/python benchmarks/measure.py

clean:
	rm -rf $(VENV) $(DEMO_OUT) site docs/img/generated build *.egg-info src/*.egg-info
