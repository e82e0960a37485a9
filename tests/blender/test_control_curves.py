"""Catmull-Rom control curves in real headless Blender: Fit / Bake / Fix Curves, against core.catmull_rom.

(Not test_curves.py: tests/core/test_curves.py has that name, and the test folders are not packages.)"""

import sys

import bpy
import numpy as np
import pytest
from conftest import animface_path, import_and_project, scene_state

# Slider units (σ): Blender's evaluation vs core's. Blender evaluates a Bézier segment in float32 (values and
# the cubic's coefficients, ~6e-8 relative), which on long segments reaches ~1e-6 σ on its own (1.1e-6 seen
# once). A key the fit had to put off the 3-frame grid has handles a third of a frame off whole frames, which
# float32 rounds: 4.8e-6 σ seen on EyebrowsMoCap, where the naturalness bound keys more densely. 1e-5 σ is about
# 5e-5 mm at the markers.
TOL_VALUE = 1e-5
TOL_M = 1e-6              # metres: residuals are stored as float32


@pytest.fixture
def curves_ops(addon):
    return sys.modules[addon.__name__ + ".operators.control_curves"]


@pytest.fixture
def model_ops(addon):
    return sys.modules[addon.__name__ + ".operators.model"]


@pytest.fixture
def projected(scene, run_op, core, tmp_path):
    take = core.synth.demo_take(seconds=6.0, rate=60.0, seed=5)
    path = tmp_path / "demo.c3d"
    core.mocap.write(take, str(path))
    return import_and_project(run_op, path)


# The synthetic face's regions move in lockstep (its upper lip follows its jaw at 0.9999), so the naturalness bound
# keys its curves nearly densely (bench_curves: 1.7x fewer keys on the demo face): the tests of the curve mechanics
# on it fit in mm alone. The bound itself: tests/core/test_catmull_rom.py, the shared takes here, and test_demo.
MM_ALONE = 0.0


def _fcurve(blend_data, obj, name):
    return blend_data.find_fcurve(obj.data.shape_keys, blend_data.shape_key_data_path(name))


def _values(blend_data, obj, model, frames):
    return blend_data.read_shape_key_values(obj.data.shape_keys, model.names, frames)


def _bake_error_m(run_op, take_data, coll, obj, name):
    """Largest marker displacement (m) of Bake Markers against the take itself."""
    out = run_op(bpy.ops.orthoface.bake_markers, model=obj.name, name=name)
    assert out.finished, out
    baked = take_data.collection_to_take(bpy.data.collections[name]).positions
    return np.linalg.norm(baked - take_data.collection_to_take(coll).positions, axis=-1).max()


def test_fitted_fcurves_evaluate_as_core_on_every_frame(projected, run_op, model_ops, blend_data, core):
    coll, obj = projected
    model = model_ops.get_model(obj)
    out = run_op(bpy.ops.orthoface.fit_curves, model=obj.name, naturalness=MM_ALONE, tolerance=0.5)
    assert out.finished, out
    assert "fewer" in out.messages("INFO")[-1]
    frames = model_ops.load_stored(obj, "orthoface_projection")["frames"]
    free = blend_data.handle_type_code("FREE")
    worst = 0.0
    for name in model.names:
        fcurve = _fcurve(blend_data, obj, name)
        key_frames, key_values = blend_data.read_fcurve_keys(fcurve)
        assert 2 <= key_frames.size < frames.size / 3
        assert set(blend_data.read_fcurve_interpolation(fcurve)) == {blend_data.interpolation_code("BEZIER")}
        assert all(set(types) == {free} for types in blend_data.read_fcurve_handle_types(fcurve))
        blender = np.array([fcurve.evaluate(f) for f in frames])
        ours = core.catmull_rom.evaluate(key_frames, key_values, frames)
        worst = max(worst, np.abs(blender - ours).max())
    assert worst <= TOL_VALUE, worst


@pytest.mark.parametrize("take", ["JawMoCap.c3d", "CheeksMoCap.c3d", "EyebrowsMoCap.c3d"])
def test_tolerance_holds_at_the_markers_on_the_shared_takes(scene, run_op, take_data, model_ops, blend_data,
                                                            curves_ops, take):
    coll, obj = import_and_project(run_op, animface_path(take))
    model = model_ops.get_model(obj)
    dense = sum(len(_fcurve(blend_data, obj, n).keyframe_points) for n in model.names)
    out = run_op(bpy.ops.orthoface.fit_curves, model=obj.name, tolerance=0.5)
    assert out.finished, out
    record = curves_ops.curve_record(obj)
    assert record["dense_keys"] == dense and record["control_keys"] * 8 <= dense
    # Blender evaluates the control keys as core's spline, on every frame of the real take.
    frames = model_ops.load_stored(obj, "orthoface_projection")["frames"]
    for name in model.names:
        fcurve = _fcurve(blend_data, obj, name)
        spline = curves_ops.catmull_rom.evaluate(*blend_data.read_fcurve_keys(fcurve), frames)
        assert np.abs(np.array([fcurve.evaluate(f) for f in frames]) - spline).max() <= TOL_VALUE
    # Bake Markers after the fit: the unedited take within the tolerance, in mm at the markers.
    assert _bake_error_m(run_op, take_data, coll, obj, "fitted") <= 0.5e-3 + TOL_M


