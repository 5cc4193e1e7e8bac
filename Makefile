# Every target does its own set-up on a fresh machine.
VENV := .venv
PY := $(VENV)/bin/python
PIP := $(VENV)/bin/pip
STAMP := $(VENV)/.installed

.PHONY: install run test lint bench demo postgresql

$(STAMP): pyproject.toml package.json
	test -x $(PY) || python3 -m venv $(VENV)
	# The CPU build of torch first: a bare requirement would pull a multi-GB CUDA build.
	$(PIP) install -q torch==2.13.0
	$(PIP) install -q -e '.[dev]'
	npm install --silent --no-audit --no-fund
	touch $(STAMP)

install: $(STAMP)

# The browser tests drive Debian's Chromium through Playwright (never a downloaded browser).
CHROMIUM := /usr/bin/chromium
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)
$(CHROMIUM):
	$(SUDO) apt-get update -qq
	$(SUDO) apt-get install -y -qq chromium

# The app's tests run on a throwaway PostgreSQL too (tests/support/postgres.py: initdb + pg_ctl on a temporary
# directory and a free port, stopped after the tests): Debian's server binaries, installed if missing.
postgresql:
	@command -v pg_ctl >/dev/null || ls /usr/lib/postgresql/*/bin/pg_ctl >/dev/null 2>&1 || \
		{ $(SUDO) apt-get update -qq && $(SUDO) apt-get install -y -qq postgresql; }

run: $(STAMP)
	$(VENV)/bin/overseer serve

demo: $(STAMP)
	$(VENV)/bin/overseer run --env gridworld --condition hybrid-blocker --seed 0 --out runs/demo

# Two test processes: most tests wait on real servers, workers and a browser, not on a core.
test: $(STAMP) $(CHROMIUM) postgresql
	$(VENV)/bin/python -m pytest -q -n 2

lint: $(STAMP)
	$(VENV)/bin/ruff check app trainer tests benchmarks

bench: $(STAMP)
	$(VENV)/bin/python benchmarks/mpc_speed.py
	$(VENV)/bin/python benchmarks/full_run.py
	$(VENV)/bin/python benchmarks/api_roundtrip.py
	$(VENV)/bin/python benchmarks/frames.py
	$(VENV)/bin/python benchmarks/streams.py
	$(VENV)/bin/python benchmarks/schema_fuzz.py
