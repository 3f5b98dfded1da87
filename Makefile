# `make demo` and `make test` work on a fresh machine with only Python 3.11 to 3.13, pip and make.
# On 3.12 and 3.13 pybullet has no wheel: pip builds it from source, which needs a C++ compiler
# and takes about 4 minutes the first time.
PYTHON ?= $(shell for p in python3.11 python3.12 python3.13 python3; do \
	$$p -c 'import sys; sys.exit(not (3, 11) <= sys.version_info[:2] <= (3, 13))' 2>/dev/null && echo $$p && break; \
	done)
VENV ?= .venv
BIN := $(VENV)/bin
INSTALLED := $(VENV)/.installed
INSTALLED_TRAIN := $(VENV)/.installed-train

.PHONY: demo test test-fast test-stress test-random lint typecheck format docs bench bench-builds clean

$(INSTALLED): pyproject.toml
	@test -n "$(PYTHON)" || { echo "make: needs Python 3.11, 3.12 or 3.13 on PATH (or PYTHON=...)"; exit 2; }
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $@

# The train extra (ultralytics, torch, onnx) for `llmdrone vision train` and its test; nothing else
# needs it, so `make test-fast` and `make demo` go without.
$(INSTALLED_TRAIN): $(INSTALLED)
	$(BIN)/pip install --quiet -e '.[dev,train]'
	touch $@

demo: $(INSTALLED)
	$(BIN)/llmdrone demo

# Everything: lint, format, types, the docs, and every test, multi-process and multi-host ones included.
# PYTEST_ARGS="-p randomly" runs them in a shuffled order.
test: lint typecheck docs $(INSTALLED_TRAIN)
	$(BIN)/pytest $(PYTEST_ARGS)

# Unit tests only, on the in-memory bus and fakes: under 30 s.
test-fast: $(INSTALLED)
	$(BIN)/pytest -m "not integration and not live"

# The integration tests with both cores kept busy by tools/busy.py: what passes only on an idle
# machine fails here.
test-stress: $(INSTALLED_TRAIN)
	$(BIN)/python tools/busy.py -- $(BIN)/pytest -m integration

# Every test in a shuffled order (pytest-randomly; it prints the seed, and `-p randomly
# -p no:cacheprovider --randomly-seed=N` repeats it): what passes only after another test fails here.
test-random: $(INSTALLED_TRAIN)
	$(BIN)/pytest -p randomly

lint: $(INSTALLED)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

typecheck: $(INSTALLED)
	$(BIN)/python tools/typecheck.py

format: $(INSTALLED)
	$(BIN)/ruff check --fix .
	$(BIN)/ruff format .

# The documentation site (mkdocs.yml, docs/) in strict mode: a broken link or anchor, or a page left
# out of the nav, fails it. The site goes to $(VENV)/site, out of git's way; NO_MKDOCS_2_WARNING
# quiets mkdocs-material's notice about its own end of life, which is not about these docs.
docs: $(INSTALLED)
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict --site-dir $(VENV)/site

bench: $(INSTALLED)
	$(BIN)/python bench/bus.py
	$(BIN)/python bench/planner.py
	$(BIN)/python bench/recorder.py
	$(BIN)/python bench/view.py
	$(BIN)/python bench/sim.py
	$(BIN)/python bench/render.py
	$(BIN)/python bench/vision.py
	$(BIN)/python bench/check.py
	$(BIN)/python bench/vision_pickup.py
	$(BIN)/python bench/vision_sync.py
	$(BIN)/python bench/vision_detector.py

# Whole builds under the lab preset, 40 fresh systems: about 40 minutes here.
bench-builds: $(INSTALLED)
	$(BIN)/python bench/builds.py --presets lab --seeds 10 --profile fast --speed 3 --jobs 2

clean:
	rm -rf $(VENV) *.egg-info .pytest_cache .ruff_cache .typecheck
