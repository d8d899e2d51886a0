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

.PHONY: demo demo-arm test test-fast lint bench soak fuzz clean driver-venvs lerobot-venv \
	lerobot-venv-try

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

# LeRobot with the vendor's plugin (lerobot_trossen: widowxai_* / bi_widowxai_* robots and
# teleoperators), for tests/lerobot. The plugin wants Python 3.12 and is not on PyPI: its two
# packages are installed from its published source at a pinned commit (LEROBOT_TROSSEN_GIT may
# name any clone of it, a local one included). LEROBOT_VERSION is the release the plugin's own
# lock file was made with. lerobot pulls torch: a few GB, a few minutes.
LEROBOT_VERSION ?= 0.5.1
LEROBOT_TROSSEN_GIT ?= https://github.com/TrossenRobotics/lerobot_trossen
LEROBOT_TROSSEN_COMMIT ?= ca54910f09d3bb24bc1901fe8104e7fdaa674683
LEROBOT_PYTHON ?= python3.12
LEROBOT_VENV ?= .venv-lerobot
# Why the environment could not be built, one line, read by tests/lerobot for its skip reason.
LEROBOT_UNAVAILABLE := $(LEROBOT_VENV).unavailable
LEROBOT_PYTHON_EXE := $(shell p='$(LEROBOT_PYTHON)'; "$$p" -c 'import sys; print(sys.executable)' \
	2>/dev/null || ls -d "$$(pyenv root 2>/dev/null)"/versions/*/bin/"$$p" 2>/dev/null \
	| sort -V | tail -n 1)

$(LEROBOT_VENV)/.installed:
	@rm -f $(LEROBOT_UNAVAILABLE)
	@fail() { echo "LeRobot environment not built: $$1" | tee $(LEROBOT_UNAVAILABLE) >&2; exit 1; }; \
	[ "$(ARCH)" = x86_64 ] || fail "trossen-arm is published for x86_64 only ($(ARCH) here)"; \
	[ -n "$(LEROBOT_PYTHON_EXE)" ] || fail "no $(LEROBOT_PYTHON) (the plugin wants Python 3.12; set LEROBOT_PYTHON)"; \
	rm -rf $(LEROBOT_VENV).src; \
	GIT_TERMINAL_PROMPT=0 git -c http.lowSpeedLimit=1000 -c http.lowSpeedTime=30 clone --quiet \
		--no-checkout '$(LEROBOT_TROSSEN_GIT)' $(LEROBOT_VENV).src 2>/dev/null \
		|| fail "plugin source $(LEROBOT_TROSSEN_GIT) unreachable (set LEROBOT_TROSSEN_GIT to a clone)"; \
	git -C $(LEROBOT_VENV).src checkout --quiet $(LEROBOT_TROSSEN_COMMIT) \
		|| fail "plugin commit $(LEROBOT_TROSSEN_COMMIT) not in $(LEROBOT_TROSSEN_GIT)"; \
	rm -rf $(LEROBOT_VENV); \
	$(LEROBOT_PYTHON_EXE) -m venv $(LEROBOT_VENV) || fail "$(LEROBOT_PYTHON_EXE) -m venv failed"; \
	$(LEROBOT_VENV)/bin/python -m pip install --quiet 'lerobot==$(LEROBOT_VERSION)' \
		'trossen-arm==1.11.0' || fail "pip install lerobot==$(LEROBOT_VERSION) failed"; \
	$(LEROBOT_VENV)/bin/python -m pip install --quiet \
		$(LEROBOT_VENV).src/packages/lerobot_robot_trossen \
		$(LEROBOT_VENV).src/packages/lerobot_teleoperator_trossen \
		|| fail "pip install of the plugin's packages failed"; \
	rm -rf $(LEROBOT_VENV).src
	touch $@

lerobot-venv: $(LEROBOT_VENV)/.installed

# `make test` attempts the environment; where it cannot be built (no Python 3.12, GitHub out
# of reach) the reason is in $(LEROBOT_UNAVAILABLE) and tests/lerobot skip with it.
lerobot-venv-try:
	@$(MAKE) --no-print-directory $(LEROBOT_VENV)/.installed || true

$(STAMP): pyproject.toml
	$(PYTHON_EXE) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(PY) -m client.demo

demo-arm: $(STAMP)
	$(PY) -m client.arm.demo

test: $(STAMP) $(DRIVER_VENVS) lerobot-venv-try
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
	rm -rf $(VENV) $(VENV)-driver-* $(LEROBOT_VENV) $(LEROBOT_VENV).* bench/.venv-sim .pytest_cache .mypy_cache .ruff_cache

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

# A rebuild moves the tags to new images; the ones they named before are removed after it (with
# the layers only they used), or every rebuild would leave a gigabyte or more behind. The build
# cache is kept. An old image a stopped container still uses stays.
docker-images:
	@old=$$(docker images --quiet --filter reference='inerve-hil/*' | sort -u); \
	$(COMPOSE_ENV) $(COMPOSE) $(COMPOSE_FILE_ARG) --profile test --profile rerun build || exit 1; \
	new=$$(docker images --quiet --filter reference='inerve-hil/*'); \
	for id in $$old; do \
		echo "$$new" | grep -qx "$$id" || docker rmi "$$id" >/dev/null 2>&1 || true; \
	done

compose-up:
	$(COMPOSE_ENV) $(COMPOSE) $(COMPOSE_FILE_ARG) up --build --exit-code-from client

compose-test: $(STAMP)
	$(COMPOSE_ENV) $(PY) -m pytest tests/compose -m compose -v
# --- end docker ------------------------------------------------------------------------------
