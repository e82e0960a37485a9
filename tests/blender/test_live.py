"""Live propagation (operators/live.py) in real headless Blender: the handler functions, the modal called with
synthetic events, undo, refusals, and backups."""

import bpy
import numpy as np
import pytest
from weight_edits import FRAMES
from weight_edits import curves as _curves
from weight_edits import edit_keys as _edit
from weight_edits import fcurve_of as _fcurve
from weight_edits import sigma_propagate as _sigma_propagate
from weight_edits import update as _update

from cli.headless import addon_module


@pytest.fixture
def projected(projected_demo):
    return projected_demo


@pytest.fixture
def live(projected, run_op):
    """Live mode on (as a script turns it on), off again afterwards."""
    module = addon_module("operators.live")
    out = run_op(bpy.ops.orthoface.live_propagation)
    assert out.finished and module.is_live(bpy.context.scene), out
    yield module
    if module.is_live(bpy.context.scene):
        module.stop_live(bpy.context.scene)


# ----------------------------------------------------------------------------------------------------------
# Live mode: what propagates

@pytest.mark.parametrize("method", ["hierarchical", "pinned", "conditional"])
def test_live_edit_propagates_as_core_does_and_locked_regions_stay_bit_identical(live, projected, blend_data,
                                                                                  method):
    obj = projected
    model = addon_module("operators.model").get_model(obj)
    obj.orthoface.method = method
    obj.orthoface.lock_forehead = True
    before = _curves(obj, blend_data, model.names)
    _edit(obj, blend_data, model, "left_eyebrow", FRAMES[60:70], 0.8)
    edited = _curves(obj, blend_data, model.names)
    _update()
    after = _curves(obj, blend_data, model.names)
    expected = _sigma_propagate(model, before, edited, locked=["forehead"], method=method)
    np.testing.assert_allclose(after, expected, atol=1e-6)
    forehead = model.region_components["forehead"]
    np.testing.assert_array_equal(after[:, forehead], before[:, forehead])
    assert "Propagated edits of left_eyebrow over 10 frame(s)" in live.last_live_message


def test_a_graph_editor_edit_of_ten_keys_propagates_exactly_those_frames(live, projected, blend_data):
    obj = projected
    model = addon_module("operators.model").get_model(obj)
    before = _curves(obj, blend_data, model.names)
    _edit(obj, blend_data, model, "jaw", FRAMES[40:50], 1.0)
    _update()
    after = _curves(obj, blend_data, model.names)
    changed = np.flatnonzero((after != before).any(axis=1))
    np.testing.assert_array_equal(changed, np.arange(40, 50))
    assert "over 10 frame(s)" in live.last_live_message


def test_a_scaled_curve_inserted_and_deleted_keys_propagate_on_the_frames_they_changed(live, projected,
                                                                                        blend_data):
    """Scaling a curve over a selection changes values in place; keying an existing frame again replaces its key;
    deleting a key changes the key count (the full path). Each propagates where the curve moved, only there."""
    obj = projected
    model = addon_module("operators.model").get_model(obj)
    jaw0 = model.region_components["jaw"][0]
    lower_lip = model.region_components["lower_lip"]
    fcurve = _fcurve(obj, blend_data, model.names[jaw0])
    before = _curves(obj, blend_data, model.names)
    for index in range(70, 80):                                   # exaggerate: scale by 1.5 about 0
        point = fcurve.keyframe_points[index]
        point.co = (point.co[0], point.co[1] * 1.5)
    _update()
    after = _curves(obj, blend_data, model.names)
    np.testing.assert_array_equal(np.flatnonzero((after != before).any(axis=1)), np.arange(70, 80))
    fcurve.keyframe_points.insert(91.0, float(after[90, jaw0]) + 2.0)    # a key inserted on frame 91
    _update()
    inserted = _curves(obj, blend_data, model.names)
    np.testing.assert_array_equal(np.flatnonzero((inserted != after).any(axis=1)), [90])
    assert np.abs(inserted[90, lower_lip] - after[90, lower_lip]).max() > 0
    fcurve.keyframe_points.remove(fcurve.keyframe_points[100])          # frame 101: now between 100 and 102
    _update()
    deleted = _curves(obj, blend_data, model.names)
    np.testing.assert_array_equal(np.flatnonzero((deleted != inserted).any(axis=1)), [100])
    assert "over 1 frame(s)" in live.last_live_message


