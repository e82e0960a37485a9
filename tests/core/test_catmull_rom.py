"""Catmull-Rom control curves: evaluation, Blender Bézier keys, local control, and the fit in marker mm."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import core
from core import catmull_rom as cr
from core.curves import bezier_values, corrected_handles
from core.model import OrthoBlendshapeModel


def _random_keys(seed, n=12, channels=None):
    rng = np.random.default_rng(seed)
    frames = np.cumsum(rng.integers(1, 40, n)).astype(float)
    shape = (n,) if channels is None else (n, channels)
    return frames, rng.normal(0, 2, shape)


def _barry_goldman(points, knots, t):
    """Barry–Goldman pyramid for one segment: points (4, D) at knots (4,), evaluated at parameters t."""
    t = np.asarray(t)[:, None]
    p, k = points, knots

    def lerp(a, b, ka, kb):
        return (kb - t) / (kb - ka) * a + (t - ka) / (kb - ka) * b

    a1, a2, a3 = lerp(p[0], p[1], k[0], k[1]), lerp(p[1], p[2], k[1], k[2]), lerp(p[2], p[3], k[2], k[3])
    b1, b2 = lerp(a1, a2, k[0], k[2]), lerp(a2, a3, k[1], k[3])
    return lerp(b1, b2, k[1], k[2])


# ------------------------------------------------------------------------------------------------ the spline

@pytest.mark.parametrize("parameterisation", list(cr.PARAMETERISATIONS))
def test_passes_through_its_keys_and_holds_outside(parameterisation):
    x, y = _random_keys(0)
    assert np.allclose(cr.evaluate(x, y, x, parameterisation), y, atol=1e-12)
    outside = cr.evaluate(x, y, [x[0] - 5, x[-1] + 5], parameterisation)
    assert np.allclose(outside, [y[0], y[-1]])


@pytest.mark.parametrize("parameterisation", list(cr.PARAMETERISATIONS))
def test_reproduces_a_straight_line_at_any_spacing(parameterisation):
    x, _ = _random_keys(1)
    frames = np.linspace(x[0], x[-1], 500)
    assert np.allclose(cr.evaluate(x, 0.3 * x - 2, frames, parameterisation), 0.3 * frames - 2, atol=1e-10)


def test_tangent_formulas_of_the_three_parameterisations():
    x = np.array([0.0, 2.0, 10.0])
    y = np.array([0.0, 1.0, 5.0])           # secants 0.5 and 0.5: use unequal ones
    y = np.array([0.0, 1.0, 9.0])           # secants 0.5 and 1.0
    assert np.isclose(cr.slopes(x, y, "uniform")[1], (9.0 - 0.0) / (10.0 - 0.0))          # across the neighbours
    assert np.isclose(cr.slopes(x, y, "centripetal")[1], 0.75)                            # mean of the secants
    assert np.isclose(cr.slopes(x, y, "chordal")[1], (8 * 0.5 + 2 * 1.0) / 10)             # the parabola's slope
    assert np.allclose(cr.slopes(x, y, "uniform")[[0, 2]], [0.5, 1.0])                    # ends: their secant


@pytest.mark.parametrize("parameterisation", list(cr.PARAMETERISATIONS))
def test_tangents_are_barry_goldman_with_knots_spaced_by_time_to_the_alpha(parameterisation):
    """The slope at a key is the direction of the Barry–Goldman Catmull-Rom through the 2-D points (frame,
    value) with knot intervals h^alpha: dy/dx at the knot."""
    x, y = _random_keys(2, n=4)
    alpha = cr.PARAMETERISATIONS[parameterisation]
    knots = np.concatenate([[0.0], np.cumsum(np.diff(x) ** alpha)])
    points = np.column_stack([x, y])
    eps = 1e-6
    # Segment 1..2 starts at knot 1, where the curve's derivative is the key's tangent direction.
    a, b = _barry_goldman(points, knots, [knots[1], knots[1] + eps])
    assert np.isclose((b[1] - a[1]) / (b[0] - a[0]), cr.slopes(x, y, parameterisation)[1], rtol=1e-4)


def test_chordal_reproduces_a_parabola_between_interior_keys():
    x = np.array([0.0, 3.0, 4.0, 11.0, 13.0, 20.0])
    frames = np.linspace(x[1], x[-2], 300)
    got = cr.evaluate(x, 0.1 * x ** 2 - x, frames, "chordal")
    assert np.allclose(got, 0.1 * frames ** 2 - frames, atol=1e-10)


@given(seed=st.integers(0, 10_000), parameterisation=st.sampled_from(list(cr.PARAMETERISATIONS)))
def test_the_spline_is_linear_in_its_key_values(seed, parameterisation):
    x, y = _random_keys(seed)
    frames = np.linspace(x[0] - 3, x[-1] + 3, 777)
    cols, coef = cr.frame_coefficients(x, frames, parameterisation)
    assert np.allclose((coef * y[cols]).sum(axis=1), cr.evaluate(x, y, frames, parameterisation), atol=1e-10)


def test_several_curves_evaluate_at_once_and_a_single_key_is_constant():
    x, y = _random_keys(3, channels=3)
    frames = np.arange(x[0], x[-1])
    together = cr.evaluate(x, y, frames)
    assert together.shape == (frames.size, 3)
    assert np.allclose(together[:, 2], cr.evaluate(x, y[:, 2], frames))
    assert np.allclose(cr.evaluate([5.0], [2.0], [0.0, 5.0, 9.0]), 2.0)


@pytest.mark.parametrize("bad, message", [
    (([0.0, 0.0, 1.0], [1.0, 2.0, 3.0]), "strictly increasing"),
    (([0.0, 1.0], [1.0, 2.0, 3.0]), "2 key frames"),
    (([0.0, np.nan], [1.0, 2.0]), "finite"),
    (([], []), "non-empty"),
])
def test_bad_keys_are_refused_by_name(bad, message):
    with pytest.raises(ValueError, match=message):
        cr.evaluate(*bad, [0.0])
    with pytest.raises(ValueError, match="parameterisation 'bogus'"):
        cr.slopes([0.0, 1.0, 2.0], [0.0, 1.0, 0.0], "bogus")


# ---------------------------------------------------------------------------------------- Blender's Bézier keys

@given(seed=st.integers(0, 10_000), parameterisation=st.sampled_from(list(cr.PARAMETERISATIONS)))
def test_bezier_keys_evaluate_as_the_spline(seed, parameterisation):
    x, y = _random_keys(seed)
    left, right = cr.bezier_handles(x, y, parameterisation)
    frames = np.linspace(x[0], x[-1], 997)
    k = np.clip(np.searchsorted(x, frames, side="right") - 1, 0, x.size - 2)
    blender = bezier_values(frames, x[k], y[k], right[k, 0], right[k, 1], left[k + 1, 0], left[k + 1, 1],
                            x[k + 1], y[k + 1])
    assert np.abs(blender - cr.evaluate(x, y, frames, parameterisation)).max() < 1e-9


@given(seed=st.integers(0, 10_000))
def test_handles_need_no_time_correction_and_are_collinear(seed):
    x, y = _random_keys(seed)
    left, right = cr.bezier_handles(x, y)
    # A third of the segment in time: Blender's correction (a handle longer than its segment) never applies.
    corrected = corrected_handles(x[:-1], right[:-1, 0], right[:-1, 1], left[1:, 0], left[1:, 1], x[1:],
                                  y[:-1], y[1:])
    assert np.allclose(np.column_stack(corrected), np.column_stack([right[:-1], left[1:]]), atol=1e-12)
    # Left handle, key and right handle on one line (the key's tangent): C1 in time; ALIGNED would keep them.
    to_left, to_right = left - np.column_stack([x, y]), right - np.column_stack([x, y])
    cross = to_left[:, 0] * to_right[:, 1] - to_left[:, 1] * to_right[:, 0]
    assert np.allclose(cross, 0.0, atol=1e-9)
    assert np.all(to_left[:, 0] < 0) and np.all(to_right[:, 0] > 0)


@given(seed=st.integers(0, 10_000), index=st.integers(0, 11), dv=st.floats(-3, 3), dx=st.floats(-0.45, 0.45))
def test_moving_one_key_changes_only_its_neighbours_handles_and_two_keys_either_side(seed, index, dv, dx):
    x, y = _random_keys(seed)
    moved_x, moved_y = x.copy(), y.copy()
    moved_y[index] += dv
    gap = np.diff(x).min()
    moved_x[index] += dx * gap                                       # stays between its neighbours
    update = cr.moved_key_update(moved_x, moved_y, index, old_frame=x[index])
    old_left, old_right = cr.bezier_handles(x, y)
    new_left, new_right = cr.bezier_handles(moved_x, moved_y)
    assert np.allclose(update.handle_left, new_left[update.indices], atol=1e-12)
    assert np.allclose(update.handle_right, new_right[update.indices], atol=1e-12)
    others = np.setdiff1d(np.arange(x.size), update.indices)
    assert set(update.indices) <= {index - 1, index, index + 1}
    assert np.array_equal(new_left[others], old_left[others]) and np.array_equal(new_right[others], old_right[others])
    frames = np.arange(x[0] - 2, x[-1] + 3, 0.5)
    outside = (frames < update.start) | (frames > update.end)
    before, after = cr.evaluate(x, y, frames), cr.evaluate(moved_x, moved_y, frames)
    assert np.array_equal(before[outside], after[outside])
    if 0 < index < x.size - 1:                                         # end keys also move the extrapolation
        assert update.start == x[index - 2 if index >= 2 else 0] and update.end == x[min(index + 2, x.size - 1)]


def test_handles_to_fix_finds_the_moved_key_and_its_neighbours():
    x, y = _random_keys(5)
    left, right = cr.bezier_handles(x, y)

    def drag(dx, dv):
        """Key 6 moved by (dx, dv): Blender drags a FREE key's handles along with it."""
        x2, y2, left2, right2 = x.copy(), y.copy(), left.copy(), right.copy()
        for array in (left2, right2):
            array[6] += (dx, dv)
        x2[6] += dx
        y2[6] += dv
        return cr.handles_to_fix(x2, y2, left2, right2, "uniform"), (x2, y2)

    (stale, fixed_left, fixed_right), (x2, y2) = drag(0.4, 1.0)
    assert stale.tolist() == [5, 6, 7]
    assert np.allclose(fixed_left, cr.bezier_handles(x2, y2)[0]) and np.allclose(fixed_right,
                                                                                 cr.bezier_handles(x2, y2)[1])
    # In value only, the uniform tangent of key 6 (across its neighbours) does not change: its dragged handles
    # are already right.
    assert drag(0.0, 1.0)[0][0].tolist() == [5, 7]
    assert cr.handles_to_fix(x, y, left, right)[0].size == 0
    # Late in a long take float32 rounds handle frames to 1/128: stored, correct handles are not stale.
    late = x + 99_000.0
    stored = [h.astype(np.float32).astype(float) for h in cr.bezier_handles(late, y)]
    assert cr.handles_to_fix(late, y, *stored)[0].size == 0


