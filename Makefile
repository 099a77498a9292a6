# `make demo` and `make test` each work as the only command on a fresh clone.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
FLOORS := .venv-floors
# `make floors`: the tests (all but the notebooks') under the oldest declared dependencies
FLOORS_TESTS ?= tests --ignore=tests/test_notebooks.py

.PHONY: demo test install clean bench notebooks floors

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/python -m jaxbrach.demo --out out

# the suite on TEST_WORKERS processes (pytest-xdist; tests/conftest.py groups the tests by module)
TEST_WORKERS ?= 2
test: $(STAMP)
	$(BIN)/python -m pytest -n $(TEST_WORKERS) --dist loadgroup

notebooks: $(STAMP)
	$(BIN)/python notebooks/execute.py

$(FLOORS)/.installed: pyproject.toml .ci/floors.txt
	test -x $(FLOORS)/bin/python || $(PYTHON) -m venv $(FLOORS)
	$(FLOORS)/bin/python -m pip install --quiet --upgrade pip
	$(FLOORS)/bin/python -m pip install --quiet -c .ci/floors.txt -e '.[test]'
	touch $@

floors: $(FLOORS)/.installed
	$(FLOORS)/bin/python -m pip list 2>/dev/null | grep -Ei '^(jax|jaxlib|numpy|optax|matplotlib) '
	$(FLOORS)/bin/python -m pytest $(FLOORS_TESTS)

bench: $(STAMP)
	$(BIN)/jaxbrach bench

clean:
	rm -rf $(VENV) $(FLOORS) out .pytest_cache
