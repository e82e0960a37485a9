"""A neutral pose as the model's rest: slider 0 shows a chosen frame exactly, instead of the take's mean.

:func:`recentred` moves the model's ``mean`` to the neutral pose. Every weight then shifts by the neutral
frame's weights and every residual by its residual, so each frame's pose (``mean + weights @ basis +
residual``) is unchanged, and the neutral frame's weights and residual are exactly zero. The model's statistics
(covariances, σ) are about changes and do not move; its naturalness stays measured from the training take's
mean (``mean_weights``).
"""

from dataclasses import dataclass

import numpy as np

__all__ = ["NeutralShift", "recentred"]


@dataclass
class NeutralShift:
    """What a new neutral pose changes: subtract ``weights`` (K,) from every frame's weights and ``residual``
    (Mm, 3) from every frame's residual."""

    weights: np.ndarray
    residual: np.ndarray


def recentred(model, pose) -> NeutralShift:
    """Make ``pose`` ((Mm, 3) or flat, the modelled markers in ``model_labels`` order) ``model``'s rest pose, in
    place; returns the shift to apply to the weights and residuals already computed with it."""
    pose = np.asarray(pose, dtype=np.float64).reshape(-1)
    if pose.shape != model.mean.shape:
        raise ValueError(f"a neutral pose needs {model.mean.size // 3} markers, got {pose.size / 3:g}")
    if not np.isfinite(pose).all():
        raise ValueError("the neutral pose has missing markers (a gap): choose a frame where every modelled "
                         "marker is present")
    offset = pose - model.mean
    weights = model.basis @ offset
    residual = (offset - weights @ model.basis).reshape(-1, 3)
    previous = model.mean_weights if model.mean_weights is not None else np.zeros(len(model.names))
    model.mean = pose.copy()
    model.mean_weights = previous - weights
    model._operator_cache = {}
    return NeutralShift(weights=weights, residual=residual)
