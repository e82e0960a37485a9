"""The side-by-side comparison (the paper's Figure 10): each panel's weights, the animator's edit mask, and the
camera framing of the three panels."""

from __future__ import annotations

import numpy as np

COMPARISON_PANELS = ("original", "edit", "final")
COMPARISON_LABELS = {"original": "Original capture", "edit": "Edit only", "final": "Edit + propagation"}


def comparison_weights(original, current, edited) -> dict[str, np.ndarray]:
    """Weights (F, K) of the three panels: the original capture, the animator's edit alone (the edited weights'
    changes only, every other weight as captured), and the final result (edit plus propagation).

    ``edited`` (F, K) bool marks the weights the animator changed (not those propagation moved)."""
    original, current = np.asarray(original, dtype=np.float64), np.asarray(current, dtype=np.float64)
    edited = np.asarray(edited, dtype=bool)
    if not original.shape == current.shape == edited.shape:
        raise ValueError(f"original {original.shape}, current {current.shape} and edited {edited.shape} weights "
                         f"must have the same shape")
    return {"original": original, "edit": np.where(edited, current, original), "final": current}


def panel_frame(lo, hi, aspect: float, n_panels: int = 3, margin: float = 0.08, label_room: float = 0.12,
                pixels_wide: int = 0) -> tuple[float, float, np.ndarray]:
    """Spacing and camera for ``n_panels`` identical panels side by side in a front view (looking along +Y, Z up),
    each centred in its own ``1/n_panels`` of an image of width/height ``aspect``.

    ``lo``, ``hi`` (3,): the extent of the first panel (its title goes above it, in ``label_room`` of its height);
    panel ``k`` is the first moved by ``k * step`` along X. Each panel fills its slot up to ``margin`` on every side
    in whichever of width and height binds first, so a face fills at least 70% of the image height or of its slot's
    width (1 / (1 + 2 margin) of the panel with its title). Returns (step, ortho scale, camera centre (3,)). With
    ``pixels_wide`` (the image width), the step spans a whole number of pixels: the panels render alike."""
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    width, height = float(hi[0] - lo[0]), float(hi[2] - lo[2]) * (1.0 + label_room)
    if not (width > 0 or height > 0) or not np.isfinite([width, height]).all():
        raise ValueError("nothing to frame: the panel has no extent")
    if not aspect > 0 or n_panels < 1:
        raise ValueError(f"aspect {aspect!r} and {n_panels} panels cannot be framed")
    slot_aspect = aspect / n_panels                                    # width / height of one panel's slot
    slot_width = max(width, height * slot_aspect) * (1.0 + 2.0 * margin)
    scale = slot_width * n_panels if aspect >= 1.0 else slot_width * n_panels / aspect
    step = slot_width
    if pixels_wide >= n_panels:
        step_pixels = pixels_wide // n_panels
        step = step_pixels * slot_width * n_panels / pixels_wide       # whole pixels; < 1 px off the slot centre
    centre = np.array([0.5 * (lo[0] + hi[0]) + 0.5 * (n_panels - 1) * step, lo[1] - max(width, height),
                       lo[2] + 0.5 * height])
    return float(step), float(scale), centre


def merge_edit_mask(frames, edited, stored_frames, stored_edited, valid) -> np.ndarray:
    """The animator's edit mask (F, K) on ``frames``: ``edited`` (the changes not propagated yet) or-ed with the
    record kept by propagation (``stored_edited`` on ``stored_frames``; frames not in ``frames`` are ignored, and a
    record of another width is ignored whole), and cleared on frames that are not ``valid``."""
    frames = np.asarray(frames)
    out = np.array(edited, dtype=bool)
    if stored_frames is not None and stored_edited is not None:
        stored_frames, stored_edited = np.asarray(stored_frames), np.asarray(stored_edited)
        if stored_edited.ndim == 2 and stored_edited.shape[1] == out.shape[1] and frames.size:
            rows = np.searchsorted(frames, stored_frames)
            found = (rows < frames.size) & (frames[np.minimum(rows, frames.size - 1)] == stored_frames)
            out[rows[found]] |= stored_edited[found].astype(bool)
    return out & np.asarray(valid, dtype=bool)[:, None]


def largest_motion_frame(frames, weights) -> int:
    """The frame (of ``frames`` (F,)) whose weights (F, K) move the markers furthest from the model's mean: the
    blendshapes are orthonormal, so that displacement's norm is the weights' norm. Frames with NaN weights are
    skipped; ValueError when none is left."""
    frames, weights = np.asarray(frames), np.asarray(weights, dtype=np.float64)
    if weights.ndim != 2 or weights.shape[0] != frames.shape[0]:
        raise ValueError(f"weights {weights.shape} must have one row per frame ({frames.shape[0]})")
    norm = np.linalg.norm(weights, axis=1)
    if not np.isfinite(norm).any():
        raise ValueError("no frame has valid weights")
    return int(frames[np.nanargmax(np.where(np.isfinite(norm), norm, np.nan))])