def test_a_slider_drag_is_keyed_with_its_propagation_and_survives_a_frame_change(live, projected, blend_data):
    obj = projected
    model = addon_module("operators.model").get_model(obj)
    scene = bpy.context.scene
    scene.frame_set(30)
    before = _curves(obj, blend_data, model.names)
    name = model.names[model.region_components["jaw"][0]]
    block = obj.data.shape_keys.key_blocks[name]
    dragged = float(np.float32(before[29, model.region_components["jaw"][0]] + 1.25))
    block.value = dragged
    _update()
    after = _curves(obj, blend_data, model.names)
    jaw0 = model.region_components["jaw"][0]
    assert after[29, jaw0] == pytest.approx(dragged, abs=1e-6)            # the drag is keyed
    edited = before.copy()
    edited[29, jaw0] = dragged
    expected = _sigma_propagate(model, before, edited, method=obj.orthoface.method)
    np.testing.assert_allclose(after, expected, atol=1e-6)               # ... with its propagation, at that frame
    assert (after != before).any(axis=1).sum() == 1
    scene.frame_set(31)
    scene.frame_set(30)
    np.testing.assert_array_equal(_curves(obj, blend_data, model.names), after)
    assert block.value == pytest.approx(dragged, abs=1e-6)


def test_frame_changes_and_our_own_writes_change_nothing(live, projected, blend_data):
    obj = projected
    model = addon_module("operators.model").get_model(obj)
    before = _curves(obj, blend_data, model.names)
    for frame in (5, 60, 119, 5):
        bpy.context.scene.frame_set(frame)
        _update()
    np.testing.assert_array_equal(_curves(obj, blend_data, model.names), before)
    _edit(obj, blend_data, model, "jaw", FRAMES[10:12], 1.0)
    _update()
    after = _curves(obj, blend_data, model.names)
    live.last_live_message = ""
    for _ in range(3):                   # our writes re-enter the handler: it finds nothing, writes nothing
        obj.data.shape_keys.animation_data.action.update_tag()
        _update()
    assert live.last_live_message == ""
    np.testing.assert_array_equal(_curves(obj, blend_data, model.names), after)


def test_strength_and_falloff_per_model(live, projected, blend_data):
    obj = projected
    model = addon_module("operators.model").get_model(obj)
    obj.orthoface.strength = 0.5
    obj.orthoface.edit_falloff = 3
    before = _curves(obj, blend_data, model.names)
    _edit(obj, blend_data, model, "jaw", [50.0], 1.0)
    edited = _curves(obj, blend_data, model.names)
    _update()
    after = _curves(obj, blend_data, model.names)
    jaw0 = model.region_components["jaw"][0]
    core = addon_module("core")
    ramp = core.live_edits.falloff_weights(np.arange(-3, 4), 3)
    np.testing.assert_allclose(after[46:53, jaw0] - before[46:53, jaw0], ramp, atol=1e-6)   # no pop
    changed = np.flatnonzero((after != before).any(axis=1))
    np.testing.assert_array_equal(changed, np.arange(46, 53))
    target = before.copy()
    target[46:53, jaw0] = after[46:53, jaw0]
    expected = _sigma_propagate(model, before, target, method=obj.orthoface.method, strength=0.5)
    np.testing.assert_allclose(after, expected, atol=1e-6)
    assert edited[49, jaw0] == pytest.approx(after[49, jaw0], abs=1e-6)


def test_sparse_control_key_curves_are_sampled_at_the_take_frames(live, projected, blend_data):
    """The animator replaces jaw.1's per-frame keys with three Bézier control keys (as a curve fit does, which
    also resets the snapshot): edits of those keys propagate on the frames the curve moved."""
    obj = projected
    model = addon_module("operators.model").get_model(obj)
    jaw0 = model.region_components["jaw"][0]
    fcurve = _fcurve(obj, blend_data, model.names[jaw0])
    controls = np.array([1.0, 60.0, 120.0])
    codes = np.full(3, blend_data.interpolation_code("BEZIER"), dtype=np.uint8)
    blend_data.write_keys(fcurve, controls, np.array([0.0, 1.0, 0.0]), codes, recalc_handles=True)
    addon_module("operators.snapshot").resync_snapshot(obj)          # what a curve fit does: snapshot := curves
    before = _curves(obj, blend_data, model.names)
    point = fcurve.keyframe_points[1]
    point.co = (60.0, 2.0)
    fcurve.update()
    _update()
    after = _curves(obj, blend_data, model.names)
    played = np.array([fcurve.evaluate(f) for f in FRAMES])
    np.testing.assert_allclose(after[:, jaw0], played, atol=1e-5)
    edited = before.copy()
    edited[:, jaw0] = played
    expected = _sigma_propagate(model, before, edited, method=obj.orthoface.method)
    others = np.setdiff1d(np.arange(len(model.names)), model.region_components["jaw"])
    np.testing.assert_allclose(after[:, others], expected[:, others], atol=1e-4)
    assert len(fcurve.keyframe_points) == 3                          # the control keys stay as they are


# ----------------------------------------------------------------------------------------------------------
# Live mode: refusals, tolerance, stopping, undo

