"""Live edits in O(edited frames): tolerance, refused locked edits, falloff, and agreement with core propagate."""

import numpy as np
import pytest

from core.live_edits import changed_keys, changed_values, falloff_edit, falloff_weights, propagate_edits
from core.model import OrthoBlendshapeModel
from core.propagate import METHODS
from core.synth import demo_take


@pytest.fixture(scope="module")
def setup():
    take = demo_take(seconds=6.0, rate=60.0, seed=3)
    model = OrthoBlendshapeModel.fit(take.positions, take.labels, take.regions)
    values = model.weights_to_values(model.project(take.positions)).astype(np.float32).astype(np.float64)
    return model, values                       # the curves as keyed: float32 slider values


def _first(model, region):
    return model.region_components[region][0]


def test_float32_round_trips_and_sub_tolerance_residue_are_not_edits():
    rng = np.random.default_rng(0)
    values = rng.normal(0, 3, (500, 30))
    keyed = values.astype(np.float32).astype(np.float64)
    assert not changed_values(values, keyed).any()
    assert not changed_values(keyed, keyed + 0.9e-6).any()
    small = np.clip(keyed, -1, 1)                       # allowance there: 1e-6 + float32 rounding (< 0.25e-6)
    assert changed_values(small, small + 1.3e-6).all()
    gaps = keyed.copy()
    gaps[3] = np.nan
    assert not changed_values(gaps, gaps).any()                       # a gap stays a gap: no edit
    other = gaps.copy()
    other[3, 0] = 1.0
    assert changed_values(gaps, other)[3, 0] and changed_values(gaps, other).sum() == 1
    with pytest.raises(ValueError, match="tolerance"):
        changed_values(values, keyed, tolerance=-1)


@pytest.mark.parametrize("method", METHODS)
def test_only_the_edited_frames_are_propagated_as_core_propagate_does(setup, method):
    model, values = setup
    current = values.copy()
    edited = np.arange(100, 110)
    jaw = _first(model, "jaw")
    current[edited, jaw] += 1.0
    live = propagate_edits(model, values, current, locked=["forehead"], method=method)
    np.testing.assert_array_equal(live.rows, edited)                 # O(edited frames): only these rows
    assert live.n_edited_frames == 10 and live.edited_regions == ["jaw"] and not live.refused_regions
    sigma = model.standard_deviations
    expected = model.propagate(values[edited] * sigma, current[edited] * sigma, locked=["forehead"],
                               method=method) / sigma
    np.testing.assert_allclose(live.values, expected, atol=1e-6)      # float32 keys
    forehead = model.region_components["forehead"]
    assert not live.written[:, forehead].any()                       # never touch a locked region
    np.testing.assert_array_equal(live.values[:, forehead], values[edited][:, forehead])
    if method != "hierarchical":
        assert not live.written[:, jaw].any()                        # the animator's keys stay as made
        np.testing.assert_array_equal(live.values[:, jaw], current[edited, jaw])
    assert "lower_lip" in live.moved_regions
    np.testing.assert_array_equal(live.snapshot, live.values)
    # Applying it leaves nothing to do.
    after = current.copy()
    after[live.rows] = np.where(live.written, live.values, after[live.rows])
    snapshot = values.copy()
    snapshot[live.rows] = live.snapshot
    again = propagate_edits(model, snapshot, after, locked=["forehead"], method=method)
    assert again.rows.size == 0 and not again.edited_regions


def test_a_refused_locked_edit_is_left_as_made_and_does_not_block_other_regions(setup):
    model, values = setup
    current = values.copy()
    jaw, brow = _first(model, "jaw"), _first(model, "left_eyebrow")
    current[50:60, jaw] += 2.0                          # the jaw is locked: refused
    live = propagate_edits(model, values, current, locked=["jaw"])
    assert live.refused_regions == ["jaw"] and not live.edited_regions and not live.written.any()
    np.testing.assert_array_equal(live.snapshot[:, jaw], values[50:60, jaw])     # still visible as refused
    np.testing.assert_array_equal(live.values[:, jaw], current[50:60, jaw])      # left as made
    # Later, an edit of another region still propagates, on its own frames, and the jaw is never written.
    current[200:205, brow] += 1.0
    live = propagate_edits(model, values, current, locked=["jaw"])
    assert live.refused_regions == ["jaw"] and live.edited_regions == ["left_eyebrow"]
    assert live.n_edited_frames == 5 and live.moved_regions
    assert not live.written[:, model.region_components["jaw"]].any()
    jaw_rows = np.isin(live.rows, np.arange(50, 60))
    assert not live.written[jaw_rows].any()
    # Moving the locked keys back (float32 residue and all) clears the refusal.
    current[50:60, jaw] = (values[50:60, jaw] + 2.0).astype(np.float32) - np.float32(2.0)
    live = propagate_edits(model, values, current, locked=["jaw"])
    assert not live.refused_regions and live.edited_regions == ["left_eyebrow"]


