# gshoi developer entry points. `make demo` and `make test` are the README's two commands.
#
# Installs go through requirements.lock (every package pinned, torch included), so each
# machine reproduces CI exactly. `make test-latest` runs the suite on the newest releases
# in a separate venv; `make lock` does the same and, when it passes, rewrites the lock.
PYTHON ?= python3.11
VENV   ?= .venv
LATEST ?= .venv-latest
LOCK   := requirements.lock
# The CPU build on this machine's disk. Never let torch resolve freely (a multi-GB CUDA build).
TORCH  := torch==2.13.0
PY     := $(VENV)/bin/python
LPY    := $(LATEST)/bin/python
STAMP  := $(VENV)/.installed
PIP    := -m pip install --quiet --disable-pip-version-check

.PHONY: install demo test test-latest lock lint bench clean

$(STAMP): pyproject.toml $(LOCK)
	@command -v $(PYTHON) >/dev/null 2>&1 || { echo "need $(PYTHON) on PATH (or: make PYTHON=python3)"; exit 1; }
	$(PYTHON) -m venv --clear $(VENV)
	$(PY) $(PIP) -c $(LOCK) pip setuptools
	$(PY) $(PIP) -c $(LOCK) $(TORCH)
	$(PY) $(PIP) -c $(LOCK) --no-build-isolation -e ".[dev]"
	$(PY) -m pip check
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/gshoi demo --out out/demo

# GSHOI_LOCKED tells tests/test_lock.py to check that what is installed is exactly the lock.
test: $(STAMP)
	GSHOI_LOCKED=1 $(PY) -m pytest -q

# The newest releases that pyproject.toml's ranges allow, torch excepted, in a fresh venv.
# GSHOI_UNLOCKED: tests/test_lock.py checks the lock `make lock` would write from this venv.
test-latest:
	@command -v $(PYTHON) >/dev/null 2>&1 || { echo "need $(PYTHON) on PATH (or: make PYTHON=python3)"; exit 1; }
	$(PYTHON) -m venv --clear $(LATEST)
	$(LPY) $(PIP) --upgrade pip setuptools
	$(LPY) $(PIP) $(TORCH)
	$(LPY) $(PIP) --no-build-isolation -e ".[dev]"
	$(LPY) -m pip check
	GSHOI_UNLOCKED=1 $(LPY) -m pytest -q

# Rewrite the lock from the venv test-latest just ran green; then `make test` reinstalls.
lock: test-latest
	$(LPY) tools/write_lock.py --out $(LOCK)

lint: $(STAMP)
	$(VENV)/bin/ruff check . && $(VENV)/bin/ruff format --check .

bench: $(STAMP)
	for b in hand splat sim hardware fig4; do $(PY) bench/$$b.py || exit 1; done

clean:
	rm -rf $(VENV) $(LATEST) out .pytest_cache *.egg-info