def test_a_refused_locked_edit_keeps_live_mode_on_and_other_edits_propagate(live, projected, blend_data, run_op):
    obj = projected
    model = addon_module("operators.model").get_model(obj)
    obj.orthoface.lock_jaw = True
    before = _curves(obj, blend_data, model.names)
    _edit(obj, blend_data, model, "jaw", FRAMES[10:20], 1.0)
    _update()
    made = _curves(obj, blend_data, model.names)
    assert live.status(obj)["refused"] == ["jaw"]
    assert "refused" in live.header_text(bpy.context.scene) and "jaw" in live.header_text(bpy.context.scene)
    jaw = model.region_components["jaw"]
    assert (made[10:20, jaw[0]] != before[10:20, jaw[0]]).all()                # left as made
    others = np.setdiff1d(np.arange(len(model.names)), jaw)
    np.testing.assert_array_equal(made[:, others], before[:, others])          # not propagated
    assert live.is_live(bpy.context.scene)
    _edit(obj, blend_data, model, "left_eye", FRAMES[80:85], 1.0)
    _update()
    after = _curves(obj, blend_data, model.names)
    assert "Propagated edits of left_eye over 5 frame(s)" in live.last_live_message
    np.testing.assert_array_equal(after[:, jaw], made[:, jaw])                 # never touched
    assert live.status(obj)["refused"] == ["jaw"]
    out = run_op(bpy.ops.orthoface.resolve_refused_edit, model=obj.name, region="jaw", action='REVERT')
    assert out.finished, out
    np.testing.assert_array_equal(_curves(obj, blend_data, model.names)[:, jaw], before[:, jaw])
    _update()
    assert live.status(obj)["refused"] == []


def test_unlocking_a_refused_region_propagates_its_edit(live, projected, blend_data, run_op):
    obj = projected
    model = addon_module("operators.model").get_model(obj)
    obj.orthoface.lock_jaw = True
    before = _curves(obj, blend_data, model.names)
    _edit(obj, blend_data, model, "jaw", FRAMES[10:20], 1.0)
    _update()
    out = run_op(bpy.ops.orthoface.resolve_refused_edit, model=obj.name, region="jaw", action='UNLOCK')
    assert out.finished and not obj.orthoface.lock_jaw, out
    after = _curves(obj, blend_data, model.names)
    lower_lip = model.region_components["lower_lip"]
    assert np.abs(after[10:20, lower_lip] - before[10:20, lower_lip]).max() > 1e-3


def test_moving_a_locked_key_and_back_does_not_block_a_later_edit(live, projected, blend_data):
    obj = projected
    model = addon_module("operators.model").get_model(obj)
    obj.orthoface.lock_jaw = True
    name = model.names[model.region_components["jaw"][0]]
    fcurve = _fcurve(obj, blend_data, name)
    point = fcurve.keyframe_points[30]
    original = tuple(point.co)
    point.co = (original[0], original[1] + 0.3)
    _update()
    point.co = (original[0], original[1] + 0.3 - 0.3)         # float32 residue: not bit-identical maybe
    _update()
    assert live.status(obj)["refused"] == []
    before = _curves(obj, blend_data, model.names)
    _edit(obj, blend_data, model, "left_cheek", FRAMES[50:55], 1.0)
    _update()
    assert "Propagated edits of left_cheek over 5 frame(s)" in live.last_live_message
    after = _curves(obj, blend_data, model.names)
    assert np.abs(after[50:55] - before[50:55]).max() > 1e-3


def test_stopping_means_edits_no_longer_propagate(live, projected, blend_data, run_op):
    obj = projected
    model = addon_module("operators.model").get_model(obj)
    out = run_op(bpy.ops.orthoface.live_propagation)                # a second call stops it
    assert out.finished and not live.is_live(bpy.context.scene)
    before = _curves(obj, blend_data, model.names)
    _edit(obj, blend_data, model, "jaw", FRAMES[40:50], 1.0)
    edited = _curves(obj, blend_data, model.names)
    _update()
    np.testing.assert_array_equal(_curves(obj, blend_data, model.names), edited)
    assert not np.array_equal(edited, before)


def test_undo_and_redo_resync_the_snapshot_so_nothing_propagates_again(live, projected, blend_data):
    """Headless Blender has no undo stack: the handlers are called as undo_post / redo_post would call them,
    after the curves were put back by hand (what an undo does)."""
    obj = projected
    model = addon_module("operators.model").get_model(obj)
    before = _curves(obj, blend_data, model.names)
    name = _edit(obj, blend_data, model, "jaw", FRAMES[40:50], 1.0)
    _update()
    propagated = _curves(obj, blend_data, model.names)
    assert not np.array_equal(propagated, before)
    # "Undo": only the jaw curve goes back (an undo step may hold either side); the snapshot must follow.
    fcurve = _fcurve(obj, blend_data, name)
    blend_data.write_keys(fcurve, FRAMES, before[:, model.names.index(name)])
    live.undo_redo_resync(bpy.context.scene)
    live.last_live_message = ""
    obj.data.shape_keys.animation_data.action.update_tag()
    _update()
    assert live.last_live_message == ""
    resynced = _curves(obj, blend_data, model.names)
    np.testing.assert_array_equal(resynced[:, model.names.index(name)], before[:, model.names.index(name)])
    np.testing.assert_array_equal(resynced[:, model.region_components["lower_lip"]],
                                  propagated[:, model.region_components["lower_lip"]])   # nothing re-propagated
    # A later edit still propagates from the re-synced snapshot.
    _edit(obj, blend_data, model, "left_eye", FRAMES[5:7], 1.0)
    _update()
    assert "Propagated edits of left_eye over 2 frame(s)" in live.last_live_message