def test_fit_keeps_a_backup_and_bake_curves_restores_one_key_per_frame(projected, run_op, model_ops, blend_data,
                                                                      take_data, curves_ops):
    coll, obj = projected
    model = model_ops.get_model(obj)
    frames = model_ops.load_stored(obj, "orthoface_projection")["frames"]
    dense_before = _values(blend_data, obj, model, frames)
    action = obj.data.shape_keys.animation_data.action
    assert run_op(bpy.ops.orthoface.fit_curves, model=obj.name, naturalness=MM_ALONE, tolerance=1.0).finished
    backup = bpy.data.actions[curves_ops.curve_record(obj)["backup"]]
    assert backup != action and backup.use_fake_user
    # The backup holds the dense keys as they were (assign it to read it back).
    fitted = _values(blend_data, obj, model, frames)
    blend_data.assign_action(obj.data.shape_keys, backup)
    np.testing.assert_array_equal(_values(blend_data, obj, model, frames), dense_before)
    blend_data.assign_action(obj.data.shape_keys, action)
    np.testing.assert_array_equal(_values(blend_data, obj, model, frames), fitted)

    out = run_op(bpy.ops.orthoface.bake_curves, model=obj.name)
    assert out.finished, out
    for name in model.names:
        assert np.array_equal(blend_data.read_fcurve_keys(_fcurve(blend_data, obj, name))[0], frames)
    baked = _values(blend_data, obj, model, frames)
    assert np.abs(baked - fitted).max() <= TOL_VALUE                   # one key per frame, on the fitted curve
    assert curves_ops.fitted_regions(obj) == []
    # Fit, then bake: still within the tolerance at the markers; and nothing for propagation to find.
    assert _bake_error_m(run_op, take_data, coll, obj, "after bake") <= 1.0e-3 + TOL_M
    again = run_op(bpy.ops.orthoface.propagate_edits, model=obj.name)
    assert again.finished and "No edits" in again.messages("INFO")[-1]


def test_bake_curves_of_an_unfitted_take_gives_the_take_back_exactly(projected, run_op, model_ops, blend_data,
                                                                     take_data):
    coll, obj = projected
    model = model_ops.get_model(obj)
    frames = model_ops.load_stored(obj, "orthoface_projection")["frames"]
    before = _values(blend_data, obj, model, frames)
    assert run_op(bpy.ops.orthoface.bake_curves, model=obj.name).finished
    np.testing.assert_array_equal(_values(blend_data, obj, model, frames), before)
    assert _bake_error_m(run_op, take_data, coll, obj, "exact") <= TOL_M


def test_propagate_right_after_a_fit_changes_nothing(projected, run_op, model_ops, blend_data):
    _, obj = projected
    model = model_ops.get_model(obj)
    frames = model_ops.load_stored(obj, "orthoface_projection")["frames"]
    assert run_op(bpy.ops.orthoface.fit_curves, model=obj.name, naturalness=MM_ALONE, tolerance=0.5).finished
    fitted = _values(blend_data, obj, model, frames)
    out = run_op(bpy.ops.orthoface.propagate_edits, model=obj.name)
    assert out.finished and "No edits" in out.messages("INFO")[-1], out
    np.testing.assert_array_equal(_values(blend_data, obj, model, frames), fitted)


def test_an_edit_not_yet_propagated_survives_a_fit(projected, run_op, model_ops, blend_data):
    _, obj = projected
    model = model_ops.get_model(obj)
    name = model.names[model.region_components["jaw"][0]]
    fcurve = _fcurve(blend_data, obj, name)
    key_frames, key_values = blend_data.read_fcurve_keys(fcurve)
    key_values[100:140] += 1.0
    blend_data.write_keys(fcurve, key_frames, key_values)
    assert run_op(bpy.ops.orthoface.fit_curves, model=obj.name, naturalness=MM_ALONE, tolerance=0.5).finished
    out = run_op(bpy.ops.orthoface.propagate_edits, model=obj.name)
    assert out.finished and "Propagated edits of jaw" in out.messages("INFO")[-1], out


