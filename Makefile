# Two commands do all set-up on a fresh machine: `make demo` and `make test`.
# Both create the virtualenv if missing and (re)install when pyproject.toml changes.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install demo test test-fast lint chromium clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip setuptools wheel
	$(BIN)/python -m pip install -q -e '.[dev,train,judge,ray]'
	touch $(STAMP)

# pip byte-compiles what it installs, but not the source folders of an editable install; where
# PYTHONDONTWRITEBYTECODE is set (as on the project's machines) nothing would ever write their
# .pyc files, and every command would compile the package anew (~0.4 s of each start on 2 cores).
# compileall writes only the stale ones; Python checks each .pyc against its source as usual.
PACKAGE_DIRS := moral_bench builders schemas judges baselines leaderboard

install: $(STAMP)
	$(BIN)/python -m compileall -q $(PACKAGE_DIRS)

demo: install
	$(BIN)/moral-bench demo

# Headless Chromium for the leaderboard page test; the test skips, saying why, where it cannot be had.
chromium:
	@command -v chromium >/dev/null 2>&1 && command -v chromedriver >/dev/null 2>&1 || \
	  { command -v apt-get >/dev/null 2>&1 && [ "$$(id -u)" = 0 ] && \
	    { DEBIAN_FRONTEND=noninteractive apt-get install -y -q chromium chromium-driver >/dev/null 2>&1 || \
	      { apt-get update -q >/dev/null 2>&1 && DEBIAN_FRONTEND=noninteractive apt-get install -y -q chromium chromium-driver >/dev/null 2>&1; }; } || \
	    echo "chromium not installed: the HTML page test will be skipped"; }

lint: install
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

test: install chromium lint
	$(BIN)/python -m pytest -q -n auto

# The inner loop: everything but the tests marked slow (tiny model, training, packaging, demo, Ray).
test-fast: install
	$(BIN)/python -m pytest -q -n auto -m "not slow"

clean:
	rm -rf $(VENV) build dist *.egg-info demo-out
