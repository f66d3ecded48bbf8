# aerial-ibvs: `make demo` flies the demo, `make test` runs the tests. Both set everything up.
SHELL := /bin/bash
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
# Debian packages for offscreen MuJoCo rendering (EGL + OSMesa). One list, also used by the Dockerfile.
APT_PACKAGES := $(shell cat deploy/apt-packages.txt 2>/dev/null)
export MUJOCO_GL ?= egl

.PHONY: demo test setup sysdeps lint bench validate clean

$(BIN)/.installed: pyproject.toml
	@test -d $(VENV) || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[test,pupil]'
	@touch $@

sysdeps:
	@missing=""; for p in $(APT_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	  if [ "$$(id -u)" = 0 ]; then \
	    echo "installing Debian packages:$$missing"; \
	    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $$missing) >/dev/null || exit 1; \
	  else \
	    echo "missing Debian packages for offscreen rendering. Run:"; \
	    echo "  sudo apt-get install -y --no-install-recommends$$missing"; exit 1; \
	  fi; \
	fi

setup: sysdeps $(BIN)/.installed

demo: setup
	$(BIN)/ibvs demo --plot demo.png

test: setup
	$(BIN)/python -m pytest -q

lint: setup
	$(BIN)/ruff check schemas services tests bench

bench: setup
	for b in bench/*.py; do $(BIN)/python $$b; done

validate: setup
	$(BIN)/python bench/validate.py --random 20

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache

# -- Foxglove tests (issue 12): Foxglove's own TypeScript packages (@mcap/core, ws-protocol, ...)
# installed exactly from tests/foxglove/node/package-lock.json before the tests run.
FOXGLOVE_NODE := tests/foxglove/node
.PHONY: foxglove-node
foxglove-node:
	@command -v npm >/dev/null || { echo "npm (Node >= 20) is needed for tests/foxglove"; exit 1; }
	cd $(FOXGLOVE_NODE) && npm ci --no-audit --no-fund --loglevel=error
test: foxglove-node
