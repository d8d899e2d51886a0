# Two commands matter: `make demo` and `make test`. Both build the virtual environment first.
#
# PYTHON is the interpreter the environments are built with: a name on PATH or a path
# (`make test PYTHON=python3.12`, `PYTHON=/opt/py/bin/python3.13`). A pyenv version that is
# installed but not selected (its shim answers "command not found") is found by name under
# `pyenv root`. Any PYTHON but the default gets its own environments, named for its version
# (.venv-py3.12, .venv-py3.12-driver-1.9, ...), so the versions do not overwrite each other.
PYTHON ?= python3
PYTHON_EXE := $(shell p='$(PYTHON)'; "$$p" -c 'import sys; print(sys.executable)' 2>/dev/null \
	|| ls -d "$$(pyenv root 2>/dev/null)"/versions/*/bin/"$$p" 2>/dev/null | sort -V | tail -n 1)
ifeq ($(PYTHON_EXE),)
$(error PYTHON=$(PYTHON): no such interpreter (a name on PATH, a path, or an installed pyenv version's pythonX.Y))
endif
# Not passed on to the scripts the recipes run (docker/build-wheelhouse.sh picks its own):
# a name such as python3.10 may be runnable only through the resolution above.
unexport PYTHON
PYTHON_VERSION = $(shell $(PYTHON_EXE) -c 'import sys; print("%d.%d" % sys.version_info[:2])')
VENV ?= $(if $(filter python3,$(PYTHON)),.venv,.venv-py$(PYTHON_VERSION))
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo demo-arm test test-fast lint bench soak fuzz clean driver-venvs

# The vendor driver of older firmware lines, one environment each (a Python environment holds
# one trossen_arm), for the interop battery against --firmware-version 1.9 / 1.10. x86_64 only.
# Each is named for the environment that runs the tests ($(VENV)-driver-1.9), which is where
# tests/interop/test_vendor_driver.py looks.
ARCH := $(shell uname -m)
DRIVER_VENVS := $(if $(filter x86_64,$(ARCH)),$(VENV)-driver-1.9/.installed $(VENV)-driver-1.10/.installed)

$(VENV)-driver-%/.installed:
	$(PYTHON_EXE) -m venv $(VENV)-driver-$*
	$(VENV)-driver-$*/bin/python -m pip install --quiet 'trossen-arm==$(if $(filter 1.9,$*),1.9.3,$*.0)'
	touch $@

driver-venvs: $(DRIVER_VENVS)

$(STAMP): pyproject.toml
	$(PYTHON_EXE) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(PY) -m client.demo

demo-arm: $(STAMP)
	$(PY) -m client.arm.demo

test: $(STAMP) $(DRIVER_VENVS)
	$(PY) -m pytest

# The subset CI runs on each Python but the one it runs everything on: the codecs, the
# emulator, the vendor-driver battery and the lesson in virtual time.
FAST_TESTS := tests/protocol tests/emulator tests/interop/test_vendor_driver.py \
	tests/client/test_sweep.py tests/client/test_lesson_double_integrator.py

test-fast: $(STAMP) $(DRIVER_VENVS)
	$(PY) -m pytest $(FAST_TESTS)

lint: $(STAMP)
	$(PY) -m ruff check .
	$(PY) -m ruff format --check .
	$(PY) -m mypy

bench: $(STAMP)
	$(PY) -m bench

soak: $(STAMP)
	$(PY) -m soak

fuzz: $(STAMP)
	$(PY) -m soak --only fuzz engine

clean:
	rm -rf $(VENV) $(VENV)-driver-* bench/.venv-sim .pytest_cache .mypy_cache .ruff_cache

# --- docker: images, compose stack and tests; see docker/README.md -------------------------
# BASE_IMAGE (environment or `make ... BASE_IMAGE=tag`) is the images' base; unset, the
# Dockerfile's default, python:3.11-slim-bookworm. `make docker-base` prints a local one.
# The images build their wheels themselves; `make wheelhouse` is for builders without an index.
COMPOSE ?= $(shell docker compose version >/dev/null 2>&1 && echo 'docker compose' || echo docker-compose)
COMPOSE_ENV := $(if $(BASE_IMAGE),BASE_IMAGE=$(BASE_IMAGE))
COMPOSE_FILE_ARG := -f docker/compose.yaml

.PHONY: docker-base wheelhouse docker-images compose-up compose-test

docker-base:
	docker/build-base-image.sh

wheelhouse: $(STAMP)
	PYTHON=$(PY) docker/build-wheelhouse.sh

docker-images:
	$(COMPOSE_ENV) $(COMPOSE) $(COMPOSE_FILE_ARG) --profile test --profile rerun build

compose-up:
	$(COMPOSE_ENV) $(COMPOSE) $(COMPOSE_FILE_ARG) up --build --exit-code-from client

compose-test: $(STAMP)
	$(COMPOSE_ENV) $(PY) -m pytest tests/compose -m compose -v
# --- end docker ------------------------------------------------------------------------------
