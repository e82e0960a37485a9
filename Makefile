# OrthoFace developer commands. `make test` works on a fresh machine: it builds the venv first.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: setup lint test test-lts test-45 test-52 test-53 test-package test-core test-blender demo bench validate wheels package clean

setup: $(STAMP)

# Rebuilt only when the pins change, so repeated `make test` runs are quick.
$(STAMP): requirements.txt requirements-bundled.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -r requirements.txt
	touch $(STAMP)

test: setup lint
	$(PY) -m pytest -q tests

lint: setup
	$(VENV)/bin/ruff check .

# Python 3.13 for Blender 5.1+: `python3.13` if it runs (a pyenv shim without that version selected does not),
# else the newest of pyenv's 3.13 builds. Empty when there is none: the 5.2 targets then say so and skip.
PYTHON313 ?= python3.13
PYENV_ROOT ?= $(shell pyenv root 2>/dev/null || echo $(HOME)/.pyenv)
PY313 := $(firstword $(foreach candidate,$(PYTHON313) $(shell ls -d $(PYENV_ROOT)/versions/3.13*/bin/python3.13 \
  2>/dev/null | sort -rV),$(shell $(candidate) -c 'import sys; assert sys.version_info[:2] == (3, 13)' \
  2>/dev/null && echo $(candidate))))
NO_PY313 = echo "$@: SKIPPED: no Python 3.13 found (tried PYTHON313=$(PYTHON313) and $(PYENV_ROOT)/versions/3.13*)"

# One venv per Blender version: $(call blender_venv,DIR,REQUIREMENTS,PYTHON); rebuilt only when the pins change.
define blender_venv
$(1)/.installed: $(2) requirements-bundled.txt
	test -x $(1)/bin/python || $(3) -m venv $(1)
	$(1)/bin/python -m pip install --quiet --upgrade pip
	$(1)/bin/python -m pip install --quiet -r $(2)
	touch $$@
endef

# The Blender tests on Blender 4.2 LTS (legacy actions) and 4.5 LTS (layered actions, older API), Python 3.11.
$(eval $(call blender_venv,.venv-lts,requirements-lts.txt,$(PYTHON)))
$(eval $(call blender_venv,.venv-45,requirements-45.txt,$(PYTHON)))
test-lts: .venv-lts/.installed
	.venv-lts/bin/python -m pytest -q tests/blender

test-45: .venv-45/.installed
	.venv-45/bin/python -m pytest -q tests/blender

# Blender 5.2 LTS: Python 3.13 and numpy 2, so the core tests run there too.
$(eval $(call blender_venv,.venv-52,requirements-52.txt,$(PY313)))
test-52:
	@if [ -z "$(PY313)" ]; then $(NO_PY313); else \
	  $(MAKE) --no-print-directory .venv-52/.installed && .venv-52/bin/python -m pytest -q tests/core tests/blender; fi

# Blender 5.3, the current release: Python 3.13 and numpy 2 like 5.2; core and Blender tests.
$(eval $(call blender_venv,.venv-53,requirements-53.txt,$(PY313)))
test-53:
	@if [ -z "$(PY313)" ]; then $(NO_PY313); else \
	  $(MAKE) --no-print-directory .venv-53/.installed && .venv-53/bin/python -m pytest -q tests/core tests/blender; fi

test-core: setup
	$(PY) -m pytest -q tests/core

test-blender: setup
	$(PY) -m pytest -q tests/blender

demo: setup
	$(PY) -m bench.demo

bench: setup
	$(PY) -m bench

