# `make demo` and `make test` each work as the only command on a fresh clone.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
FLOORS := .venv-floors
# `make floors`: the fast tier under the oldest declared dependencies
FLOORS_TESTS ?= tests -m "not slow"
# the suite on TEST_WORKERS processes (pytest-xdist; tests/conftest.py groups the tests by module)
TEST_WORKERS ?= 2
PYTEST := $(BIN)/python -m pytest -n $(TEST_WORKERS) --dist loadgroup

.PHONY: demo test test-slow test-all lint format install clean bench notebooks floors

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/jaxbrach demo --out out

# the fast tier: every module's behaviour at small sizes (a few minutes on 2 cores)
test: $(STAMP)
	$(PYTEST) -m "not slow"

# the slow tier: end-to-end tuning and plan chains, notebooks, long horizons
test-slow: $(STAMP)
	$(PYTEST) -m slow

test-all: $(STAMP)
	$(PYTEST)

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

format: $(STAMP)
	$(BIN)/ruff check --fix .
	$(BIN)/ruff format .

notebooks: $(STAMP)
	$(BIN)/python notebooks/execute.py

$(FLOORS)/.installed: pyproject.toml .ci/floors.txt
	test -x $(FLOORS)/bin/python || $(PYTHON) -m venv $(FLOORS)
	$(FLOORS)/bin/python -m pip install --quiet --upgrade pip
	$(FLOORS)/bin/python -m pip install --quiet -c .ci/floors.txt -e '.[test]'
	touch $@

floors: $(FLOORS)/.installed
	$(FLOORS)/bin/python -m pip list 2>/dev/null | grep -Ei '^(jax|jaxlib|numpy|optax|matplotlib|optimistix|equinox) '
	$(FLOORS)/bin/python -m pytest $(FLOORS_TESTS)

bench: $(STAMP)
	$(BIN)/jaxbrach bench

clean:
	rm -rf $(VENV) $(FLOORS) out .pytest_cache