def test_a_file_load_turns_live_mode_off_and_forgets_its_state(live, projected):
    live.file_loaded()
    assert not live.is_live(bpy.context.scene) and not addon_module("operators.snapshot").states


def test_handlers_never_raise(live, projected, blend_data):
    """A damaged snapshot: the handler reports it in the status line, never a traceback."""
    obj = projected
    schema = addon_module("schema")
    del obj[schema.SNAPSHOT_KEY]
    model = addon_module("operators.model").get_model(obj)
    _edit(obj, blend_data, model, "jaw", FRAMES[1:3], 1.0)
    _update()
    assert "no projected take" in live.last_live_message


def test_the_handler_reports_a_deleted_scene_or_model_and_never_raises(live, projected, blend_data, capfd):
    """Everything the handler does is inside its guard: its frame bookkeeping on a deleted scene, a depsgraph
    it cannot read, and a model object deleted in the middle of an edit are reported, never raised."""
    gone = bpy.data.scenes.new("OrthoFace deleted scene")
    bpy.data.scenes.remove(gone)
    live.live_update(gone, bpy.context.evaluated_depsgraph_get())
    assert live.last_live_message.startswith("Live propagation failed: ReferenceError"), live.last_live_message
    live.live_update(bpy.context.scene, None)
    assert live.last_live_message.startswith("Live propagation failed: AttributeError"), live.last_live_message
    assert not live._running                 # the guard was released: later edits still propagate

    obj = projected
    model = addon_module("operators.model").get_model(obj)
    key = obj.data.shape_keys
    _edit(obj, blend_data, model, "jaw", FRAMES[1:3], 1.0)
    bpy.data.objects.remove(obj)
    _update()                                # the key's edit arrives with no model object left: nothing to do
    assert key.animation_data.action is not None
    assert "Traceback" not in capfd.readouterr().err


def test_register_twice_then_unregister_leaves_no_handler(live):
    module = live
    counts = lambda: [sum(1 for h in handlers if getattr(h, "__name__", "") == handler.__name__)  # noqa: E731
                      for handlers, handler in module._HANDLERS]
    assert counts() == [1] * len(module._HANDLERS)
    module._remove_handlers()
    for handlers, handler in module._HANDLERS:
        handlers.append(handler)
        handlers.append(handler)
    module._remove_handlers()
    assert counts() == [0] * len(module._HANDLERS)
    for handlers, handler in module._HANDLERS:       # as register() leaves them
        handlers.append(handler)
    assert counts() == [1] * len(module._HANDLERS)


def test_naturalness_warning_when_propagation_leaves_the_training_motion(live, projected, blend_data):
    obj = projected
    model = addon_module("operators.model").get_model(obj)
    _edit(obj, blend_data, model, "jaw", [60.0], 9.0)           # 9σ: far outside the take, on a slider yet
    _update()
    assert "Frame 60 is an unusual pose" in live.status(obj)["warning"]
    assert "beyond anything captured" in live.header_text(bpy.context.scene)
    _edit(obj, blend_data, model, "jaw", [60.0], -9.0)          # back toward the take: no warning
    _update()
    assert live.status(obj)["warning"] == ""


# ----------------------------------------------------------------------------------------------------------
# What the viewport shows is what bakes

@pytest.mark.parametrize("amount", [40.0, 1e4])
def test_an_edit_past_the_slider_limit_is_refused_and_propagates_nothing(projected, run_op, blend_data, amount):
    obj = projected
    model_ops = addon_module("operators.model")
    model, key = model_ops.get_model(obj), obj.data.shape_keys
    before = blend_data.read_shape_key_values(key, model.names, FRAMES)
    ranges = blend_data.key_block_ranges(key)
    name = _edit(obj, blend_data, model, "jaw", [60.0], amount)
    out = run_op(bpy.ops.orthoface.propagate_edits, model=obj.name)
    assert not out.finished
    [message] = out.messages("ERROR")
    # The first blendshape past the limit is named: the edited one, or one the propagation would fling.
    assert " would reach " in message and "at frame 60" in message and "±10 σ slider limit" in message
    assert message.split("Refused: ", 1)[1].split(" would", 1)[0] in model.names
    after = blend_data.read_shape_key_values(key, model.names, FRAMES)
    k = model.names.index(name)
    changed = np.abs(after - before) > 1e-6
    assert changed[:, k].sum() == 1 and changed.sum() == 1            # only the animator's key, as made
    for got, expected in zip(blend_data.key_block_ranges(key), ranges, strict=True):
        np.testing.assert_array_equal(got, expected)                  # sliders untouched


