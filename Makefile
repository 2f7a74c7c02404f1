# The two commands that do everything on a fresh machine:
#   make sim    a whole SITL landing on the embedded default scenario (figure-8 at 4.2 m/s)
#   make test   lint, type check and the test suite
# Each creates .venv from setup.py when it is missing or older than setup.py.

# The interpreter .venv is made from: the distribution's /usr/bin/python3 when it is 3.10 or newer
# (a distribution builds it optimised; a pyenv build is configured without --enable-optimizations
# unless asked, and the lockstep ran slower on one: benchmarks/lockstep.md has both), else the
# python3 on PATH; a python3 that cannot make a venv (Debian without python3-venv) falls back to
# the one on PATH.
# `make PYTHON=... sim` chooses another.
PYTHON ?= $(shell /usr/bin/python3 -c 'import sys; sys.exit(sys.version_info < (3, 10))' 2>/dev/null && echo /usr/bin/python3 || echo python3)
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: sim test lint bench clean

$(STAMP): setup.py
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV) || { rm -rf $(VENV); python3 -m venv $(VENV); }
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[sim,dev]'
	touch $(STAMP)

sim: $(STAMP)
	mkdir -p out
	$(BIN)/deckland sim --scenario default --plot out/default.png --log out/logs --json

test: $(STAMP)
	$(BIN)/ruff check companion px4_bridge sitl tools tests
	$(BIN)/mypy
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/python -m tools.bench_all

clean:
	rm -rf $(VENV) out .pytest_cache .mypy_cache .ruff_cache
