"""The side-by-side comparison (the paper's Figure 10): each panel's weights, the animator's edit mask, and the
camera framing of the three panels."""

from __future__ import annotations

import numpy as np

from .surface import check_points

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


def orthographic_frame(corners, aspect: float, margin: float = 0.08, label_room: float = 0.12, step: float = 0.0,
                       pixels: int = 0):
    """Camera for a front view (looking along +Y, Z up) of points ``corners`` (P, 3): (centre (3,), ortho scale)
    for an image of width/height ``aspect``, with ``margin`` of the frame free around them and ``label_room``
    (a fraction of their height) above them for the panel titles.

    With ``step`` (the panels' spacing) and ``pixels`` (the image's longer side), the scale grows just enough for
    ``step`` to span a whole number of pixels: identical panels then render pixel for pixel identical."""
    corners = check_points(corners, "corners")
    lo, hi = corners.min(axis=0), corners.max(axis=0)
    width, height = hi[0] - lo[0], (hi[2] - lo[2]) * (1.0 + label_room)
    if not (width > 0 or height > 0):
        raise ValueError("nothing to frame: the objects have no extent")
    # Blender's ortho scale spans the image's longer side.
    scale = (max(width, height * aspect) if aspect >= 1.0 else max(width / aspect, height)) * (1.0 + 2.0 * margin)
    if step > 0 and pixels > 0 and step * pixels / scale >= 1.0:
        scale = step * pixels / np.floor(step * pixels / scale)
    centre = np.array([0.5 * (lo[0] + hi[0]), lo[1] - max(width, height), lo[2] + 0.5 * height])
    return centre, float(scale)