def test_moving_one_key_changes_nothing_outside_its_neighbours(projected, run_op, model_ops, blend_data, core):
    _, obj = projected
    model = model_ops.get_model(obj)
    frames = model_ops.load_stored(obj, "orthoface_projection")["frames"]
    assert run_op(bpy.ops.orthoface.fit_curves, model=obj.name, naturalness=MM_ALONE, tolerance=0.5).finished
    name = max(model.names, key=lambda n: len(_fcurve(blend_data, obj, n).keyframe_points))
    fcurve = _fcurve(blend_data, obj, name)
    key_frames, _ = blend_data.read_fcurve_keys(fcurve)
    left, right = blend_data.read_fcurve_handles(fcurve)
    i = key_frames.size // 2
    dense = np.arange(frames[0], frames[-1] + 0.25, 0.25)
    before = np.array([fcurve.evaluate(f) for f in dense])
    # Drag key i up by 0.8 and one frame later, as the Graph Editor does: its FREE handles move with it.
    point = fcurve.keyframe_points[i]
    for vector in (point.co, point.handle_left, point.handle_right):
        vector.x += 1.0
        vector.y += 0.8
    point.handle_right_type = 'AUTO'                # and its handle set to Auto on the way
    out = run_op(bpy.ops.orthoface.fix_curves, model=obj.name)
    assert out.finished and "Recomputed the handles of" in out.messages("INFO")[-1], out
    after = np.array([fcurve.evaluate(f) for f in dense])
    new_frames, new_values = blend_data.read_fcurve_keys(fcurve)
    outside = (dense < key_frames[i - 2]) | (dense > key_frames[i + 2])
    assert np.array_equal(after[outside], before[outside])
    assert np.abs(after - before)[~outside].max() > 0.1
    new_left, new_right = blend_data.read_fcurve_handles(fcurve)
    untouched = np.r_[0:i - 1, i + 2:key_frames.size]
    assert np.array_equal(new_left[untouched], left[untouched]) and np.array_equal(new_right[untouched],
                                                                                   right[untouched])
    # ... and it is the Catmull-Rom spline through the keys as they now are.
    ours = core.catmull_rom.evaluate(new_frames, new_values, dense)
    assert np.abs(after - ours).max() <= 1e-5
    free = blend_data.handle_type_code("FREE")
    assert all(set(types) == {free} for types in blend_data.read_fcurve_handle_types(fcurve))
    again = run_op(bpy.ops.orthoface.fix_curves, model=obj.name)
    assert "already Catmull-Rom" in again.messages("INFO")[-1]


def test_propagation_hook_writes_control_keys_outside_the_span_unchanged(projected, run_op, model_ops, blend_data,
                                                                         curves_ops, core):
    _, obj = projected
    model = model_ops.get_model(obj)
    frames = model_ops.load_stored(obj, "orthoface_projection")["frames"]
    assert run_op(bpy.ops.orthoface.fit_curves, model=obj.name, naturalness=MM_ALONE, tolerance=0.5).finished
    comps = model.region_components["lower_lip"]
    current = _values(blend_data, obj, model, frames)[:, comps]
    target = current.copy()
    span = (frames >= 150) & (frames <= 200)
    target[span] += 0.7 * np.sin(np.linspace(0, np.pi, span.sum()))[:, None]
    old_keys = [blend_data.read_fcurve_keys(_fcurve(blend_data, obj, model.names[c]))[0] for c in comps]
    fit, _ = curves_ops.write_control_keys(obj, "lower_lip", frames, target, 150.0, 200.0, tolerance=0.5)
    written = _values(blend_data, obj, model, frames)[:, comps]
    _, metric = core.catmull_rom.region_fit_metric(model, "lower_lip", 0.5, None)   # fitted in mm alone
    assert core.catmull_rom.marker_error(written - target, metric).max() <= 0.5 + 1e-6
    for c, old in zip(comps, old_keys, strict=True):
        new = blend_data.read_fcurve_keys(_fcurve(blend_data, obj, model.names[c]))[0]
        outside = (old < 150) | (old > 200)
        assert np.isin(old[outside], new).all()                      # keys outside the span are kept
        inside = (new >= 150) & (new <= 200)
        assert 0 < inside.sum() < span.sum() / 3                     # control keys, not a dense patch
    assert fit.max_error <= 0.5


def test_fit_selected_regions_only(projected, run_op, model_ops, blend_data, curves_ops):
    _, obj = projected
    model = model_ops.get_model(obj)
    for name in model.names:
        _fcurve(blend_data, obj, name).select = False
    out = run_op(bpy.ops.orthoface.fit_curves, model=obj.name, naturalness=MM_ALONE, regions='SELECTED')
    assert not out.finished and "No region selected" in out.messages("ERROR")[-1]
    _fcurve(blend_data, obj, model.names[model.region_components["jaw"][1]]).select = True
    assert run_op(bpy.ops.orthoface.fit_curves, model=obj.name, naturalness=MM_ALONE, regions='SELECTED').finished
    assert curves_ops.fitted_regions(obj) == ["jaw"]
    n_frames = len(model_ops.load_stored(obj, "orthoface_projection")["frames"])
    for region in model.region_names:
        counts = {len(_fcurve(blend_data, obj, model.names[c]).keyframe_points) for c in
                  model.region_components[region]}
        assert (max(counts) < n_frames) == (region == "jaw")
    again = run_op(bpy.ops.orthoface.fit_curves, model=obj.name, naturalness=MM_ALONE)
    assert again.finished and again.messages("WARNING")[-1].startswith("jaw already held control keys"), again
    assert curves_ops.fitted_regions(obj) == model.region_names


