"""core.comparison: the three panels' weights and the camera framing."""

import numpy as np
import pytest

from core import comparison


def test_comparison_panels_take_only_the_animators_changes_into_the_edit_panel():
    rng = np.random.default_rng(5)
    original = rng.normal(size=(6, 4))
    current = original + rng.normal(size=(6, 4))                  # edit plus propagation
    edited = np.zeros((6, 4), dtype=bool)
    edited[2:4, 1] = True                                          # the animator changed weight 1 on frames 2-3
    panels = comparison.comparison_weights(original, current, edited)
    assert list(panels) == list(comparison.COMPARISON_PANELS)
    assert np.array_equal(panels["original"], original) and np.array_equal(panels["final"], current)
    assert np.array_equal(panels["edit"][edited], current[edited])
    assert np.array_equal(panels["edit"][~edited], original[~edited])
    with pytest.raises(ValueError, match="same shape"):
        comparison.comparison_weights(original, current[:3], edited)


def test_orthographic_frame_holds_everything_with_a_margin():
    corners = np.array([[0.0, 0.0, 0.0], [3.0, 0.2, 1.0]])
    for aspect in (3.0, 1.0, 0.5):
        centre, scale = comparison.orthographic_frame(corners, aspect, margin=0.1)
        width, height = (scale, scale / aspect) if aspect >= 1 else (scale * aspect, scale)
        assert abs(centre[0] - 1.5) < 1e-12 and centre[1] < 0                    # in front (-Y) of them
        assert width >= 3.0 and height >= 1.0 * 1.12 and min(width / 3.0, height / 1.12) < 1.25
    with pytest.raises(ValueError, match="no extent"):
        comparison.orthographic_frame(np.zeros((2, 3)), 3.0)
    _, snapped = comparison.orthographic_frame(corners, 3.0, step=1.1, pixels=1920)
    plain = comparison.orthographic_frame(corners, 3.0)[1]
    assert snapped >= plain and abs(1.1 * 1920 / snapped - round(1.1 * 1920 / snapped)) < 1e-9