def test_the_refusal_ends_on_unlock_by_propagating_the_edit(setup):
    model, values = setup
    current = values.copy()
    current[50:60, _first(model, "jaw")] += 2.0
    assert propagate_edits(model, values, current, locked=["jaw"]).refused_regions == ["jaw"]
    unlocked = propagate_edits(model, values, current)
    assert unlocked.edited_regions == ["jaw"] and unlocked.n_edited_frames == 10 and unlocked.moved_regions


def test_falloff_weights_ease_in_and_out():
    radius = 4
    weights = falloff_weights(np.arange(0, 7), radius)
    assert weights[0] == 1.0 and weights[5] == 0.0 and weights[6] == 0.0
    assert np.all(np.diff(weights) <= 0)
    # Smooth: zero slope at both ends (smoothstep), so the curve neither kinks where it leaves nor where it lands.
    eps = 1e-4
    assert abs(falloff_weights(eps, radius) - 1.0) < 1e-6 and falloff_weights(radius + 1 - eps, radius) < 1e-6


def test_falloff_blends_one_keyed_frame_into_its_neighbours(setup):
    model, values = setup
    frames = np.arange(1, len(values) + 1, dtype=float)
    current = values.copy()
    jaw = _first(model, "jaw")
    current[100, jaw] += 1.0
    blended = falloff_edit(values, current, frames, radius=5, columns=[jaw])
    change = blended[:, jaw] - values[:, jaw]
    assert change[100] == pytest.approx(1.0)                           # the keyed frame as made
    np.testing.assert_allclose(change[95:106], falloff_weights(np.arange(-5, 6), 5), atol=1e-12)
    assert not change[:95].any() and not change[106:].any()
    others = np.setdiff1d(np.arange(values.shape[1]), [jaw])
    np.testing.assert_array_equal(blended[:, others], current[:, others])
    np.testing.assert_array_equal(falloff_edit(values, current, frames, radius=0), current)


def test_falloff_between_two_near_edits_interpolates_without_overshoot(setup):
    model, values = setup
    frames = np.arange(1, len(values) + 1, dtype=float)
    current = values.copy()
    jaw = _first(model, "jaw")
    current[100, jaw] += 1.0
    current[104, jaw] += 1.0
    change = falloff_edit(values, current, frames, radius=6, columns=[jaw])[:, jaw] - values[:, jaw]
    assert np.all(change[100:105] <= 1.0 + 1e-12) and np.all(change[100:105] > 0.5)
    # Frames are frame numbers, not rows: a gap in the frames shortens the reach.
    sparse_frames = frames.copy()
    sparse_frames[101:] += 10
    change = falloff_edit(values, current, sparse_frames, radius=6, columns=[jaw])[:, jaw] - values[:, jaw]
    # Row 101 is now frame 112: 11 frames from the edit at 101 (out of reach), 3 from the one at 115.
    assert change[101] == pytest.approx(falloff_weights(3, 6)) and 0 < change[101] < 1


def test_falloff_rows_are_propagated_too(setup):
    model, values = setup
    frames = np.arange(1, len(values) + 1, dtype=float)
    current = values.copy()
    current[200, _first(model, "jaw")] += 1.0
    live = propagate_edits(model, values, current, falloff=3, frames=frames)
    np.testing.assert_array_equal(live.rows, np.arange(197, 204))
    assert live.n_edited_frames == 7
    jaw = _first(model, "jaw")
    assert live.written[:, jaw].sum() == 6                             # the 6 neighbours get the falloff
    lower_lip = model.region_components["lower_lip"]
    assert live.written[:, lower_lip].any(axis=1).sum() == 7
    with pytest.raises(ValueError, match="frame numbers"):
        propagate_edits(model, values, current, falloff=3)


def test_changed_keys_finds_value_edits_and_sends_structural_ones_to_the_full_path():
    co = np.column_stack([np.arange(1, 101, dtype=np.float32), np.linspace(0, 1, 100, dtype=np.float32)]).ravel()
    assert changed_keys(co, co.copy()).size == 0
    edited = co.copy()
    edited[2 * 7 + 1] += 0.5                      # key 7's value
    edited[2 * 40 + 1] -= 0.5
    np.testing.assert_array_equal(changed_keys(co, edited), [7, 40])
    moved = co.copy()
    moved[2 * 7] += 0.5                           # key 7 moved in time
    assert changed_keys(co, moved) is None
    assert changed_keys(co, co[:-2]) is None      # a key deleted