def test_curve_operators_refuse_without_a_projection(scene, run_op, core, tmp_path):
    take = core.synth.demo_take(seconds=1.0, rate=60.0)
    path = tmp_path / "bare.c3d"
    core.mocap.write(take, str(path))
    assert run_op(bpy.ops.import_anim.facial_mocap, filepath=str(path)).finished
    assert run_op(bpy.ops.orthoface.auto_regions, take="bare").finished
    assert run_op(bpy.ops.orthoface.build_model, take="bare").finished
    state = scene_state()
    for op in (bpy.ops.orthoface.fit_curves, bpy.ops.orthoface.bake_curves, bpy.ops.orthoface.fix_curves):
        out = run_op(op, model="bare Model")
        assert not out.finished and "Project Take" in out.messages("ERROR")[-1], out
    assert scene_state() == state


def test_graph_decimate_cannot_run_headless(projected):
    """Blender's own graph.decimate needs a Graph Editor area; a background session has no window to give it."""
    assert bpy.context.window_manager.windows[:] == [] or bpy.app.background
    assert not bpy.ops.graph.decimate.poll()


def test_curves_panel_shows_the_buttons_and_the_key_counts(projected, run_op):
    from test_panels import draw
    _, obj = projected
    bpy.context.scene.orthoface.model = obj
    before = draw("VIEW3D_PT_orthoface_curves")
    for idname in ("orthoface.fit_curves", "orthoface.bake_curves", "orthoface.fix_curves"):
        assert ("operator", idname) in before
    assert ("prop", "OrthoFaceModelSettings", "curve_tolerance") in before
    assert ("label", "One key per frame (not fitted)") in before
    assert run_op(bpy.ops.orthoface.fit_curves, model=obj.name, naturalness=MM_ALONE,
                  tolerance=obj.orthoface.curve_tolerance).finished
    after = [text for kind, *rest in draw("VIEW3D_PT_orthoface_curves") if kind == "label" for text in rest]
    assert any(text.startswith("Keys: 10,800 -> ") and text.endswith("x fewer)") for text in after), after
    assert any("Dense keys kept in 'demo Model Weights backup'" in text for text in after), after


def test_a_take_with_gaps_fits_its_valid_frames(scene, run_op, core, tmp_path, take_data, model_ops):
    take = core.synth.demo_take(seconds=4.0, rate=60.0, seed=6)
    take.positions[100:110, 60] = np.nan                                # an upper-lip marker drops out
    path = tmp_path / "gappy.c3d"
    core.mocap.write(take, str(path))
    assert run_op(bpy.ops.import_anim.facial_mocap, filepath=str(path)).finished
    coll = bpy.data.collections["gappy"]
    assert run_op(bpy.ops.orthoface.auto_regions, take=coll.name).finished
    assert run_op(bpy.ops.orthoface.build_model, take=coll.name, skip_gaps=True).finished
    obj = bpy.data.objects["gappy Model"]
    assert run_op(bpy.ops.orthoface.project_take, take=coll.name, model=obj.name).finished
    out = run_op(bpy.ops.orthoface.fit_curves, model=obj.name, naturalness=MM_ALONE, tolerance=0.5)
    assert out.finished, out
    again = run_op(bpy.ops.orthoface.propagate_edits, model=obj.name)
    assert again.finished and "No edits" in again.messages("INFO")[-1], again
    assert run_op(bpy.ops.orthoface.bake_markers, model=obj.name, name="gappy baked").finished
    result = take_data.collection_to_take(bpy.data.collections["gappy baked"]).positions
    original = take_data.collection_to_take(coll).positions
    assert np.isnan(result[100:110, 60]).all()                          # gaps stay gaps
    ok = ~np.isnan(original).any(axis=-1)
    assert np.linalg.norm(result - original, axis=-1)[ok].max() <= 0.5e-3 + TOL_M


def test_curves_panel_draws_in_an_empty_file(scene):
    from test_panels import draw
    assert draw("VIEW3D_PT_orthoface_curves") == [("label", "Build a model first")]


# ----------------------------------------------------------------------------------------------------------
# Propagation into fitted curves (issue 8 with issue 13's live propagation)

@pytest.fixture
def live_ops(addon):
    return sys.modules[addon.__name__ + ".operators.live"]


def _control_keys(blend_data, obj, model):
    """Per shape key name: its (key frames, key values)."""
    return {name: blend_data.read_fcurve_keys(_fcurve(blend_data, obj, name)) for name in model.names}


def _move_control_key(blend_data, obj, name, amount):
    """Drag the middle control key of curve ``name`` up by ``amount``, as the Graph Editor does (its FREE handles
    move with it, its neighbours' handles stay). Returns (key index, key frames before)."""
    fcurve = _fcurve(blend_data, obj, name)
    key_frames, _ = blend_data.read_fcurve_keys(fcurve)
    i = key_frames.size // 2
    point = fcurve.keyframe_points[i]
    for vector in (point.co, point.handle_left, point.handle_right):
        vector.y += amount
    return i, key_frames


def _jaw_change(core, before_keys, after_keys, frames):
    """Take frames on which the jaw curve's spline moved (beyond the edit tolerance), as core evaluates it."""
    before = core.catmull_rom.evaluate(*before_keys, frames)
    after = core.catmull_rom.evaluate(*after_keys, frames)
    return np.flatnonzero(np.abs(after - before) > 1e-5)