# --------------------------------------------------------------------------------------- tolerance in marker mm

@pytest.fixture(scope="module")
def demo():
    take = core.synth.demo_take(seconds=12.0, rate=60.0, seed=4)
    reference = [take.labels.index(label) for label in take.reference_labels]
    stable = core.stabilize.remove_rigid_motion(take.positions, reference).positions
    model = OrthoBlendshapeModel.fit(stable, take.labels, take.regions)
    return model, model.weights_to_values(model.project(stable, take.labels))


def _metric(model, region):
    comps, cols = model.region_components[region], model.region_columns[region]
    return comps, cr.marker_metric(model.basis[np.ix_(comps, cols)], model.standard_deviations[comps])


def _marker_displacement_mm(model, values, fitted):
    """Largest marker displacement (mm) between two (F, K) slider arrays, through the model itself."""
    moved = model.reconstruct(model.values_to_weights(fitted)) - model.reconstruct(model.values_to_weights(values))
    return np.linalg.norm(moved, axis=-1).max() * 1e3


def test_marker_error_is_the_largest_marker_displacement_in_mm(demo):
    model, values = demo
    rng = np.random.default_rng(0)
    for region in model.region_names:
        comps, metric = _metric(model, region)
        delta = rng.normal(0, 0.3, (50, comps.size))
        changed = values[:50].copy()
        changed[:, comps] += delta
        moved = model.reconstruct(model.values_to_weights(changed)) - model.reconstruct(model.values_to_weights(
            values[:50]))
        assert np.allclose(cr.marker_error(delta, metric), np.linalg.norm(moved, axis=-1).max(axis=1) * 1e3)


