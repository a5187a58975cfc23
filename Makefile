# Two commands on a fresh clone (Python 3.11 or newer on the PATH):
#   make serve   set up .venv, migrate the SQLite database, load the demo catalog, serve on :8000
#   make test    set up .venv and run the whole test suite
# Settings come from GTP_* environment variables (README.md); `make test` honours GTP_TEST_DATABASE_URL.

PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
BIN := $(VENV)/bin
HOST ?= 127.0.0.1
PORT ?= 8000

.PHONY: setup serve test lint clean

$(BIN)/gtp: pyproject.toml
	@$(PYTHON) -c 'import sys; assert sys.version_info >= (3, 11), "gtp needs Python 3.11 or newer; run make PYTHON=/path/to/python3.11"'
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $@

setup: $(BIN)/gtp

serve: setup
	$(BIN)/gtp db upgrade
	$(BIN)/gtp demo
	$(BIN)/gtp serve --host $(HOST) --port $(PORT)

test: setup
	$(BIN)/python -m pytest

lint: setup
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy gtp/ service/

clean:
	rm -rf $(VENV) gtp.db gtp.db-wal gtp.db-shm
