# Set-up and entry points. Each target creates or updates the virtual environment it needs.
PYTHON ?= python3.11
VENV   := .venv
BIN    := $(VENV)/bin

.PHONY: demo test benchmark clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip

# Core install: numpy, scipy, plyfile, tqdm. No torch, no Open3D.
$(VENV)/.core: pyproject.toml $(BIN)/python
	$(BIN)/python -m pip install -q -e .
	touch $@

# Test install: adds pytest, torch (the CPU wheel, for the numpy-vs-torch checks) and Open3D.
$(VENV)/.test: pyproject.toml $(VENV)/.core
	@# Open3D needs libusb-1.0; install it where we can (root on Debian/Ubuntu).
	@if ! ldconfig -p 2>/dev/null | grep -q libusb-1.0 && [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
		apt-get install -y -qq libusb-1.0-0 >/dev/null 2>&1 || (apt-get update -qq && apt-get install -y -qq libusb-1.0-0) >/dev/null 2>&1 || true; fi
	$(BIN)/python -m pip install -q -e '.[test,train,baselines,plot,distributed]'
	touch $@

demo: $(VENV)/.core
	$(BIN)/yoho demo

test: $(VENV)/.test
	$(BIN)/python -m pytest

clean:
	rm -rf $(VENV)
