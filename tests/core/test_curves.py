"""Bézier F-curve segments in numpy."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from core.curves import bezier_values, corrected_handles


def test_handles_on_the_chord_give_a_straight_line():
    frames = np.linspace(2.0, 8.0, 25)
    values = bezier_values(frames, 2.0, 1.0, 4.0, 2.0, 6.0, 3.0, 8.0, 4.0)
    assert np.allclose(values, 1.0 + (frames - 2.0) / 2.0, atol=1e-12)


def test_ends_and_flat_handles():
    assert np.allclose(bezier_values([0.0, 10.0], 0.0, 1.0, 3.0, 1.0, 7.0, 5.0, 10.0, 5.0), [1.0, 5.0])
    # Flat handles (ease in and out): the midpoint is halfway, the quarter point below the straight line.
    mid, quarter = bezier_values([5.0, 2.5], 0.0, 0.0, 3.0, 0.0, 7.0, 1.0, 10.0, 1.0)
    assert abs(mid - 0.5) < 1e-9 and quarter < 0.25


def test_overlong_handles_are_scaled_back_to_the_segment():
    x1, y1, x2, y2 = corrected_handles(0.0, 15.0, 3.0, -5.0, 4.0, 10.0, 0.0, 1.0)
    assert np.allclose((x1, y1), (10.0, 2.0))          # span 15 > 10: scaled by 2/3 toward its own key
    assert np.allclose((x2, y2), (0.0, 3.0))
    unchanged = corrected_handles(0.0, 8.0, 1.0, 2.0, 2.0, 10.0, 0.0, 3.0)     # 8 + 8 > 10 is fine: each fits
    assert np.allclose(unchanged, (8.0, 1.0, 2.0, 2.0))


def test_x_never_runs_backwards_with_corrected_handles():
    t = np.linspace(0, 1, 1001)
    rng = np.random.default_rng(0)
    for _ in range(200):
        x1, _, x2, _ = corrected_handles(0.0, rng.uniform(0, 30), 0.0, rng.uniform(-20, 10), 0.0, 10.0)
        x = 3 * (1 - t) ** 2 * t * x1 + 3 * (1 - t) * t ** 2 * x2 + t ** 3 * 10.0
        assert np.all(np.diff(x) >= -1e-12)


@given(seed=st.integers(0, 10_000))
def test_values_stay_within_the_control_polygon(seed):
    rng = np.random.default_rng(seed)
    x0, x3 = 0.0, rng.uniform(0.5, 20)
    x1, x2 = rng.uniform(x0, x3 * 1.5), rng.uniform(-0.5 * x3, x3)
    y = rng.normal(0, 1, 4)
    frames = np.linspace(x0, x3, 50)
    values = bezier_values(frames, x0, y[0], x1, y[1], x2, y[2], x3, y[3])
    assert np.isfinite(values).all()
    assert values.min() >= y.min() - 1e-9 and values.max() <= y.max() + 1e-9   # convex hull property


# ----------------------------------------------------------------------------------------------------------
# Piecewise evaluation and key matching

from core.curves import BEZIER, CONSTANT, LINEAR, evaluate_keys, gap_codes, values_on_frames  # noqa: E402


def test_piecewise_constant_linear_and_extrapolation():
    key_frames, key_values = [1.0, 3.0, 5.0], [0.0, 2.0, 4.0]
    codes = [CONSTANT, LINEAR, LINEAR]
    values, blender_only = evaluate_keys([0.0, 2.0, 3.0, 4.0, 9.0], key_frames, key_values, codes)
    assert np.allclose(values, [0.0, 0.0, 2.0, 3.0, 4.0]) and not blender_only.any()


def test_unsorted_keys_are_sorted_with_their_codes():
    values, _ = evaluate_keys([2.0, 4.0], [5.0, 1.0, 3.0], [4.0, 0.0, 2.0], [LINEAR, CONSTANT, LINEAR])
    assert np.allclose(values, [0.0, 3.0])


def test_bezier_segments_read_handles_only_when_needed():
    calls = []

    def handles():
        calls.append(1)
        return np.array([[2.0, 1.0], [4.0, 1.0]]), np.array([[0.0, 0.0], [2.0, 1.0]])

    values, _ = evaluate_keys([1.0, 2.0], [0.0, 3.0], [0.0, 1.0], [LINEAR, LINEAR], handles=handles)
    assert not calls and np.allclose(values, [1 / 3, 2 / 3])
    # Chord handles on a Bézier segment give the straight line too (bezier_values is tested above).
    right, left = np.array([[1.0, 1 / 3], [4.0, 1.0]]), np.array([[-1.0, -1 / 3], [2.0, 2 / 3]])
    values, _ = evaluate_keys([1.5], [0.0, 3.0], [0.0, 1.0], [BEZIER, LINEAR], handles=lambda: (right, left))
    assert np.allclose(values, [0.5])


def test_easing_segments_are_flagged_for_blender_except_on_keys():
    values, blender_only = evaluate_keys([0.0, 0.5, 1.0, 2.0], [0.0, 1.0], [0.0, 1.0], [5, LINEAR])
    assert blender_only.tolist() == [False, True, False, False]
    assert values[0] == 0.0 and values[2] == 1.0


def test_no_keys_give_nan():
    values, blender_only = evaluate_keys([1.0, 2.0], [], [], [])
    assert np.isnan(values).all() and not blender_only.any()


def test_values_on_frames_finds_the_nearest_key_within_tolerance():
    frames = np.array([1.0, 2.0, 3.0, 4.0])
    assert np.array_equal(values_on_frames([1.0, 2.0, 3.0, 4.0], [5, 6, 7, 8], frames), [5, 6, 7, 8])
    got = values_on_frames([1.0, 3.0001, 4.4], [5.0, 7.0, 8.0], frames, tolerance=0.25)
    assert got[0] == 5.0 and got[2] == 7.0 and np.isnan(got[[1, 3]]).all()     # a gap on 2; 4.4 too far
    shuffled = values_on_frames([1.0, 3.0], [5.0, 7.0], frames[::-1])
    assert shuffled[3] == 5.0 and shuffled[1] == 7.0 and np.isnan(shuffled[[0, 2]]).all()
    assert np.isnan(values_on_frames([], [], frames)).all()


def test_gap_codes_hold_the_last_key_before_a_gap():
    valid = np.array([True, True, False, False, True, True, False, True])
    codes = gap_codes(valid, LINEAR)
    assert codes.dtype == np.uint8 and codes.tolist() == [LINEAR, CONSTANT, LINEAR, CONSTANT, LINEAR]


def _bisection_only(monkeypatch):
    import core.curves
    monkeypatch.setattr(core.curves, "THIRDS_TOLERANCE", -1.0)       # no segment qualifies: the general path


@given(seed=st.integers(0, 10_000))
def test_handles_at_the_thirds_take_the_linear_time_and_agree_with_bisection(seed):
    """Catmull-Rom keys' segments (handles at the thirds in time, any values): the direct t = (f - x0) / h gives
    the bisection's values, and the mask sees them; handles off the thirds are not taken for it."""
    import pytest
    rng = np.random.default_rng(seed)
    x0 = rng.uniform(-100, 100_000)
    span = 3.0 * rng.integers(1, 40)
    x3 = x0 + span
    y0, y1, y2, y3 = rng.normal(0, 3, 4)
    x1, x2 = x0 + span / 3, x3 - span / 3
    frames = np.linspace(x0, x3, 97)
    fast = bezier_values(frames, x0, y0, x1, y1, x2, y2, x3, y3)
    with pytest.MonkeyPatch.context() as patch:
        _bisection_only(patch)
        slow = bezier_values(frames, x0, y0, x1, y1, x2, y2, x3, y3)
    np.testing.assert_allclose(fast, slow, rtol=0, atol=1e-9 * (1 + np.abs([y0, y1, y2, y3]).max()))
    from core.curves import thirds_handles
    assert thirds_handles(x0, x1, x2, x3)
    assert not thirds_handles(x0, x1 + 1e-6 * span, x2, x3) and not thirds_handles(x0, x1, x2 - 1e-6 * span, x3)


