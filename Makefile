# Set-up and entry points. Each target creates or updates the virtual environment it needs.
PYTHON ?= python3.11
VENV   := .venv
DATA   ?= ../shared/data
BIN    := $(VENV)/bin
# No pip cache: the wheels (torch, Open3D) would sit on disk twice, and a CI run once ran out
# of disk installing them ("No space left on device", 2026-12-24).
export PIP_NO_CACHE_DIR := 1

.PHONY: demo test docs-check results results-quick clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip

# Core install: numpy, scipy, plyfile, tqdm. No torch, no Open3D.
$(VENV)/.core: pyproject.toml $(BIN)/python
	$(BIN)/python -m pip install -q -e .
	touch $@

# Test install: adds pytest, torch (the CPU wheel, for the numpy-vs-torch checks), Open3D, laspy
# and KISS-Matcher.
$(VENV)/.test: pyproject.toml $(VENV)/.core
	@# Open3D needs libusb-1.0; install it where we can (root on Debian/Ubuntu).
	@if ! ldconfig -p 2>/dev/null | grep -q libusb-1.0 && [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
		apt-get install -y -qq libusb-1.0-0 >/dev/null 2>&1 || (apt-get update -qq && apt-get install -y -qq libusb-1.0-0) >/dev/null 2>&1 || true; fi
	$(BIN)/python -m pip install -q -e '.[test,train,baselines,plot,distributed,las,kiss]'
	touch $@

demo: $(VENV)/.core
	$(BIN)/yoho demo

test: $(VENV)/.test
	$(BIN)/python -m pytest

# The documents' commands still parse and their links resolve (tests/test_docs.py, seconds; also in make test).
docs-check: $(VENV)/.test
	$(BIN)/python -m pytest tests/test_docs.py

# The evidence suite (benchmarks/suite.py): every table and figure of benchmarks/RESULTS.md's
# generated part, from the data under $(DATA), each fold model on the scene it held out. Its time
# grows with those scenes' pairs: 1.5-2 hours on 2 cores for the two smallest development scenes
# (RESULTS_ARGS="--scenes A B"), many hours for all four (RESULTS.md); the quick subset ~10 minutes.
RESULTS_ARGS ?=
results: $(VENV)/.test
	$(BIN)/python benchmarks/suite.py --data $(DATA) $(RESULTS_ARGS)

results-quick: $(VENV)/.test
	$(BIN)/python benchmarks/suite.py --data $(DATA) --quick

clean:
	rm -rf $(VENV)