# Blender's own extension tool ships inside the bpy wheel and runs with plain Python. Found in whatever Python
# and Blender version the venv holds (expanded when a recipe runs, after `setup` made the venv).
BLENDER_EXT = $(firstword $(wildcard $(VENV)/lib/python3*/site-packages/bpy/*/scripts/addons_core/bl_pkg/cli/blender_ext.py))

validate: setup
	$(PY) $(BLENDER_EXT) validate .

# The wheels the manifest lists, fetched for every platform we ship and both Pythons Blender runs (3.11 for
# 4.2-5.0, 3.13 for 5.1+). pip only downloads them; it installs nothing. Each platform names the oldest OS that
# scipy 1.17.1 has a wheel for (pip picks the newest wheel not newer than it): macOS arm64 12.0, not 14.0, since
# Blender runs on macOS 11+; .ci/check_wheels.py (run by `make package`) checks every wheel's minimum OS against
# the oldest OS the Blender versions we support run on, and the README names the gap (arm64 macOS 11).
WHEEL_PLATFORMS := manylinux_2_28_x86_64 macosx_12_0_arm64 macosx_10_14_x86_64 win_amd64
WHEEL_PYTHONS := 3.11 3.13
# The pins, from requirements-bundled.txt (the one place they are set).
BUNDLED_PIN = $(shell grep -E '^$(1)==' requirements-bundled.txt)
wheels: setup
	mkdir -p wheels
	$(PY) -m pip download --quiet --no-deps --dest wheels $(call BUNDLED_PIN,c3d)
	for python in $(WHEEL_PYTHONS); do for platform in $(WHEEL_PLATFORMS); do \
	  $(PY) -m pip download --quiet --no-deps --only-binary=:all: --python-version $$python --implementation cp \
	    --platform $$platform --dest wheels $(call BUNDLED_PIN,scipy) || exit 1; \
	done; done

# One installable zip per platform in dist/ (Edit > Preferences > Get Extensions > Install from Disk).
package: wheels validate
	$(PY) .ci/check_wheels.py blender_manifest.toml
	mkdir -p dist
	$(PY) $(BLENDER_EXT) build --split-platforms --source-dir . --output-dir dist

# The shipped zip installed into a Blender whose Python has neither scipy nor py-c3d, then the whole job run:
# proves the bundled wheels carry the add-on, on Blender 5.0 (Python 3.11), 5.2 and 5.3 (Python 3.13).
PKG_ZIP := dist/orthoface-$(shell sed -n 's/^version = "\(.*\)"/\1/p' blender_manifest.toml)-linux_x64.zip
# --confcutdir: tests/conftest.py needs hypothesis, which a bare Blender does not have.
PKG_TEST = ORTHOFACE_PACKAGE_ZIP=$(CURDIR)/$(PKG_ZIP) $(1)/bin/python -m pytest -q -p no:cacheprovider \
  --rootdir tests/package --confcutdir tests/package tests/package

# Bare Blender: bpy, the numpy it runs with, and pytest, as pinned in the version's requirements.
define package_venv
$(1)/.installed: $(2)
	test -x $(1)/bin/python || $(3) -m venv $(1)
	$(1)/bin/python -m pip install --quiet --upgrade pip
	$(1)/bin/python -m pip install --quiet $$$$(grep -E '^(bpy|numpy|pytest)==' $(2))
	touch $$@
endef
$(eval $(call package_venv,.venv-pkg,requirements.txt,$(PYTHON)))
$(eval $(call package_venv,.venv-pkg-52,requirements-52.txt,$(PY313)))
$(eval $(call package_venv,.venv-pkg-53,requirements-53.txt,$(PY313)))

test-package: package .venv-pkg/.installed
	$(call PKG_TEST,.venv-pkg)
	@if [ -z "$(PY313)" ]; then $(NO_PY313); else \
	  $(MAKE) --no-print-directory .venv-pkg-52/.installed && $(call PKG_TEST,.venv-pkg-52) && \
	  $(MAKE) --no-print-directory .venv-pkg-53/.installed && $(call PKG_TEST,.venv-pkg-53); fi

clean:
	rm -rf $(VENV) .venv-lts .venv-45 .venv-52 .venv-53 .venv-pkg .venv-pkg-52 .venv-pkg-53 .pytest_cache .hypothesis build dist wheels