def test_mixed_segments_each_take_their_own_path(monkeypatch):
    """One call over thirds segments and general ones (handles elsewhere, overlong handles corrected first): the
    values are the general path's for every frame."""
    rng = np.random.default_rng(7)
    n = 400
    x0 = np.cumsum(rng.uniform(1, 9, n))
    x3 = x0 + 3.0 * rng.integers(1, 6, n)
    span = x3 - x0
    thirds = rng.random(n) < 0.5
    x1 = np.where(thirds, x0 + span / 3, x0 + rng.uniform(0, 2, n) * span)
    x2 = np.where(thirds, x3 - span / 3, x3 - rng.uniform(0, 2, n) * span)
    y = rng.normal(0, 1, (4, n))
    frames = x0 + rng.random(n) * span
    args = (frames, x0, y[0], x1, y[1], x2, y[2], x3, y[3])
    fast = bezier_values(*args)
    _bisection_only(monkeypatch)
    np.testing.assert_allclose(fast, bezier_values(*args), rtol=0, atol=1e-9)


def test_merged_keys_replace_old_keys_on_their_frames_and_come_out_sorted():
    from core.curves import merge_keys
    frames, values, codes = merge_keys([1.0, 2.0, 5.0], [10.0, 20.0, 50.0], np.array([1, 1, 1], np.uint8),
                                       [5.00001, 3.0], [-5.0, -3.0], np.array([0, 2], np.uint8))
    assert frames.tolist() == [1.0, 2.0, 3.0, 5.00001]          # 5.00001 replaced 5.0 (same frame to 1e-4)
    assert values.tolist() == [10.0, 20.0, -3.0, -5.0]
    assert codes.tolist() == [1, 1, 2, 0] and codes.dtype == np.uint8