def test_live_refuses_an_edit_past_the_slider_limit_until_it_is_undone(live, projected, blend_data):
    obj = projected
    model = addon_module("operators.model").get_model(obj)
    key = obj.data.shape_keys
    before = blend_data.read_shape_key_values(key, model.names, FRAMES)
    name = _edit(obj, blend_data, model, "jaw", [60.0], 1e4)
    _update()
    assert "past Blender's ±10 σ slider limit" in live.status(obj)["message"] and name in live.status(obj)["message"]
    after = blend_data.read_shape_key_values(key, model.names, FRAMES)
    assert (np.abs(after - before) > 1e-6).sum() == 1                  # nothing propagated
    _edit(obj, blend_data, model, "jaw", [60.0], -1e4 + 3.0)          # a 3σ edit instead: propagates
    _update()
    assert "slider limit" not in live.status(obj)["message"] and "jaw" in live.status(obj)["message"]
    after = blend_data.read_shape_key_values(key, model.names, FRAMES)
    assert (np.abs(after - before) > 1e-6).sum() > 1


def test_an_edit_within_the_limit_widens_its_slider_so_the_viewport_and_bake_show_it(projected, run_op,
                                                                                     blend_data, take_data, schema):
    obj = projected
    model_ops = addon_module("operators.model")
    model, key = model_ops.get_model(obj), obj.data.shape_keys
    name = _edit(obj, blend_data, model, "jaw", [58.0, 59.0, 60.0, 61.0, 62.0], 8.0)
    k = model.names.index(name)
    fcurve = _fcurve(obj, blend_data, name)
    keyed = fcurve.evaluate(60.0)
    assert abs(keyed) > key.key_blocks[name].slider_max                # past the slider Project Take set
    out = run_op(bpy.ops.orthoface.propagate_edits, model=obj.name)
    assert out.finished, out
    curves = blend_data.read_shape_key_values(key, model.names, FRAMES)
    low, high = model_ops.slider_ranges(key, model.names)
    assert (np.nanmin(curves, axis=0) >= low).all() and (np.nanmax(curves, axis=0) <= high).all()
    assert high[k] <= 10.0
    bpy.context.scene.frame_set(60)
    shown = np.array([key.key_blocks[n].value for n in model.names])
    np.testing.assert_allclose(shown, curves[59], rtol=1e-6, atol=1e-6)   # the viewport shows the curves
    assert shown[k] == pytest.approx(keyed, rel=1e-6)
    assert run_op(bpy.ops.orthoface.bake_markers, model=obj.name, name="baked").finished
    plan = addon_module("operators.bake").plan_bake(bpy.context, obj.name, "again")
    assert plan.n_clamped == 0
    coll = bpy.data.collections["baked"]
    markers = take_data.take_markers(coll)
    labels = [schema.marker_label(m) for m in markers]
    baked = take_data.read_take_positions(coll, markers)
    index = [labels.index(label) for label in model.model_labels]
    np.testing.assert_allclose(baked[:, index], plan.take.positions[:, [plan.take.take.labels.index(label)
                                                                         for label in model.model_labels]],
                               atol=1e-6)


# ----------------------------------------------------------------------------------------------------------
# Never lose an edit

def test_project_and_build_again_keep_a_backup_and_restore_brings_the_edits_back(live, projected, blend_data,
                                                                                 run_op, schema):
    obj = projected
    model = addon_module("operators.model").get_model(obj)
    take = bpy.data.collections[obj[schema.MODEL_TAKE_KEY]]
    _edit(obj, blend_data, model, "jaw", FRAMES[40:50], 1.0)
    _update()
    edited = _curves(obj, blend_data, model.names)
    live.stop_live(bpy.context.scene)
    out = run_op(bpy.ops.orthoface.project_take, take=take.name, model=obj.name)
    assert out.finished
    assert any("backup" in message for message in out.messages("INFO")), out
    backups = addon_module("operators.backups")
    kept = backups.backups_of(obj)
    assert kept and not np.array_equal(_curves(obj, blend_data, model.names), edited)
    out = run_op(bpy.ops.orthoface.build_model, take=take.name, name=obj.name)
    assert out.finished and len(backups.backups_of(obj)) == 2, out
    assert run_op(bpy.ops.orthoface.project_take, take=take.name, model=obj.name).finished
    out = run_op(bpy.ops.orthoface.restore_weights_backup, model=obj.name, backup=kept[0].name)
    assert out.finished, out
    model = addon_module("operators.model").get_model(obj)
    np.testing.assert_allclose(_curves(obj, blend_data, model.names), edited, atol=1e-6)
    # Restoring kept the curves it replaced too (the rebuild left none to keep for the second projection), and
    # nothing propagates from the restored curves.
    assert len(backups.backups_of(obj)) == 3
    assert backups.backups_of(obj)[0][schema.BACKUP_REASON_KEY].startswith("before restoring")
    assert run_op(bpy.ops.orthoface.propagate_edits, model=obj.name).messages("INFO")[-1].startswith("No edits")


