# hcbench: `make run` serves the app with a demo study; `make test` runs the whole suite.
# Both set up what they need (a .venv here, the migrations, the test browser) on first use.

PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
HOST   ?= 127.0.0.1
PORT   ?= 8000

# Test against the local PostgreSQL too when one answers (CI sets this explicitly).
PG_TEST_URL := postgresql+psycopg://postgres@127.0.0.1:5432/test
HCBENCH_TEST_POSTGRES_URL ?= $(shell pg_isready -q -h 127.0.0.1 -p 5432 2>/dev/null && echo $(PG_TEST_URL))
export HCBENCH_TEST_POSTGRES_URL

# One worker more than there are cores: with one per core about a quarter of the machine
# sat idle (servers and Chromium starting, fsyncs, the other side of a socket), which the
# extra worker fills; two more made it slower again (docs/benchmarks.md, "Test suite").
PYTEST_WORKERS ?= $(shell echo $$(( $$(nproc) + 1 )))

.PHONY: run test lint format bench test-tools clean help

help:
	@echo "make run    - set up and serve hcbench on http://$(HOST):$(PORT) (SQLite, demo study)"
	@echo "make test   - set up and run ruff and the whole test suite"
	@echo "make bench  - run the benchmarks under bench/ and print their figures"
	@echo "make clean  - remove the virtualenv and local data (var/)"

$(BIN)/python:
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else "hcbench needs Python 3.11 or newer (set PYTHON=python3.11)")'
	$(PYTHON) -m venv $(VENV)

$(VENV)/.installed: pyproject.toml | $(BIN)/python
	$(BIN)/pip install --quiet -e .
	@touch $@

$(VENV)/.installed-dev: pyproject.toml | $(BIN)/python
	$(BIN)/pip install --quiet -e '.[dev]'
	@touch $@ $(VENV)/.installed

run: $(VENV)/.installed
	$(BIN)/hcbench setup
	$(BIN)/hcbench serve --host $(HOST) --port $(PORT)

# Debian's Chromium for the browser tests, docker-compose to validate the compose file and R
# (afex, lme4, emmeans, jsonlite, metafor) for the cross-check in tests/r. Installed only when running
# as root; elsewhere those tests skip with a message (HCBENCH_REQUIRE_BROWSER=1 and
# HCBENCH_REQUIRE_R=1, set by CI, turn that skip into a failure).
test-tools:
	@if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	  missing=""; \
	  [ -x /usr/bin/chromium ] || missing="$$missing chromium"; \
	  command -v docker-compose >/dev/null || missing="$$missing docker-compose"; \
	  for r in afex lme4 emmeans jsonlite metafor; do \
	    Rscript -e "library($$r)" >/dev/null 2>&1 || missing="$$missing r-cran-$$r"; \
	  done; \
	  command -v Rscript >/dev/null || missing="$$missing r-base-core"; \
	  if [ -n "$$missing" ]; then \
	    echo "Installing$$missing with apt-get"; \
	    DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends $$missing \
	    || { apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends $$missing; }; \
	  fi; \
	fi

# Some sandboxes and CI images set PYTHONDONTWRITEBYTECODE=1. Then every test worker, and every
# server and CLI process the tests start, compiles hcbench's modules from source again (about
# 0.5 s of CPU each), and pytest rewrites the asserts of every test module again in each worker:
# the suite writes its bytecode (into the ignored __pycache__/ folders), compiled once up front.
PY_SOURCES := app analysis hcbench_wire hcbench_robot hcbench_ros migrations bench tests

test: $(VENV)/.installed-dev test-tools
	$(BIN)/ruff check .
	PYTHONDONTWRITEBYTECODE= $(BIN)/python -m compileall -q -j 0 $(PY_SOURCES)
	PYTHONDONTWRITEBYTECODE= $(BIN)/pytest -n $(PYTEST_WORKERS) --durations=25

lint: $(VENV)/.installed-dev
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

format: $(VENV)/.installed-dev
	$(BIN)/ruff check --fix .
	$(BIN)/ruff format .

bench: $(VENV)/.installed-dev
	$(BIN)/python -m bench

clean:
	rm -rf $(VENV) var test-artifacts .pytest_cache .ruff_cache
	find $(PY_SOURCES) -name __pycache__ -type d -prune -exec rm -rf {} +