def _assert_other_regions_keep_their_form(model, curves_ops, before, after, locked, edited, start, end, frames,
                                          values_before, values_after, expected, tolerance):
    """Propagation wrote the free regions as control keys: keys outside [start, end] exactly as they were, a few
    keys inside, values within the fit's tolerance (mm at the markers) of core's propagation; locked regions
    bit-identical."""
    moved = 0
    for region in model.region_names:
        comps = model.region_components[region]
        if region in locked or region == edited:
            for c in comps:
                name = model.names[c]
                for old, new in zip(before[name], after[name], strict=True):
                    np.testing.assert_array_equal(new, old)                     # never rewritten
            if region in locked:
                np.testing.assert_array_equal(values_after[:, comps], values_before[:, comps])
            continue
        for c in comps:
            (old_frames, old_values), (new_frames, new_values) = before[model.names[c]], after[model.names[c]]
            outside = (old_frames < start) | (old_frames > end)
            kept = np.isin(new_frames, old_frames[outside])
            np.testing.assert_array_equal(new_frames[kept], old_frames[outside])        # every key outside kept
            np.testing.assert_array_equal(new_values[kept], old_values[outside])
            # New keys only where the refit reaches: the span and the segments whose tangents it changes (up to
            # two old keys either side), a few of them, not one per frame.
            first, last = np.searchsorted(old_frames, [start, end])
            low, high = old_frames[max(first - 2, 0)], old_frames[min(last + 1, old_frames.size - 1)]
            assert ((new_frames[~kept] > low) & (new_frames[~kept] < high)).all(), (region, new_frames[~kept])
            assert (~kept).sum() <= (high - low) / 3 + 1
            far = (frames < old_frames[max(first - 3, 0)]) | (frames > old_frames[min(last + 2, old_frames.size - 1)])
            np.testing.assert_array_equal(values_after[far, c], values_before[far, c])  # the curve as it was
        _, metric = curves_ops.catmull_rom.region_fit_metric(model, region, tolerance, None)   # mm alone
        error = curves_ops.catmull_rom.marker_error(values_after[:, comps] - expected[:, comps], metric)
        assert error.max() <= tolerance + 1e-3, (region, error.max())
        moved += bool(np.abs(values_after[:, comps] - values_before[:, comps]).max() > 1e-4)
    assert moved >= 3                                      # the edit did reach the face


def _core_propagation(model, before, edited, **kwargs):
    sigma = model.standard_deviations
    return model.propagate(before * sigma, edited * sigma, **kwargs) / sigma


def test_live_move_of_a_fitted_jaw_key_fixes_handles_and_propagates_as_control_keys(projected, run_op, model_ops,
                                                                                   blend_data, curves_ops, core,
                                                                                   live_ops):
    _, obj = projected
    model = model_ops.get_model(obj)
    frames = model_ops.load_stored(obj, "orthoface_projection")["frames"]
    assert run_op(bpy.ops.orthoface.fit_curves, model=obj.name, naturalness=MM_ALONE, tolerance=0.5).finished
    obj.orthoface.lock_forehead = True
    assert run_op(bpy.ops.orthoface.live_propagation).finished and live_ops.is_live(bpy.context.scene)
    try:
        before_keys = _control_keys(blend_data, obj, model)
        values_before = _values(blend_data, obj, model, frames)
        jaw = model.names[model.region_components["jaw"][0]]
        i, key_frames = _move_control_key(blend_data, obj, jaw, 0.8)
        bpy.context.view_layer.update()                             # the live handler runs

        # The moved key and its neighbours got Catmull-Rom handles again (FREE), the others kept theirs.
        fcurve = _fcurve(blend_data, obj, jaw)
        new_keys = blend_data.read_fcurve_keys(fcurve)
        assert curves_ops.catmull_rom.handles_to_fix(*new_keys, *blend_data.read_fcurve_handles(fcurve))[0].size == 0
        free = blend_data.handle_type_code("FREE")
        assert all(set(types) == {free} for types in blend_data.read_fcurve_handle_types(fcurve))
        # The edit propagated exactly on the frames the jaw's spline moved: those between its keys i-2 and i+2
        # (but keys i-1 and i+1 themselves, which the spline still passes through).
        changed = _jaw_change(core, before_keys[jaw], new_keys, frames)
        inside = np.flatnonzero((frames > key_frames[i - 2]) & (frames < key_frames[i + 2])
                                & ~np.isin(frames, key_frames[[i - 1, i + 1]]))
        np.testing.assert_array_equal(changed, inside)
        assert f"Propagated edits of jaw over {changed.size} frame(s)" in live_ops.last_live_message
        values_after = _values(blend_data, obj, model, frames)
        edited = values_before.copy()
        edited[:, model.names.index(jaw)] = values_after[:, model.names.index(jaw)]
        expected = _core_propagation(model, values_before, edited, locked=["forehead"], method=obj.orthoface.method)
        after_keys = _control_keys(blend_data, obj, model)
        _assert_other_regions_keep_their_form(model, curves_ops, before_keys, after_keys, {"forehead"}, None,
                                              frames[changed[0]], frames[changed[-1]], frames, values_before,
                                              values_after,
                                              expected, 0.5)
        jaw_cols = model.region_components["jaw"]
        np.testing.assert_array_equal(np.flatnonzero((values_after[:, jaw_cols] != values_before[:, jaw_cols])
                                                     .any(axis=1)), changed)
        assert curves_ops.fitted_regions(obj) == model.region_names
        # Every fitted curve is the Catmull-Rom spline through its keys (so C1 at the joins of the refitted spans):
        # no key's handles differ from the spline's.
        for name in model.names:
            curve = _fcurve(blend_data, obj, name)
            assert curves_ops.catmull_rom.handles_to_fix(*blend_data.read_fcurve_keys(curve),
                                                         *blend_data.read_fcurve_handles(curve))[0].size == 0, name

        # Our own writes re-enter the handler: nothing new. And Propagate right after finds nothing.
        live_ops.last_live_message = ""
        obj.data.shape_keys.animation_data.action.update_tag()
        bpy.context.view_layer.update()
        assert live_ops.last_live_message == ""
    finally:
        live_ops.stop_live(bpy.context.scene)
    out = run_op(bpy.ops.orthoface.propagate_edits, model=obj.name)
    assert out.finished and "No edits" in out.messages("INFO")[-1], out
    np.testing.assert_array_equal(_values(blend_data, obj, model, frames), values_after)
    for name, (key_frames_now, key_values_now) in _control_keys(blend_data, obj, model).items():
        np.testing.assert_array_equal(key_frames_now, after_keys[name][0])
        np.testing.assert_array_equal(key_values_now, after_keys[name][1])


