# Two commands matter: `make demo` and `make test`. Both build the virtual environment first.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test lint bench soak clean driver-venvs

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

test: $(STAMP) $(DRIVER_VENVS)
	$(PY) -m pytest

lint: $(STAMP)
	$(PY) -m ruff check .
	$(PY) -m ruff format --check .
	$(PY) -m mypy

bench: $(STAMP)
	$(PY) -m bench

clean:
	rm -rf $(VENV) .venv-driver-* .pytest_cache .mypy_cache .ruff_cache
