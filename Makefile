# OrthoFace developer commands. `make test` works on a fresh machine: it builds the venv first.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: setup test test-core test-blender demo bench validate clean

setup: $(STAMP)

# Rebuilt only when the pins change, so repeated `make test` runs are quick.
$(STAMP): requirements.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -r requirements.txt
	touch $(STAMP)

test: setup
	$(PY) -m pytest -q tests

test-core: setup
	$(PY) -m pytest -q tests/core

test-blender: setup
	$(PY) -m pytest -q tests/blender

demo: setup
	$(PY) -m bench.demo

bench: setup
	$(PY) -m bench

validate: setup
	$(PY) $(VENV)/lib/python3.11/site-packages/bpy/5.0/scripts/addons_core/bl_pkg/cli/blender_ext.py validate .

clean:
	rm -rf $(VENV) .pytest_cache .hypothesis