def test_invoke_without_a_window_toggles_like_execute(projected, run_op):
    """Headless there is no area to run the modal in: invoke toggles the mode as execute does."""
    live = addon_module("operators.live")
    out = run_op(bpy.ops.orthoface.live_propagation, 'INVOKE_DEFAULT')
    assert out.finished and live.is_live(bpy.context.scene), out
    out = run_op(bpy.ops.orthoface.live_propagation, 'INVOKE_DEFAULT')
    assert out.finished and not live.is_live(bpy.context.scene), out


def test_project_take_invoked_over_edited_curves_keeps_a_backup(projected, run_op, blend_data, schema):
    """invoke asks for confirmation in the UI (invoke_confirm; headless Blender confirms at once): the run keeps
    the edited curves as a backup and says so."""
    obj = projected
    model = addon_module("operators.model").get_model(obj)
    backups = addon_module("operators.backups")
    assert not backups.has_unprojected_edits(obj)
    _edit(obj, blend_data, model, "jaw", FRAMES[40:50], 1.0)
    assert backups.has_unprojected_edits(obj)
    edited = _curves(obj, blend_data, model.names)
    take = bpy.data.collections[obj[schema.MODEL_TAKE_KEY]]
    out = run_op(bpy.ops.orthoface.project_take, 'INVOKE_DEFAULT', take=take.name, model=obj.name)
    assert out.finished and any("Restore Weights Backup" in m for m in out.messages("INFO")), out
    kept = backups.backups_of(obj)
    assert len(kept) == 1 and not backups.has_unprojected_edits(obj)
    fcurves = blend_data.fcurve_collection(obj.data.shape_keys)
    assert fcurves is not None
    # The backup holds the edited curves.
    key = obj.data.shape_keys
    current = key.animation_data.action
    blend_data.assign_action(key, kept[0])
    np.testing.assert_allclose(_curves(obj, blend_data, model.names), edited, atol=1e-6)
    blend_data.assign_action(key, current)


def test_propagating_into_a_control_key_curve_adds_keys_and_keeps_its_handles(live, projected, blend_data):
    """A free region's curve made of a few hand-shaped Bézier keys (as a curve fit leaves): propagation keys the
    edited frames on it and leaves its own keys and handles exactly as they were."""
    obj = projected
    model = addon_module("operators.model").get_model(obj)
    lip0 = model.region_components["lower_lip"][0]
    fcurve = _fcurve(obj, blend_data, model.names[lip0])
    codes = np.full(3, blend_data.interpolation_code("BEZIER"), dtype=np.uint8)
    blend_data.write_keys(fcurve, np.array([1.0, 60.0, 120.0]), np.array([0.0, 0.5, 0.0]), codes,
                          recalc_handles=True)
    for point in fcurve.keyframe_points:
        point.handle_left_type = point.handle_right_type = 'FREE'
    fcurve.keyframe_points[1].handle_right = (70.0, 1.5)            # a hand-shaped handle
    addon_module("operators.snapshot").resync_snapshot(obj)
    shape_before = blend_data.read_key_shape(fcurve)
    played_before = np.array([fcurve.evaluate(f) for f in FRAMES[FRAMES >= 60]])
    _edit(obj, blend_data, model, "jaw", FRAMES[9:12], 1.0)          # frames 10-12, in the first segment
    _update()
    assert "Propagated edits of jaw over 3 frame(s)" in live.last_live_message
    co, _codes, handles = blend_data.read_key_shape(fcurve)
    assert len(co) == 6 and set(co[:, 0]) >= {1.0, 60.0, 120.0, 10.0, 11.0, 12.0}
    for frame, value in ((1.0, 0.0), (60.0, 0.5), (120.0, 0.0)):                # its own keys as they were
        assert co[list(co[:, 0]).index(frame), 1] == pytest.approx(value)
    # Beyond the segment that received keys, the curve is what it was: the hand-shaped handle is kept
    # (Blender adjusts only the handles facing an inserted key, to keep the shape).
    at_60 = list(co[:, 0]).index(60.0)
    np.testing.assert_allclose(handles[at_60, :2], [70.0, 1.5])
    np.testing.assert_array_equal(handles[list(co[:, 0]).index(120.0)], shape_before[2][2])
    later = FRAMES >= 60
    played = np.array([fcurve.evaluate(f) for f in FRAMES[later]])
    np.testing.assert_allclose(played, played_before, atol=1e-6)


