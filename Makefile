# Two commands do all set-up on a fresh machine: `make demo` and `make test`.
# Both create the virtualenv if missing and (re)install when pyproject.toml changes.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install demo test test-fast lint chromium clean

# Bytecode: pip would byte-compile all ~21,000 files it installs (about half of a fresh install's
# time on 2 cores), most of which nothing imports. It installs with --no-compile instead, and
# Python writes each module's .pyc when it is first imported: make's commands run with
# PYTHONDONTWRITEBYTECODE emptied, which the project's machines set. The install then imports
# every module of the package and the stacks its commands load, so that neither the first
# demo nor the first test compiles them; later imports read the .pyc (checked against the source).
export PYTHONDONTWRITEBYTECODE :=
PACKAGES := moral_bench moral_bench.builders moral_bench.baselines moral_bench.judges moral_bench.leaderboard
STACKS := torch transformers transformers.models.qwen3_vl.modeling_qwen3_vl peft trl datasets ray.data openai sklearn scipy.stats inspect_ai inspect_ai.log
WARM := import importlib, pkgutil; \
  packages = [importlib.import_module(p) for p in '$(PACKAGES)'.split()]; \
  modules = [m.name for p in packages for m in pkgutil.walk_packages(p.__path__, p.__name__ + '.')]; \
  [importlib.import_module(m) for m in modules + '$(STACKS)'.split() if not m.endswith('__main__')]

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip setuptools wheel
	$(BIN)/python -m pip install -q --no-compile -e '.[dev,train,judge,ray,inspect]'
	$(BIN)/python -c "$(WARM)"
	touch $(STAMP)

# The package's own sources change between installs: compileall rewrites their stale .pyc
# files, so that a command run outside make (where PYTHONDONTWRITEBYTECODE may be set) does not
# compile the package anew (~0.4 s of each start on 2 cores).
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

# --dist worksteal: an idle worker takes queued tests from a busy one, so the suite's few long
# tests (Ray, the tiny model, the demo) do not leave one core idle at the end (186.6 -> 161.0 s
# wall for the suite on an idle 2-core machine, 2026-12-22).
test: install chromium lint
	$(BIN)/python -m pytest -q -n auto --dist worksteal

# The inner loop: everything but the tests marked slow (tiny model, training, packaging, demo, Ray).
test-fast: install
	$(BIN)/python -m pytest -q -n auto --dist worksteal -m "not slow"

clean:
	rm -rf $(VENV) build dist *.egg-info demo-out
