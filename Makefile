# globallocal: two commands for a newcomer - `make demo` and `make test`.
SHELL := /bin/bash
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
VIEW ?= 1
DEMO_OUT ?= results/demo
STAMP := $(VENV)/.installed

.PHONY: setup system-deps demo test lint bench clean

# Debian packages: libusb-1.0-0 (open3d links libusb-1.0.so.0; the PyPI wheel
# libusb-package is the fallback when we are not root) and chromium (the
# real-browser viewer test). Installed only when missing and when we are root.
system-deps:
	@if [ "$$(id -u)" = "0" ] && command -v apt-get >/dev/null; then \
	  missing=""; \
	  ldconfig -p | grep -q 'libusb-1.0.so.0' || missing="$$missing libusb-1.0-0"; \
	  [ -x /usr/bin/chromium ] || missing="$$missing chromium"; \
	  if [ -n "$$missing" ]; then \
	    echo "installing Debian packages:$$missing"; \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing >/dev/null; \
	  fi; \
	else echo "not root: skipping Debian packages (libusb comes from the libusb-package wheel)"; fi

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[test]'
	touch $(STAMP)

setup: system-deps $(STAMP)

demo: setup
	$(BIN)/globallocal demo --out $(DEMO_OUT) $(if $(filter 0,$(VIEW)),--no-view,)

lint: $(STAMP)
	$(BIN)/ruff check .

test: setup lint
	$(BIN)/python -m pytest -q

bench: setup
	$(BIN)/globallocal bench --profile reference --seeds 3 --out results/bench

clean:
	rm -rf $(VENV) results .pytest_cache .ruff_cache