def test_a_locked_slider_drag_is_refused_reported_and_revertable(live, projected, blend_data, run_op):
    obj = projected
    model = addon_module("operators.model").get_model(obj)
    obj.orthoface.lock_jaw = True
    bpy.context.scene.frame_set(20)
    before = _curves(obj, blend_data, model.names)
    jaw0 = model.region_components["jaw"][0]
    block = obj.data.shape_keys.key_blocks[model.names[jaw0]]
    shown = block.value
    block.value = shown + 1.0
    _update()
    assert live.status(obj)["refused"] == ["jaw"] and live.is_live(bpy.context.scene)
    np.testing.assert_array_equal(_curves(obj, blend_data, model.names), before)      # nothing keyed
    out = run_op(bpy.ops.orthoface.resolve_refused_edit, model=obj.name, region="jaw", action='REVERT')
    assert out.finished, out
    assert block.value == pytest.approx(shown, abs=1e-6)
    _update()
    assert live.status(obj)["refused"] == []


def test_panels_show_live_state_refusals_naturalness_and_backups(live, projected, blend_data, run_op, schema):
    from test_panels import draw
    obj = projected
    model = addon_module("operators.model").get_model(obj)
    bpy.context.scene.orthoface.model = obj
    weights = draw("VIEW3D_PT_orthoface_weights")
    assert ("operator", "orthoface.live_propagation") in weights
    shown = [entry[2] for entry in weights if entry[:2] == ("prop", "OrthoFaceModelSettings")]
    assert {"method", "strength", "edit_falloff"} <= set(shown)
    assert any(entry[0] == "progress" and entry[1].startswith("Unusual pose") for entry in weights)
    obj.orthoface.lock_jaw = True
    _edit(obj, blend_data, model, "jaw", FRAMES[10:12], 1.0)
    _update()
    weights = draw("VIEW3D_PT_orthoface_weights")
    assert weights.count(("operator", "orthoface.resolve_refused_edit")) == 2          # Unlock, Revert
    assert any(entry[0] == "label" and "Refused: Jaw is locked" in entry[1] for entry in weights)
    live.stop_live(bpy.context.scene)
    take = bpy.data.collections[obj[schema.MODEL_TAKE_KEY]]
    assert run_op(bpy.ops.orthoface.project_take, take=take.name, model=obj.name).finished
    assert ("operator", "orthoface.restore_weights_backup") in draw("VIEW3D_PT_orthoface_model")


# ----------------------------------------------------------------------------------------------------------
# The modal operator (issue 21): called with synthetic events, as Blender's event loop would call it

class _Area:
    """Records what the modal sets as header text (an area of a window; headless Blender has none)."""

    def __init__(self):
        self.texts = []

    def header_text_set(self, text):
        self.texts.append(text)


def _modal(live, operator_class, events, window=None):
    """Run the modal's ``invoke`` bookkeeping and then ``modal`` on ``events`` ((type, value) pairs) with a plain
    object for ``self``; returns (the results, the header texts set)."""
    from types import SimpleNamespace
    area = _Area()
    op = SimpleNamespace(_generation=live._generation, _area=area, _header=None, bl_idname=operator_class.bl_idname,
                         report=lambda *args: None)
    for name in ("_set_header", "_finish"):
        setattr(op, name, getattr(operator_class, name).__get__(op))
    context = SimpleNamespace(scene=bpy.context.scene, screen=None, window=window)
    op._set_header(live.header_text(bpy.context.scene))
    results = [operator_class.modal(op, context, SimpleNamespace(type=kind, value=value)) for kind, value in events]
    return results, area.texts


def test_the_modal_passes_right_click_through_and_stops_on_esc(live, projected):
    operator_class = bpy.types.ORTHOFACE_OT_live_propagation
    moves = [("MOUSEMOVE", 'NOTHING')] * 5
    results, texts = _modal(live, operator_class, moves + [("RIGHTMOUSE", 'PRESS'), ("RIGHTMOUSE", 'RELEASE')]
                            + moves + [("ESC", 'RELEASE')])
    assert results == [{'PASS_THROUGH'}] * len(results)
    assert live.is_live(bpy.context.scene)                               # right-click never stops it
    assert texts == [live.HEADER_ON]                                      # set once: its text never changed
    results, texts = _modal(live, operator_class, [("MOUSEMOVE", 'NOTHING'), ("ESC", 'PRESS')])
    assert results == [{'PASS_THROUGH'}, {'CANCELLED'}]
    assert not live.is_live(bpy.context.scene) and texts == [live.HEADER_ON, None]


def test_an_esc_that_cancels_another_modal_tool_does_not_stop_live_mode(live, projected):
    from types import SimpleNamespace
    window = SimpleNamespace(modal_operators=[SimpleNamespace(bl_idname="TRANSFORM_OT_translate")])
    results, _ = _modal(live, bpy.types.ORTHOFACE_OT_live_propagation, [("ESC", 'PRESS')], window=window)
    assert results == [{'PASS_THROUGH'}] and live.is_live(bpy.context.scene)


