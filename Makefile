# Two commands matter: `make demo` and `make test`. Both build the virtual environment first.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo demo-arm test lint bench soak fuzz clean driver-venvs

# The vendor driver of older firmware lines, one environment each (a Python environment holds
# one trossen_arm), for the interop battery against --firmware-version 1.9 / 1.10. x86_64 only.
ARCH := $(shell uname -m)
DRIVER_VENVS := $(if $(filter x86_64,$(ARCH)),.venv-driver-1.9/.installed .venv-driver-1.10/.installed)

.venv-driver-%/.installed:
	$(PYTHON) -m venv .venv-driver-$*
	.venv-driver-$*/bin/python -m pip install --quiet 'trossen-arm==$(if $(filter 1.9,$*),1.9.3,$*.0)'
	touch $@

driver-venvs: $(DRIVER_VENVS)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(PY) -m client.demo

demo-arm: $(STAMP)
	$(PY) -m client.arm.demo

test: $(STAMP) $(DRIVER_VENVS)
	$(PY) -m pytest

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
	rm -rf $(VENV) .venv-driver-* bench/.venv-sim .pytest_cache .mypy_cache .ruff_cache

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
