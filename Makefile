# fusedge: `make demo` and `make test` are the whole quick start.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
DEMO_OUT ?= demo_out

.PHONY: install install-test demo test bench clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

# Runtime install: .venv/bin/fusedge exists afterwards.
$(BIN)/fusedge: $(BIN)/python pyproject.toml
	$(BIN)/python -m pip install --quiet -e .
	@touch $@

install: $(BIN)/fusedge

# Install with the test extras (pytest, xdist, hypothesis).
$(VENV)/.test-installed: $(BIN)/fusedge
	$(BIN)/python -m pip install --quiet -e ".[test]"
	@touch $@

install-test: $(VENV)/.test-installed

demo: install
	$(BIN)/fusedge demo --out $(DEMO_OUT)

test: install-test
	$(BIN)/python -m pytest -n 2 tests

bench: install
	$(BIN)/python benchmarks/measure.py

clean:
	rm -rf $(VENV) $(DEMO_OUT) build *.egg-info src/*.egg-info