def test_propagate_edits_writes_fitted_regions_as_control_keys(projected, run_op, model_ops, blend_data,
                                                              curves_ops, core):
    """The button takes the same write path: edit a fitted jaw curve (a control key moved, then Fix Curves), lock
    the forehead, Propagate Edits: the free regions stay control keys, and propagating again finds nothing."""
    _, obj = projected
    model = model_ops.get_model(obj)
    frames = model_ops.load_stored(obj, "orthoface_projection")["frames"]
    assert run_op(bpy.ops.orthoface.fit_curves, model=obj.name, naturalness=MM_ALONE, tolerance=0.5).finished
    obj.orthoface.lock_forehead = True
    before_keys = _control_keys(blend_data, obj, model)
    values_before = _values(blend_data, obj, model, frames)
    jaw = model.names[model.region_components["jaw"][1]]
    _move_control_key(blend_data, obj, jaw, -0.6)
    assert run_op(bpy.ops.orthoface.fix_curves, model=obj.name).finished
    edited = _values(blend_data, obj, model, frames)
    changed = _jaw_change(core, before_keys[jaw], blend_data.read_fcurve_keys(_fcurve(blend_data, obj, jaw)), frames)
    out = run_op(bpy.ops.orthoface.propagate_edits, model=obj.name)
    assert out.finished and f"Propagated edits of jaw over {changed.size} frame(s)" in out.messages("INFO")[-1], out
    values_after = _values(blend_data, obj, model, frames)
    expected = _core_propagation(model, values_before, edited, locked=["forehead"], method=obj.orthoface.method)
    after_keys = _control_keys(blend_data, obj, model)
    edited_keys = dict(before_keys, **{jaw: after_keys[jaw]})
    _assert_other_regions_keep_their_form(model, curves_ops, edited_keys, after_keys, {"forehead"}, "jaw",
                                          frames[changed[0]], frames[changed[-1]], frames, values_before, values_after,
                                          expected, 0.5)
    again = run_op(bpy.ops.orthoface.propagate_edits, model=obj.name)
    assert again.finished and "No edits" in again.messages("INFO")[-1], again
    np.testing.assert_array_equal(_values(blend_data, obj, model, frames), values_after)


