"""Edit detection: what counts as an edit, which regions' weights changed, and on which frames.

**The rule** is :func:`changed_values`: a value moved by more than :data:`EDIT_TOLERANCE` σ plus its float32
rounding (slider values are weight / σ, so this is 1e-6 σ of the weight), so float32 round trips of the
curves, and a key moved and moved back, are never edits. Every function here applies it (weights are divided
by the model's σ first), and ``core.propagate`` and ``core.live_edits`` use these: nothing else decides what
an edit is. ``tolerance`` is always in σ; 0 leaves only the float32 rounding.
"""

from dataclasses import dataclass

import numpy as np

# A value counts as edited when it moved by more than this many σ (plus float32 rounding of its value).
EDIT_TOLERANCE = 1e-6
# Relative rounding of a float32 slider value (2 ulp): part of the edit tolerance.
FLOAT32_ROUNDING = 2.0 ** -22


def changed_values(before, after, tolerance: float = EDIT_TOLERANCE) -> np.ndarray:
    """Bool array: slider values (weight / σ) that moved by more than ``tolerance`` σ plus their float32
    rounding. NaN on both sides (a gap frame) is no change; NaN on one side is."""
    before, after = np.asarray(before, np.float64), np.asarray(after, np.float64)
    if before.shape != after.shape:
        raise ValueError(f"values to compare have shapes {before.shape} and {after.shape}")
    if not tolerance >= 0:
        raise ValueError(f"edit tolerance must be >= 0 (in σ), got {tolerance!r}")
    with np.errstate(invalid="ignore"):
        allowed = tolerance + FLOAT32_ROUNDING * np.maximum(np.abs(before), np.abs(after))
        same = np.abs(after - before) <= allowed
    return ~(same | (np.isnan(before) & np.isnan(after)))


def changed_weights(model, before, after, tolerance: float = EDIT_TOLERANCE) -> np.ndarray:
    """(F, K) bool: weights of ``model`` that count as edited (:func:`changed_values` of their slider values)."""
    sigma = model.standard_deviations
    return changed_values(np.asarray(before, np.float64) / sigma, np.asarray(after, np.float64) / sigma, tolerance)


def flagged_regions(model, column_flags: np.ndarray) -> list[str]:
    """Regions of ``model`` (in its order) with a True in ``column_flags`` (K,) on one of their components."""
    column_flags = np.asarray(column_flags, bool)
    if column_flags.size == 0:
        return []
    flags = np.logical_or.reduceat(column_flags, model.region_starts)
    return [region for region, flag in zip(model.region_names, flags, strict=True) if flag]


def regions_that_differ(model, before, after, tolerance: float = EDIT_TOLERANCE) -> list[str]:
    """Regions of ``model`` (in its order) with an edited weight on some frame."""
    return flagged_regions(model, changed_weights(model, before, after, tolerance).any(axis=0))


def edited_frames(model, before, after, tolerance: float = EDIT_TOLERANCE) -> np.ndarray:
    """(F,) bool: frames on which some weight is edited."""
    return changed_weights(model, before, after, tolerance).any(axis=1)


@dataclass
class Edits:
    """What changed between two weight arrays."""

    regions: list                # regions with a change on some frame, in model order
    frames: np.ndarray           # (F,) bool: frames with a change

    @property
    def n_frames(self) -> int:
        return int(self.frames.sum())


def detect_edits(model, before, after, tolerance: float = EDIT_TOLERANCE) -> Edits:
    """The regions and frames where ``after`` is an edit of ``before``."""
    changed = changed_weights(model, before, after, tolerance)
    return Edits(regions=flagged_regions(model, changed.any(axis=0)), frames=changed.any(axis=1))