# ----------------------------------------------------------------------------------------------------------
# The decisions live mode makes (moved out of operators/live.py)

def test_a_slider_counts_as_dragged_only_away_from_both_curve_and_snapshot_and_locked_ones_are_refused(setup):
    from core.live_edits import dragged_sliders, locked_columns
    model, values = setup
    curve, snapshot = values[10].copy(), values[10].copy()
    low, high = np.full(30, -5.0), np.full(30, 5.0)
    shown = curve.copy()
    jaw, brow = _first(model, "jaw"), _first(model, "left_eyebrow")
    shown[jaw] += 0.5
    shown[brow] += 0.5
    columns, locked = dragged_sliders(shown, curve, snapshot, low, high, locked_columns(model, ["left_eyebrow"]))
    assert columns.tolist() == [jaw] and np.flatnonzero(locked).tolist() == [brow]
    # A value not yet re-evaluated after a curve edit: it still equals the snapshot, so no drag.
    edited_curve = curve.copy()
    edited_curve[jaw] += 0.5
    assert dragged_sliders(curve, edited_curve, snapshot, low, high)[0].size == 0
    # Blender clamps a value to its slider: a curve past the range shown at the limit is no drag either.
    past = curve.copy()
    past[jaw] = 7.0
    at_limit = curve.copy()
    at_limit[jaw] = 5.0
    assert dragged_sliders(at_limit, past, past, low, high)[0].size == 0


def test_pending_refusals_name_locked_regions_that_still_differ_or_were_dragged(setup):
    from core.live_edits import pending_refusals
    model, values = setup
    current = values.copy()
    current[40, _first(model, "jaw")] += 1.0
    current[41, _first(model, "forehead")] += 0.5e-6                 # below the tolerance: no edit
    assert pending_refusals(model, values, current, ["forehead", "jaw"]) == ["jaw"]
    assert pending_refusals(model, values, current, ["forehead"]) == []
    drag = np.zeros(30, bool)
    drag[_first(model, "forehead")] = True
    assert pending_refusals(model, values, current, ["jaw", "forehead"], drag) == ["forehead", "jaw"]


def test_a_drag_is_keyed_with_the_propagation_on_its_row(setup):
    from core.live_edits import with_drag
    model, values = setup
    current = values.copy()
    jaw = _first(model, "jaw")
    current[30, jaw] += 1.0
    live = propagate_edits(model, values, current)
    written, merged = with_drag(live, 30, np.array([_first(model, "left_eye")]), np.array([2.5]))
    row = int(np.flatnonzero(live.rows == 30)[0])
    assert written[row, _first(model, "left_eye")] and merged[row, _first(model, "left_eye")] == 2.5
    assert np.array_equal(np.delete(written, _first(model, "left_eye"), axis=1),
                          np.delete(live.written, _first(model, "left_eye"), axis=1))
    with pytest.raises(ValueError, match="not among the edit's rows"):
        with_drag(live, 31, np.array([jaw]), np.array([1.0]))


def test_the_naturalness_warning_names_the_worst_frame_pushed_past_the_threshold(setup):
    from core.live_edits import naturalness_warning
    model, values = setup
    frames = np.arange(values.shape[0], dtype=float) + 1
    assert model.naturalness_threshold is not None
    rows = np.array([5, 6, 7])
    after = values[rows].copy()
    assert naturalness_warning(model, values[rows], after, frames[rows]) is None          # nothing moved
    after[1] += 4.0                                                       # frame 7 pushed far out
    frame, distance = naturalness_warning(model, values[rows], after, frames[rows])
    assert frame == 7.0 and distance > model.naturalness_threshold
    # Already outside and brought back in: no warning.
    assert naturalness_warning(model, after, values[rows], frames[rows]) is None


def test_revert_edit_puts_only_the_region_back_to_the_snapshot(setup):
    from core.live_edits import revert_edit
    model, values = setup
    current = values.copy()
    jaw = model.region_components["jaw"]
    current[50:53, jaw[0]] += 1.0
    current[60, _first(model, "left_eye")] += 1.0
    revert = revert_edit(model, values, current, "jaw")
    assert revert.rows.tolist() == [50, 51, 52]
    assert np.array_equal(np.flatnonzero(revert.written.any(axis=0)), [jaw[0]])
    np.testing.assert_array_equal(revert.values[:, jaw], values[50:53][:, jaw])
    assert revert_edit(model, values, values, "jaw") is None
