# bodylink: two commands do all the set-up.
#   make run   create .venv if needed, install, start the daemon on the loopback backend (real time)
#   make test  the same set-up, then lint (ruff, import contracts), type-check and the whole test suite
#   make test-fast  the tests not marked slow (no Zenoh session, no long trial, no lint): about 30 s
#
# System packages: none for the loopback backend. The test suite uses systemd-analyze (Debian: systemd)
# to verify scripts/bodylink.service and skips that one test, saying so, where it is absent; .ci/run
# installs it. The viewer's end-to-end tests drive Debian's chromium (apt-get install chromium) through
# playwright and skip, saying so, where /usr/bin/chromium is absent; .ci/run installs it. The
# SpaceMouse tests feed report bytes through pyspacemouse's parser and need no HID library.
# Real hardware needs:
#   libhidapi-hidraw0   (Debian/Ubuntu: apt-get install libhidapi-hidraw0) for a SpaceMouse
#   kortex_api          Kinova's wheel, not on the public index (README, "Lab set-up") for a Gen3

PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: run test test-fast lint lint-style lint-types lint-layers bench clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/bodylink run --config config.yaml --clock real

# The three checks at once (mypy and the import contracts each take a core for tens of seconds).
lint: $(STAMP)
	$(MAKE) --no-print-directory -j 3 --output-sync=target lint-style lint-types lint-layers

lint-style: $(STAMP)
	$(BIN)/ruff check common protocol adapters daemon apps tests scripts

lint-types: $(STAMP)
	$(BIN)/mypy

lint-layers: $(STAMP)
	$(BIN)/lint-imports

# Two passes. The deterministic tests (simulated clock, pure code) on two workers, one per core; then
# the tests marked realtime (real clock, signals, child processes, threads and sockets with deadlines)
# on one worker, the machine to itself: they keep their deadlines only with a core free (beside a
# computing worker one of them missed a 1 s exit bound).
test: $(STAMP) lint
	$(BIN)/python -m pytest -n 2 -m "not realtime"
	$(BIN)/python -m pytest -m realtime

test-fast: $(STAMP)
	$(BIN)/python -m pytest -m "not slow" -q

bench: $(STAMP)
	$(BIN)/python scripts/bench_loop.py --json
	$(BIN)/python scripts/bench_stop.py --json
	$(BIN)/python scripts/bench_replay.py --json
	$(BIN)/python scripts/bench_memory.py --minutes 10 --json  # the RSS and its hourly growth; --minutes 60 for the hour

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .mypy_cache .ruff_cache
