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


# The region map of the AnimFace takes, as ../shared/data/README.md gives it.
ANIMFACE_REGIONS = {
    "forehead": ["ForeHead_M", "ForeHead_L", "ForeHead_R"],
    "left_eyebrow": ["Leyebrow_M", "Leyebrow_Inside", "Leyebrow_Outside"],
    "right_eyebrow": ["Reyebrow_M", "Reyebrow_Inside", "Reyebrow_Outside"],
    "left_eye": ["Leye_Up", "Leye_Down", "Leye_Inside", "Leye_Outside"],
    "right_eye": ["Reye_Up", "Reye_Down", "Reye_Inside", "Reye_Outside"],
    "left_cheek": ["Lcheek_Up", "Lcheek_Down", "Lcheek_Outside"],
    "right_cheek": ["Rcheek_up", "Rcheek_Down", "Rcheek_Outside"],
    "upper_lip": ["Mouth_Up", "Mouth_UpL1", "Mouth_UpR1", "Mouth_Lend", "Mouth_Rend"],
    "lower_lip": ["Mouth_Down", "Mouth_DownL", "Mouth_DownR"],
    "jaw": ["Chin", "Chin_R1", "Chin_R2", "Chin_L1", "Chin_L2"],
}
ANIMFACE_REFERENCE = ["Eyebrow_Center", "NoseTop", "NoseHead", "NoseHead_L", "NoseHead_R"]


@pytest.fixture
def animface_regions():
    return {region: list(labels) for region, labels in ANIMFACE_REGIONS.items()}