def test_a_slider_drag_on_a_fitted_curve_is_keyed_then_made_catmull_rom(projected, run_op, model_ops, blend_data,
                                                                        curves_ops, live_ops):
    """A drag keys the value at its frame (propagating there); the next update (Blender sends one after our write)
    gives that key and its neighbours Catmull-Rom handles, propagates the frames that changed, and leaves nothing
    pending."""
    _, obj = projected
    model = model_ops.get_model(obj)
    frames = model_ops.load_stored(obj, "orthoface_projection")["frames"]
    assert run_op(bpy.ops.orthoface.fit_curves, model=obj.name, naturalness=MM_ALONE, tolerance=0.5).finished
    jaw = model.names[model.region_components["jaw"][0]]
    fcurve = _fcurve(blend_data, obj, jaw)
    key_frames, _ = blend_data.read_fcurve_keys(fcurve)
    frame = float(key_frames[key_frames.size // 2] + 1)            # just after a key: no key on it yet
    scene = bpy.context.scene
    scene.frame_set(int(frame))
    assert run_op(bpy.ops.orthoface.live_propagation).finished
    try:
        block = obj.data.shape_keys.key_blocks[jaw]
        dragged = float(np.float32(block.value + 1.0))
        block.value = dragged
        bpy.context.view_layer.update()
        assert "Propagated edits of jaw over 1 frame(s)" in live_ops.last_live_message
        keys = blend_data.read_fcurve_keys(fcurve)
        assert frame in keys[0] and keys[1][list(keys[0]).index(frame)] == pytest.approx(dragged, abs=1e-6)
        live_ops.last_live_message = ""
        obj.data.shape_keys.animation_data.action.update_tag()        # what Blender does after our write
        bpy.context.view_layer.update()
        keys = blend_data.read_fcurve_keys(fcurve)
        assert curves_ops.catmull_rom.handles_to_fix(*keys, *blend_data.read_fcurve_handles(fcurve))[0].size == 0
        assert "Propagated edits of jaw over" in live_ops.last_live_message, live_ops.last_live_message
        assert "over 1 frame(s)" not in live_ops.last_live_message     # the neighbouring segments changed
        assert block.value == pytest.approx(dragged, abs=1e-5)       # the spline still passes through the drag
    finally:
        live_ops.stop_live(scene)
    values = _values(blend_data, obj, model, frames)
    out = run_op(bpy.ops.orthoface.propagate_edits, model=obj.name)
    assert out.finished and "No edits" in out.messages("INFO")[-1], out
    np.testing.assert_array_equal(_values(blend_data, obj, model, frames), values)


def test_an_edit_of_dense_curves_propagates_into_a_fitted_region_as_control_keys(projected, run_op, model_ops,
                                                                                blend_data, curves_ops):
    """Only the jaw fitted; the animator raises the left eyebrow's per-frame keys: the jaw receives control keys
    (its keys outside the span kept), the dense regions stay one key per frame, and nothing is left pending."""
    _, obj = projected
    obj.orthoface.edit_falloff = 0                # the 15 edited keys are counted exactly: no falloff
    model = model_ops.get_model(obj)
    frames = model_ops.load_stored(obj, "orthoface_projection")["frames"]
    for name in model.names:
        _fcurve(blend_data, obj, name).select = model_ops.component_region(name) == "jaw"
    assert run_op(bpy.ops.orthoface.fit_curves, model=obj.name, naturalness=MM_ALONE, regions='SELECTED').finished
    before_keys = _control_keys(blend_data, obj, model)
    brow = model.names[model.region_components["left_eyebrow"][0]]
    fcurve = _fcurve(blend_data, obj, brow)
    edited_rows = np.arange(200, 215)
    for index in edited_rows:
        point = fcurve.keyframe_points[int(index)]
        point.co = (point.co[0], point.co[1] + 1.5)
    out = run_op(bpy.ops.orthoface.propagate_edits, model=obj.name)
    assert out.finished and "Propagated edits of left_eyebrow over 15 frame(s)" in out.messages("INFO")[-1], out
    start, end = frames[edited_rows[0]], frames[edited_rows[-1]]
    after_keys = _control_keys(blend_data, obj, model)
    moved_jaw = False
    for c in model.region_components["jaw"]:
        (old_frames, old_values), (new_frames, new_values) = before_keys[model.names[c]], after_keys[model.names[c]]
        outside = (old_frames < start) | (old_frames > end)
        kept = np.isin(new_frames, old_frames[outside])
        np.testing.assert_array_equal(new_values[kept], old_values[outside])
        assert new_frames.size < frames.size / 3                       # still control keys
        moved_jaw |= not np.array_equal(new_frames, old_frames) or not np.array_equal(new_values, old_values)
    assert moved_jaw
    for name in model.names:
        if model_ops.component_region(name) != "jaw":
            np.testing.assert_array_equal(after_keys[name][0], frames)   # one key per frame, as they were
    again = run_op(bpy.ops.orthoface.propagate_edits, model=obj.name)
    assert again.finished and "No edits" in again.messages("INFO")[-1], again


def _key_attributes(fcurve):
    points = fcurve.keyframe_points
    return {name: [getattr(point, name) for point in points]
            for name in ("interpolation", "handle_left_type", "handle_right_type", "easing")}


def test_a_constant_hold_stays_constant_when_an_edit_elsewhere_propagates(projected, run_op, model_ops, blend_data,
                                                                          curves_ops, live_ops):
    """Issue 23: after Fit, a CONSTANT hold on lower_lip.1, then a jaw key moved live: lower_lip.1 is refitted only
    on the span the jaw's edit reached; every key of it outside that span keeps its interpolation (the hold
    stays CONSTANT), handle types, handles and value."""
    _, obj = projected
    model = model_ops.get_model(obj)
    frames = model_ops.load_stored(obj, "orthoface_projection")["frames"]
    assert run_op(bpy.ops.orthoface.fit_curves, model=obj.name, naturalness=MM_ALONE, tolerance=0.5).finished
    lip = _fcurve(blend_data, obj, "lower_lip.1")
    hold = 2
    lip.keyframe_points[hold].interpolation = 'CONSTANT'
    assert run_op(bpy.ops.orthoface.propagate_edits, model=obj.name).finished        # the hold is an edit too
    before = _key_attributes(lip)
    before_keys = blend_data.read_fcurve_keys(lip)
    before_handles = blend_data.read_fcurve_handles(lip)
    assert run_op(bpy.ops.orthoface.live_propagation).finished
    try:
        jaw = model.names[model.region_components["jaw"][0]]
        _, jaw_frames = _move_control_key(blend_data, obj, jaw, 0.8)
        bpy.context.view_layer.update()
        assert "lower_lip" in live_ops.last_live_message, live_ops.last_live_message
    finally:
        live_ops.stop_live(bpy.context.scene)
    after = _key_attributes(lip)
    after_keys = blend_data.read_fcurve_keys(lip)
    after_handles = blend_data.read_fcurve_handles(lip)
    assert after["interpolation"][hold] == 'CONSTANT'
    old_at = dict(zip(*before_keys, strict=True))
    changed = np.array([old_at.get(frame) != value for frame, value in zip(*after_keys, strict=True)])
    assert changed.any()                                                   # the span was refitted
    first, last = np.flatnonzero(changed)[[0, -1]]
    # Keys before the span's first new key minus one (the join key's handles change) are as they were, and so
    # are those after its last new key plus one.
    for j in [*range(0, first - 1), *range(last + 2, after_keys[0].size)]:
        i = int(np.flatnonzero(before_keys[0] == after_keys[0][j])[0])
        assert after_keys[1][j] == before_keys[1][i]
        for name in before:
            assert after[name][j] == before[name][i], (name, j)
        for side in (0, 1):
            np.testing.assert_array_equal(after_handles[side][j], before_handles[side][i])
    assert frames.size > 0


def test_fit_curves_reports_its_progress_per_region_in_the_background(projected, run_op, model_ops, capfd):
    """In the background (the CLI, a farm) the steps go to stderr; in the UI the same steps drive the window
    manager's progress indicator (operators/progress.py)."""
    _, obj = projected
    model = model_ops.get_model(obj)
    assert bpy.app.background
    capfd.readouterr()
    assert bpy.ops.orthoface.fit_curves(model=obj.name, tolerance=0.5) == {'FINISHED'}
    err = capfd.readouterr().err
    total = len(model.region_names)
    assert f"orthoface: Fit Curves 1/{total}: {model.region_names[0]}" in err, err
    assert f"orthoface: Fit Curves {total}/{total}: {model.region_names[-1]}" in err, err


def test_the_splice_writes_only_what_differs_and_reports_where_the_curve_changed(projected, blend_data, core):
    """operators/blend_data/key_memory.splice_control_keys on a curve with a CONSTANT key, a selected key and an
    AUTO_CLAMPED one: keys removed, inserted and moved in its middle; every other key keeps its interpolation,
    handle types, handles and selection; the curve plays as before outside the span it returns."""
    _, obj = projected
    fcurve = _fcurve(blend_data, obj, "jaw.1")
    frames = np.arange(0.0, 121.0, 6.0)
    values = np.sin(frames / 17.0)
    left, right = core.catmull_rom.bezier_handles(frames, values)
    blend_data.write_bezier_keys(fcurve, frames, values, left, right)
    points = fcurve.keyframe_points
    points[2].interpolation = 'CONSTANT'
    points[3].select_control_point = True
    points[17].handle_left_type = points[17].handle_right_type = 'AUTO_CLAMPED'
    before = {name: [getattr(p, name) for p in points]
              for name in ("interpolation", "handle_left_type", "handle_right_type", "select_control_point")}
    old_shape = blend_data.read_key_shape(fcurve)
    sampled = np.arange(0.0, 121.0, 0.5)
    played = np.array([fcurve.evaluate(f) for f in sampled])
    # The new keys: 54 and 60 removed, 51 and 57 inserted, 66 moved up.
    new_frames = np.array(sorted(set(frames.tolist()) - {54.0, 60.0} | {51.0, 57.0}))
    new_values = np.interp(new_frames, frames, values)
    new_values[new_frames == 66.0] += 0.4
    low, high = blend_data.key_memory.splice_control_keys(fcurve, old_shape, new_frames, new_values, "uniform")
    keys = blend_data.read_fcurve_keys(fcurve)
    np.testing.assert_array_equal(keys[0], new_frames)
    np.testing.assert_allclose(keys[1], new_values, atol=1e-6)
    assert low == 42.0 and high == 78.0              # from the key before the first written one to the key after
    for j, frame in enumerate(new_frames):
        point = points[j]
        if frame in (51.0, 57.0, 66.0):
            assert point.interpolation == 'BEZIER' and not point.select_control_point
        if low < frame < high:
            assert point.handle_left_type == point.handle_right_type == 'FREE'
        else:
            i = int(np.flatnonzero(frames == frame)[0])
            for name, old in before.items():
                assert getattr(point, name) == old[i], (name, frame)
    outside = (sampled < low) | (sampled > high)
    np.testing.assert_array_equal(np.array([fcurve.evaluate(f) for f in sampled])[outside], played[outside])
    # Within it, the new keys are the Catmull-Rom spline's.
    inside = (sampled > 48) & (sampled < 72)
    expected = core.catmull_rom.evaluate(new_frames, new_values, sampled[inside])
    np.testing.assert_allclose(np.array([fcurve.evaluate(f) for f in sampled[inside]]), expected, atol=1e-5)