def _fitted_values(model, values, fits, parameterisation=cr.DEFAULT_PARAMETERISATION):
    frames = np.arange(values.shape[0], dtype=float)
    fitted = values.copy()
    for region, fit in fits.items():
        for c, curve in zip(model.region_components[region], fit.curves, strict=True):
            # As Blender stores and evaluates them: float32 key values.
            fitted[:, c] = cr.evaluate(curve.key_frames, curve.key_values.astype(np.float32), frames,
                                       parameterisation)
    return fitted


@pytest.mark.parametrize("options", [{}, {"refine": False}, {"joint_keys": True}, {"parameterisation": "chordal"}])
@pytest.mark.parametrize("tolerance", [0.25, 1.0])
def test_fit_holds_the_tolerance_at_the_markers(demo, options, tolerance):
    model, values = demo
    frames = np.arange(values.shape[0], dtype=float)
    fits = {region: cr.fit_region(frames, values[:, comps], metric, tolerance, **options)
            for region, (comps, metric) in ((r, _metric(model, r)) for r in model.region_names)}
    fitted = _fitted_values(model, values, fits, options.get("parameterisation", cr.DEFAULT_PARAMETERISATION))
    assert _marker_displacement_mm(model, values, fitted) <= tolerance * (1 + 1e-9)
    keys = sum(fit.n_keys for fit in fits.values())
    assert keys < values.size / 2                               # and it does reduce
    for fit in fits.values():
        for curve in fit.curves:
            # First key on the first frame; the last on the last frame, or on the next 3-frame grid frame after.
            assert curve.key_frames[0] == frames[0] and 0 <= curve.key_frames[-1] - frames[-1] < 3
            steps = np.diff(curve.key_frames) / 3
            if tolerance >= 0.5 and not options.get("joint_keys"):      # far above the 0.1 mm sensor noise
                assert np.mean(steps == np.round(steps)) > 0.9         # keys (nearly all) on the 3-frame grid


