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


def _fill(lo, hi, step, scale, centre, aspect, k):
    """(fraction of the image height, of the slot width) panel k covers, and its centre's offset from its slot's."""
    image_width, image_height = (scale, scale / aspect) if aspect >= 1 else (scale * aspect, scale)
    slot = image_width / 3
    panel_centre = 0.5 * (lo[0] + hi[0]) + k * step
    slot_centre = centre[0] - image_width / 2 + (k + 0.5) * slot
    return (hi[2] - lo[2]) / image_height, (hi[0] - lo[0]) / slot, abs(panel_centre - slot_centre) / slot


@pytest.mark.parametrize(("size", "aspect", "pixels"), [
    ((0.18, 0.29), 3.0, 1920),       # the sample face in the default 1920 x 640: height binds
    ((0.30, 0.10), 3.0, 1920),       # a wide, flat panel: the slot width binds
    ((0.18, 0.29), 16 / 9, 1280),
    ((0.18, 0.29), 0.75, 600),
])
def test_each_panel_is_centred_in_its_third_and_fills_it(size, aspect, pixels):
    lo, hi = np.array([1.0, -0.1, 0.5]), np.array([1.0 + size[0], 0.1, 0.5 + size[1]])
    step, scale, centre = comparison.panel_frame(lo, hi, aspect, pixels_wide=pixels)
    fills = [_fill(lo, hi, step, scale, centre, aspect, k) for k in range(3)]
    for height_fill, width_fill, off_centre in fills:
        assert max(height_fill, width_fill) >= 0.70                  # whichever binds first
        assert height_fill * 1.12 <= 1.0 and width_fill <= 1.0       # title included, nothing cut
        assert off_centre < 1.0 / (pixels / 3)                      # centred to within a pixel
    assert abs(step * pixels / scale - round(step * pixels / scale)) < 1e-9 or aspect < 1
    assert centre[1] < lo[1]                                         # the camera is in front
    with pytest.raises(ValueError, match="no extent"):
        comparison.panel_frame(lo, lo, aspect)


def test_edit_mask_merges_the_propagation_record_on_matching_frames_only():
    frames = np.array([10, 11, 12, 13])
    edited = np.zeros((4, 2), dtype=bool)
    edited[0, 0] = True                                                # not propagated yet
    record_frames = np.array([9, 12, 13])                              # frame 9 is outside the projection
    record = np.array([[1, 1], [0, 1], [1, 0]], dtype=bool)
    valid = np.array([True, True, True, False])                        # frame 13 has no valid weights
    mask = comparison.merge_edit_mask(frames, edited, record_frames, record, valid)
    assert mask.tolist() == [[True, False], [False, False], [False, True], [False, False]]
    wrong_width = comparison.merge_edit_mask(frames, edited, record_frames, np.ones((3, 5), bool), valid)
    assert wrong_width.tolist() == edited.tolist()
    assert comparison.merge_edit_mask(frames, edited, None, None, valid).tolist() == edited.tolist()


def test_largest_motion_frame_is_the_furthest_from_the_mean():
    frames = np.array([100, 101, 102, 103])
    weights = np.array([[0.1, 0.0], [np.nan, np.nan], [0.0, -0.5], [0.3, 0.3]])
    assert comparison.largest_motion_frame(frames, weights) == 102
    with pytest.raises(ValueError, match="no frame"):
        comparison.largest_motion_frame(frames[:1], weights[1:2])
