# Every target creates (or reuses) the local virtual environment first, so on a
# fresh machine `make bench` and `make test` are the whole set-up.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp

.PHONY: install lint test test-fast bench perf readme clean

install: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test,dist,lint]'
	touch $(STAMP)

# ruff over the code (rules in pyproject.toml) and mypy over bench/
lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy

# every test and the packages' doctests, on the machine's two cores (pytest-xdist); test-fast leaves out the slow
# and the Dask tests
TEST_WORKERS ?= 2
test: $(STAMP)
	$(BIN)/python -m pytest -n $(TEST_WORKERS)

test-fast: $(STAMP)
	$(BIN)/python -m pytest -n $(TEST_WORKERS) -m "not slow and not dask"

bench: $(STAMP)
	$(BIN)/tunebench run

perf: $(STAMP)
	$(BIN)/tunebench perf

# recompute every figure the README quotes (tests/test_readme.py checks them)
readme: $(STAMP)
	$(BIN)/python -m tests.readme_figures

clean:
	rm -rf $(VENV) build *.egg-info