def test_fit_beats_the_naive_greedy_and_the_naive_greedy_holds_too(demo):
    model, values = demo
    frames = np.arange(values.shape[0], dtype=float)
    ours = naive = 0
    naive_fits = {}
    for region in model.region_names:
        comps, metric = _metric(model, region)
        ours += cr.fit_region(frames, values[:, comps], metric, 0.5).n_keys
        naive_fits[region] = cr.fit_naive_greedy(frames, values[:, comps], metric, 0.5)
        naive += naive_fits[region].n_keys
    assert _marker_displacement_mm(model, values, _fitted_values(model, values, naive_fits)) <= 0.5
    assert ours < 0.8 * naive


def test_fit_on_the_shared_takes_holds_half_a_millimetre_with_eight_times_fewer_keys(animface_regions):
    from testdata import ANIMFACE_TAKES, animface_path
    takes = [core.mocap.read(animface_path(name)) for name in ANIMFACE_TAKES]
    model = OrthoBlendshapeModel.fit(np.concatenate([t.positions for t in takes]), takes[0].labels,
                                     animface_regions)
    for take in takes:
        values = model.weights_to_values(model.project(take.positions, take.labels))
        frames = np.arange(values.shape[0], dtype=float)
        # As Fit Curves fits: the markers within 0.5 mm and the naturalness bound.
        fits = {r: cr.fit_region(frames, values[:, comps], metric, 0.5)
                for r, (comps, metric) in ((r, cr.region_fit_metric(model, r, 0.5)) for r in model.region_names)}
        fitted = _fitted_values(model, values, fits)
        assert _marker_displacement_mm(model, values, fitted) <= 0.5
        assert sum(fit.n_keys for fit in fits.values()) * 8 <= values.size
        _assert_no_more_frames_unnatural(model, values, fitted)


