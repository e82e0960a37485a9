"""Shared test set-up: core importable on its own, deterministic hypothesis, shared data lookup."""

import os
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings

REPO_ROOT = Path(__file__).resolve().parents[1]
if str(REPO_ROOT) not in sys.path:
    sys.path.insert(0, str(REPO_ROOT))
TESTS = str(Path(__file__).resolve().parent)
if TESTS not in sys.path:
    sys.path.insert(0, TESTS)

from testdata import ANIMFACE_REGIONS, SHARED_DATA, animface_path  # noqa: E402,F401  (re-exported)

settings.register_profile(
    "ci", derandomize=True, deadline=None, max_examples=60,
    suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("dev", deadline=None, max_examples=60)
# Derandomized everywhere unless a developer asks otherwise: tests must be repeatable.
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


@pytest.fixture
def shared_data() -> Path:
    if not SHARED_DATA.exists():
        pytest.skip(f"shared data not found: {SHARED_DATA}")
    return SHARED_DATA


@pytest.fixture
def animface_regions():
    return {region: list(labels) for region, labels in ANIMFACE_REGIONS.items()}
