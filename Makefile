# Two entry points: `make run` (set up and start the study server) and `make test`.
# Both create the virtual environment on first use.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test lint bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e '.[dev]'
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/e3t-study serve

# Most tests run on every core (pytest-xdist, up to 4 workers). The timing tests then run alone, so
# that a parallel worker's training does not move their tick lateness. The browser tests run in a
# process of their own: Playwright's sync API leaves an event loop in the main thread, which the
# server tests' asyncio.run() would then refuse.
test: $(STAMP)
	$(BIN)/ruff check agents server study tests
	$(BIN)/mypy agents server study
	$(BIN)/pytest -m "not browser and not timing" -n auto --maxprocesses 4
	$(BIN)/pytest -m timing
	$(BIN)/pytest -m browser

bench: $(STAMP)
	$(BIN)/python -m agents.overcooked bench

clean:
	rm -rf $(VENV)