def test_merging_into_no_keys_or_nothing_new():
    from core.curves import merge_keys
    frames, values, _ = merge_keys([], [], np.zeros(0, np.uint8), [2.0, 1.0], [2.0, 1.0], np.ones(2, np.uint8))
    assert frames.tolist() == [1.0, 2.0] and values.tolist() == [1.0, 2.0]
    frames, values, _ = merge_keys([1.0, 3.0], [1.0, 3.0], np.ones(2, np.uint8), [], [], np.zeros(0, np.uint8))
    assert frames.tolist() == [1.0, 3.0] and values.tolist() == [1.0, 3.0]
    frames, _, _ = merge_keys([1.0, 1.5], [0.0, 0.0], np.ones(2, np.uint8), [1.49999], [9.0], np.ones(1, np.uint8))
    assert frames.tolist() == [1.0, 1.49999]               # 1.49999 is 1.5 to 4 decimals: replaces it


def _shape(frames, values, codes=None, handles=None):
    frames, values = np.asarray(frames, float), np.asarray(values, float)
    codes = np.full(frames.size, 2, np.uint8) if codes is None else np.asarray(codes, np.uint8)
    handles = np.column_stack([frames + 1, values, frames - 1, values]) if handles is None else handles
    return np.column_stack([frames, values]), codes, handles


def test_rewritten_span_is_bounded_by_the_identical_keys_at_either_end():
    from core.curves import differing_keys, rewritten_span
    old = _shape([0, 10, 20, 30, 40, 50], [0, 1, 2, 3, 4, 5])
    assert rewritten_span(old, old) == (0.0, 0.0) and differing_keys(old, old)[0] == 6
    moved = _shape([0, 10, 20, 30, 40, 50], [0, 1, 2.5, 3, 4, 5])
    assert rewritten_span(old, moved) == (10.0, 30.0) and differing_keys(old, moved) == (2, 2)
    inserted = _shape([0, 10, 20, 25, 30, 40, 50], [0, 1, 2, 2.5, 3, 4, 5])
    assert rewritten_span(old, inserted) == (20.0, 30.0) and differing_keys(old, inserted) == (3, 3)
    removed = _shape([0, 10, 30, 40, 50], [0, 1, 3, 4, 5])
    assert rewritten_span(old, removed) == (10.0, 30.0) and differing_keys(old, removed) == (2, 1)
    held = _shape([0, 10, 20, 30, 40, 50], [0, 1, 2, 3, 4, 5], codes=[2, 2, 2, 2, 0, 2])   # a CONSTANT key
    assert rewritten_span(old, held) == (30.0, 50.0)
    first = _shape([0, 10, 20, 30, 40, 50], [9, 1, 2, 3, 4, 5])
    assert rewritten_span(old, first) == (-np.inf, 10.0)
    assert rewritten_span(None, old) == (-np.inf, np.inf)


@pytest.mark.parametrize("seed", range(3))
def test_the_time_solve_lands_on_the_frame_for_any_handles(seed):
    """x(t) = frame solved by Newton inside a bracket, bisection where it does not settle: the frame it lands on
    is the one asked, to 1e-9 frames, for handles anywhere (corrected as Blender corrects them)."""
    from core.curves import _cubic, _solve_time, corrected_handles
    rng = np.random.default_rng(seed)
    n = 2000
    x0 = rng.uniform(-100, 100, n)
    x3 = x0 + rng.uniform(0.5, 60, n)
    x1 = x0 + rng.uniform(-0.5, 1.5, n) * (x3 - x0)
    x2 = x3 - rng.uniform(-0.5, 1.5, n) * (x3 - x0)
    x1, _, x2, _ = corrected_handles(x0, x1, np.zeros(n), x2, np.zeros(n), x3, np.zeros(n), np.zeros(n))
    frames = x0 + rng.uniform(0, 1, n) * (x3 - x0)
    t = _solve_time(frames, x0, x1, x2, x3)
    assert ((t >= 0) & (t <= 1)).all()
    np.testing.assert_allclose(_cubic(x0, x1, x2, x3, t), frames, rtol=0, atol=1e-9)