def _assert_no_more_frames_unnatural(model, values, fitted):
    """No more fitted frames than dense ones over the naturalness threshold, and no frame's distance up by more
    than the bound allows (at most NATURALNESS_DISTANCE per region, by the triangle inequality)."""
    dense = model.naturalness(model.values_to_weights(values))
    now = model.naturalness(model.values_to_weights(fitted))
    threshold = model.naturalness_threshold
    assert (now > threshold).sum() <= (dense > threshold).sum()
    assert (now - dense).max() <= cr.NATURALNESS_DISTANCE * len(model.region_names)


def test_naturalness_metric_bounds_the_change_of_the_mahalanobis_distance():
    rng = np.random.default_rng(5)
    for n_curves in (1, 3, 5):
        rows = rng.normal(0, 3, (n_curves, 8))
        metric = cr.naturalness_metric(rows, 0.5, 2.0)
        assert metric.shape == (n_curves, -(-n_curves // 3), 3)
        delta = rng.normal(0, 1, (200, n_curves))
        distance = np.linalg.norm(delta @ rows, axis=1)
        bound = cr.marker_error(delta, metric) * 2.0 / 0.5             # error within 0.5 mm <=> distance <= 2
        if n_curves <= 3:
            np.testing.assert_allclose(bound, distance, rtol=1e-9)       # one pseudo-marker: the norm exactly
        else:
            assert (bound >= distance * (1 - 1e-9)).all() and (bound <= distance * np.sqrt(2) * (1 + 1e-9)).all()
    with pytest.raises(ValueError, match="positive"):
        cr.naturalness_metric(np.ones((2, 2)), 0.5, 0.0)


@pytest.fixture(scope="module")
def demo_face():
    """The demo's face (bench/demo.py: 20 s at 120 Hz, auto regions): its upper lip follows its jaw at 0.9999,
    so a fit in mm alone put 467 of its 2,400 frames over the naturalness threshold."""
    take = core.synth.demo_take(seconds=20.0, rate=120.0)
    reference = [take.labels.index(label) for label in take.reference_labels]
    stable = core.stabilize.remove_rigid_motion(take.positions, reference).positions
    regions = core.regions.auto_assign(take.labels, np.nanmean(stable, axis=0)).region_map()
    model = OrthoBlendshapeModel.fit(stable, take.labels, regions)
    return model, model.weights_to_values(model.project(stable, take.labels))


def test_fit_keeps_the_demo_face_natural_and_mm_alone_does_not(demo_face):
    model, values = demo_face
    frames = np.arange(values.shape[0], dtype=float)
    fitted = {}
    for bound in (None, cr.NATURALNESS_DISTANCE):
        fits = {r: cr.fit_region(frames, values[:, comps], metric, 0.5) for r, (comps, metric) in
                ((r, cr.region_fit_metric(model, r, 0.5, bound)) for r in model.region_names)}
        fitted[bound] = _fitted_values(model, values, fits)
        assert _marker_displacement_mm(model, values, fitted[bound]) <= 0.5
    _assert_no_more_frames_unnatural(model, values, fitted[cr.NATURALNESS_DISTANCE])
    threshold = model.naturalness_threshold
    unbounded = model.naturalness(model.values_to_weights(fitted[None]))
    assert (unbounded > threshold).sum() > 10 * max((model.naturalness(model.values_to_weights(values))
                                                     > threshold).sum(), 1)   # what the bound is for


def test_degenerate_curves():
    metric = np.ones((2, 1, 3))
    flat = np.ones((50, 2))
    fit = cr.fit_region(np.arange(50.0), flat, metric, 0.1)
    assert [c.key_frames.tolist() for c in fit.curves] == [[0.0, 51.0], [0.0, 51.0]]       # 51: on the grid
    assert cr.fit_region(np.arange(49.0), flat[:49], metric, 0.1, key_step=None).curves[0].key_frames.tolist() == \
        [0.0, 48.0]
    single = cr.fit_region([3.0], [[1.0, 2.0]], metric, 0.1)
    assert single.n_keys == 2 and single.curves[1].key_values.tolist() == [2.0]


@pytest.mark.parametrize("args, message", [
    ((np.arange(5.0), np.zeros((4, 2)), np.ones((2, 1, 3)), 0.5), r"values must be \(F, C\)"),
    ((np.arange(5.0), np.zeros((5, 2)), np.ones((3, 1, 3)), 0.5), r"metric must be \(C, M, 3\)"),
    ((np.arange(5.0), np.zeros((5, 2)), np.ones((2, 1, 3)), 0.0), "tolerance must be a positive"),
    ((np.arange(5.0)[::-1], np.zeros((5, 2)), np.ones((2, 1, 3)), 0.5), "strictly increasing"),
    ((np.arange(5.0), np.full((5, 2), np.nan), np.ones((2, 1, 3)), 0.5), "values must be finite"),
])
def test_bad_fit_input_is_refused_by_name(args, message):
    with pytest.raises(ValueError, match=message):
        cr.fit_region(*args)


def test_refit_span_keeps_the_keys_outside_and_holds_the_tolerance(demo):
    model, values = demo
    frames = np.arange(values.shape[0], dtype=float)
    comps, metric = _metric(model, "jaw")
    fit = cr.fit_region(frames, values[:, comps], metric, 0.5)
    current = np.column_stack([cr.evaluate(c.key_frames, c.key_values, frames) for c in fit.curves])
    target = current.copy()
    span = (frames >= 200) & (frames <= 260)
    target[span] += 0.8 * np.sin(np.linspace(0, np.pi, span.sum()))[:, None]
    refit = cr.refit_span(frames, target, fit.curves, 200.0, 260.0, metric, 0.5)
    again = np.column_stack([cr.evaluate(c.key_frames, c.key_values, frames) for c in refit.curves])
    assert cr.marker_error(again - target, metric).max() <= 0.5 and refit.max_error <= 0.5
    for old, new in zip(fit.curves, refit.curves, strict=True):
        outside = (old.key_frames < 200) | (old.key_frames > 260)
        kept = np.isin(new.key_frames, old.key_frames[outside])
        assert np.array_equal(new.key_frames[kept], old.key_frames[outside])
        assert np.array_equal(new.key_values[kept], old.key_values[outside])
        # Far from the span (beyond two keys either side) the curve is exactly what it was.
        first, last = np.searchsorted(old.key_frames, [200.0, 260.0])
        n = old.key_frames.size
        far = (frames < old.key_frames[max(first - 3, 0)]) | (frames > old.key_frames[min(last + 2, n - 1)])
        assert np.array_equal(cr.evaluate(new.key_frames, new.key_values, frames)[far],
                              cr.evaluate(old.key_frames, old.key_values, frames)[far])


def test_baseline_after_rewrite_is_no_edit_and_keeps_a_pending_one():
    baseline = np.array([1.0, 2.0, 3.0])
    before = np.array([1.0, 2.5, 3.0])                  # frame 1 edited by the animator, not yet propagated
    after = np.array([1.01, 2.49, 2.98])                # our rewrite (a fit) moved everything a little
    new = cr.baseline_after_rewrite(baseline, before, after)
    assert new[0] == after[0] and new[2] == after[2]    # unedited: no difference left to find
    assert np.isclose(after[1] - new[1], before[1] - baseline[1])    # the pending edit stays pending


def test_refit_span_keeps_the_key_past_the_last_sample():
    """A take whose last sample is off the key grid ends on a key past it (fit_region pads it; least squares may
    leave it far from the last sample's value): a refit elsewhere keeps that key and its value, and compares it
    with nothing (no sample is read there)."""
    frames = np.arange(101, dtype=float)                             # frame 100 is off the 3-frame grid
    metric = np.full((1, 1, 3), 1.0 / np.sqrt(3.0))                 # 1 mm per unit value
    curve = cr.ControlCurve(np.array([0.0, 30.0, 60.0, 99.0, 102.0]), np.array([0.0, 1.0, -1.0, 0.5, 3.0]))
    current = cr.evaluate(curve.key_frames, curve.key_values, frames)[:, None]
    assert abs(curve.key_values[-1] - current[-1, 0]) > 1.0          # far over the tolerance from the last sample
    target = current.copy()
    target[20:40] += 0.3
    refit = cr.refit_span(frames, target, [curve], 20.0, 39.0, metric, 0.5)
    new = refit.curves[0]
    assert new.key_frames[-1] == 102.0 and new.key_values[-1] == 3.0
    kept = new.key_frames > 39
    assert np.array_equal(new.key_frames[kept], curve.key_frames[curve.key_frames > 39])
    assert np.array_equal(new.key_values[kept], curve.key_values[curve.key_frames > 39])
    assert cr.marker_error(cr.evaluate(new.key_frames, new.key_values, frames)[:, None] - target, metric).max() <= 0.5


@pytest.mark.parametrize("scale", [1e7, 1e30])
def test_fit_of_values_float32_cannot_hold_terminates_and_reports_it(demo, scale):
    """An edit of 1e7 or 1e30 σ (as a hostile edit file once gave): float32 rounding alone is far over 0.5 mm, so
    no fit meets the tolerance. The fit must still end (it did loop forever), with every frame over the
    tolerance keyed on its sample, and say the tolerance was not met."""
    model, values = demo
    frames = np.arange(240, dtype=float)
    comps, metric = _metric(model, "jaw")
    target = values[:240, comps].copy()
    target[60:180, 0] += scale * np.sin(np.linspace(0, np.pi, 120))
    for fit in (cr.fit_region(frames, target, metric, 0.5),
                cr.refit_span(frames, target, cr.fit_region(frames, values[:240, comps], metric, 0.5).curves,
                              60.0, 180.0, metric, 0.5)):
        assert fit.max_error > 0.5 and not fit.within_tolerance
        stored = np.column_stack([cr.evaluate(c.key_frames, c.key_values.astype(np.float32), frames)
                                  for c in fit.curves])
        # Every sample of the edited curve is keyed where float32 limits it: the curve is the samples as stored.
        keyed = np.isin(frames[60:180], fit.curves[0].key_frames)
        assert keyed.mean() > 0.9
        np.testing.assert_allclose(stored[60:180, 0][keyed], target[60:180, 0][keyed], rtol=1e-6, atol=scale * 1e-6)


@given(seed=st.integers(0, 10_000), exponent=st.integers(0, 30))
def test_fit_always_ends_and_meets_the_tolerance_or_says_why_not(seed, exponent):
    rng = np.random.default_rng(seed)
    values = np.cumsum(rng.normal(0, 1, (90, 2)), axis=0) * 10.0 ** exponent
    metric = rng.normal(0, 1, (2, 3, 3))
    fit = cr.fit_region(np.arange(90.0), values, metric, 0.5)
    fitted = np.column_stack([cr.evaluate(c.key_frames, c.key_values.astype(np.float32), np.arange(90.0))
                              for c in fit.curves])
    error = cr.marker_error(fitted - values, metric).max()
    assert np.isclose(error, fit.max_error, rtol=1e-6, atol=1e-9) or error <= fit.max_error + 1e-9
    # Not met only where float32 rounding of the values alone (|v| x 2^-24 x reach) is of the tolerance's size.
    if not fit.within_tolerance:
        rounding = np.abs(values).max() * 2.0 ** -24 * np.linalg.norm(metric, axis=2).max()
        assert rounding > 0.5 / 100


@pytest.mark.parametrize("span", [(200.0, 260.0), (400.0, 403.0), (0.0, 40.0), (680.0, 719.0), (300.0, 600.0)])
def test_refit_span_on_its_window_gives_the_whole_take_refit(demo, span):
    """The local refit (a window of kept keys either side, widened while keys reach its edge) inserts exactly the
    keys the whole-take refit does; keys outside the span stay bit-identical; the curves are within the tolerance
    of the target everywhere and C1 at the joins."""
    model, values = demo
    frames = np.arange(values.shape[0], dtype=float)
    start, end = span
    for region in ("jaw", "lower_lip", "forehead"):
        comps, metric = _metric(model, region)
        fit = cr.fit_region(frames, values[:, comps], metric, 0.5)
        curves = [cr.ControlCurve(c.key_frames, c.key_values.astype(np.float32).astype(float)) for c in fit.curves]
        current = np.column_stack([cr.evaluate(c.key_frames, c.key_values, frames) for c in curves])
        target = current.copy()
        inside = (frames >= start) & (frames <= end)
        target[inside] += 0.6 * np.sin(np.linspace(0, np.pi, inside.sum()))[:, None]
        local = cr.refit_span(frames, target, curves, start, end, metric, 0.5)
        whole = cr.refit_span(frames, target, curves, start, end, metric, 0.5, margin=10 ** 9)
        for old, new, reference in zip(curves, local.curves, whole.curves, strict=True):
            np.testing.assert_array_equal(new.key_frames, reference.key_frames)
            np.testing.assert_array_equal(new.key_values, reference.key_values)
            outside = (old.key_frames < start) | (old.key_frames > end)
            kept = np.isin(new.key_frames, old.key_frames[outside])
            np.testing.assert_array_equal(new.key_frames[kept], old.key_frames[outside])
            np.testing.assert_array_equal(new.key_values[kept], old.key_values[outside])
            # C1 at every key, the joins included: the Bezier handles are collinear with their key.
            left, right = cr.bezier_handles(new.key_frames, new.key_values)
            slope_in = (new.key_values - left[:, 1]) / (new.key_frames - left[:, 0])
            slope_out = (right[:, 1] - new.key_values) / (right[:, 0] - new.key_frames)
            np.testing.assert_allclose(slope_in, slope_out, rtol=1e-9, atol=1e-12)
        fitted = np.column_stack([cr.evaluate(c.key_frames, c.key_values.astype(np.float32), frames)
                                  for c in local.curves])
        assert cr.marker_error(fitted - target, metric).max() <= 0.5 * (1 + 1e-9)
        assert local.max_error <= 0.5 * (1 + 1e-9)


def test_handles_to_fix_between_is_handles_to_fix_near_the_changed_keys():
    x, y = _random_keys(7, n=30)
    left, right = cr.bezier_handles(x, y)
    moved = y.copy()
    moved[12] += 0.7
    indices, new_left, new_right = cr.handles_to_fix_between(x, moved, left, right, 12, 12)
    everywhere = cr.handles_to_fix(x, moved, left, right)
    np.testing.assert_array_equal(indices, everywhere[0])
    np.testing.assert_allclose(new_left, everywhere[1][indices])
    np.testing.assert_allclose(new_right, everywhere[2][indices])