def test_the_header_follows_a_refusal_and_is_set_only_when_it_changes(live, projected, blend_data):
    obj = projected
    model = addon_module("operators.model").get_model(obj)
    operator_class = bpy.types.ORTHOFACE_OT_live_propagation
    from types import SimpleNamespace
    area = _Area()
    op = SimpleNamespace(_generation=live._generation, _area=area, _header=None, bl_idname=operator_class.bl_idname,
                         report=lambda *args: None)
    op._set_header = operator_class._set_header.__get__(op)
    op._finish = operator_class._finish.__get__(op)
    context = SimpleNamespace(scene=bpy.context.scene, screen=None, window=None)
    move = SimpleNamespace(type="MOUSEMOVE", value='NOTHING')
    operator_class.modal(op, context, move)
    obj.orthoface.lock_jaw = True
    _edit(obj, blend_data, model, "jaw", FRAMES[10:12], 1.0)
    _update()
    for _ in range(3):
        operator_class.modal(op, context, move)
    assert len(area.texts) == 2 and "refused" in area.texts[-1]


def test_an_edit_made_by_a_script_is_found_and_propagated(live, projected, blend_data):
    """Keys set through RNA with nothing selected (as a script does): found on the update they cause."""
    obj = projected
    model = addon_module("operators.model").get_model(obj)
    name = model.names[model.region_components["jaw"][0]]
    fcurve = _fcurve(obj, blend_data, name)
    for point in fcurve.keyframe_points:
        point.select_control_point = False
    before = _curves(obj, blend_data, model.names)
    fcurve.keyframe_points[30].co.y += 0.9
    _update()
    assert "Propagated edits of jaw over 1 frame(s)" in live.last_live_message, live.last_live_message
    after = _curves(obj, blend_data, model.names)
    moved = np.flatnonzero((after != before).any(axis=1))
    np.testing.assert_array_equal(moved, [30])


def test_after_an_undo_or_redo_a_refused_edit_stays_revertable_or_is_no_longer_offered(live, projected, blend_data,
                                                                                        run_op):
    """Issue 23: Revert to Snapshot after an undo or redo reverted 0 frames while the panel kept offering it."""
    from test_panels import draw
    obj = projected
    model = addon_module("operators.model").get_model(obj)
    bpy.context.scene.orthoface.model = obj
    obj.orthoface.lock_jaw = True
    before = _curves(obj, blend_data, model.names)
    name = _edit(obj, blend_data, model, "jaw", FRAMES[10:14], 1.0)
    _update()
    assert live.status(obj)["refused"] == ["jaw"]
    # A redo that brings the refused edit back (the curves keep it): still refused, and Revert reverts it.
    live.undo_redo_resync(bpy.context.scene)
    assert live.status(obj)["refused"] == ["jaw"]
    out = run_op(bpy.ops.orthoface.resolve_refused_edit, model=obj.name, region="jaw", action='REVERT')
    assert out.finished and "Reverted jaw on 4 frame(s)" in out.messages("INFO")[-1], out
    np.testing.assert_array_equal(_curves(obj, blend_data, model.names), before)
    # An undo that takes the refused edit back: the refusal is no longer offered.
    _edit(obj, blend_data, model, "jaw", FRAMES[20:22], 1.0)
    _update()
    assert live.status(obj)["refused"] == ["jaw"]
    blend_data.write_keys(_fcurve(obj, blend_data, name), FRAMES, before[:, model.names.index(name)])
    live.undo_redo_resync(bpy.context.scene)
    assert live.status(obj)["refused"] == []
    assert ("operator", "orthoface.resolve_refused_edit") not in draw("VIEW3D_PT_orthoface_weights")


def test_without_the_memory_view_edits_are_read_through_rna_and_propagate_the_same(live, projected, blend_data):
    """operators/blend_data/key_memory.py checks Blender's key layout once a session and turns its views off if it
    does not match: live mode then reads the curves through foreach_get, with the same result."""
    key_memory = blend_data.key_memory
    obj = projected
    model = addon_module("operators.model").get_model(obj)
    assert key_memory.records(_fcurve(obj, blend_data, model.names[0])) is not None      # the layout check passed
    saved = key_memory._verified
    key_memory._verified = False
    try:
        assert key_memory.records(_fcurve(obj, blend_data, model.names[0])) is None
        before = _curves(obj, blend_data, model.names)
        _edit(obj, blend_data, model, "jaw", FRAMES[30:33], 1.0)
        _update()
        assert "Propagated edits of jaw over 3 frame(s)" in live.last_live_message, live.last_live_message
        after = _curves(obj, blend_data, model.names)
        np.testing.assert_array_equal(np.flatnonzero((after != before).any(axis=1)), np.arange(30, 33))
    finally:
        key_memory._verified = saved
