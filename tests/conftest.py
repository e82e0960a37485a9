"""Shared test set-up: core importable on its own, deterministic hypothesis, shared data lookup."""

import os
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings

REPO_ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO_ROOT.parent / "shared" / "data"
ANIMFACE_TAKES = ("JawMoCap.c3d", "CheeksMoCap.c3d", "EyebrowsMoCap.c3d")

if str(REPO_ROOT) not in sys.path:
    sys.path.insert(0, str(REPO_ROOT))

settings.register_profile(
    "ci", derandomize=True, deadline=None, max_examples=60,
    suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("dev", deadline=None, max_examples=60)
# Derandomized everywhere unless a developer asks otherwise: tests must be repeatable.
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


def animface_path(name: str) -> Path:
    """Path of a shared AnimFace take, or skip (a user's fresh clone has no ../shared)."""
    path = SHARED_DATA / "animface" / name
    if not path.exists():
        pytest.skip(f"shared data not found: {path}")
    return path


@pytest.fixture
def shared_data() -> Path:
    if not SHARED_DATA.exists():
        pytest.skip(f"shared data not found: {SHARED_DATA}")
    return SHARED_DATA
