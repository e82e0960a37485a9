"""Issue 23's failures, one regression test each, with the repro as the issue describes it: what the viewport plays
is what bakes (or a refusal naming the cause), a locked region never moves, non-finite values never travel, stale
projections are refused, identity survives a rename, files get the umask.

The ground truth for "what the viewport plays" is Blender's own evaluation: the model object's evaluated mesh on
each frame (``scene.frame_set`` + ``evaluated_get``), whose vertices are the model's reconstruction of the weights
as played (NLA, modifiers, mutes, sliders and all)."""

import math
import os

import bpy
import numpy as np
import pytest
from conftest import import_and_project, scene_state

from cli.headless import addon_module

FRAMES = np.arange(1, 61, dtype=float)
TOLERANCE_M = 1e-5          # 0.01 mm: float32 keys on positions of about 0.1 m


@pytest.fixture
def demo_path(core, tmp_path):
    take = core.synth.demo_take(seconds=1.0, rate=60.0, seed=2)
    path = tmp_path / "demo.csv"
    core.mocap.write(take, str(path))
    return path


@pytest.fixture
def projected(scene, run_op, demo_path):
    return import_and_project(run_op, demo_path)


@pytest.fixture
def live():
    module = addon_module("operators.live")
    assert bpy.ops.orthoface.live_propagation() == {'FINISHED'}
    yield module
    if module.is_live(bpy.context.scene):
        module.stop_live(bpy.context.scene)


def _model(obj):
    return addon_module("operators.model").get_model(obj)


def _curves(obj, blend_data, names):
    return blend_data.read_shape_key_values(obj.data.shape_keys, names, FRAMES)


def _fcurve(obj, blend_data, name):
    return blend_data.find_fcurve(obj.data.shape_keys, blend_data.shape_key_data_path(name))


def _component(model, region, k=0):
    return model.names[model.region_components[region][k]]


def _shift_keys(fcurve, frames, amount):
    for point in fcurve.keyframe_points:
        if point.co[0] in frames:
            point.co = (point.co[0], point.co[1] + amount)


def _evaluated_vertices(obj, frames) -> np.ndarray:
    """(F, V, 3) the model object's evaluated mesh on ``frames``: what the viewport plays."""
    scene = bpy.context.scene
    out = []
    for frame in frames:
        scene.frame_set(int(frame))
        evaluated = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
        mesh = evaluated.to_mesh()
        co = np.empty(3 * len(mesh.vertices), np.float32)
        mesh.vertices.foreach_get("co", co)
        evaluated.to_mesh_clear()
        out.append(co.reshape(-1, 3))
    return np.array(out, np.float64)


def _bake_minus_residual(obj, coll_name, take_data, blend_data):
    """(F, V, 3) the baked take's modelled markers minus the projection's residual: the bake's reconstruction."""
    model = _model(obj)
    baked = bpy.data.collections[coll_name]
    markers = take_data.take_markers(baked)
    labels = [m.get("orthoface_label") for m in markers]
    positions = take_data.read_take_positions(baked, markers, FRAMES)
    residual = blend_data.load_arrays(obj, "orthoface_projection")["residual"]
    return positions[:, [labels.index(label) for label in model.model_labels]] - residual


def _assert_bake_is_playback(obj, run_op, take_data, blend_data, name):
    out = run_op(bpy.ops.orthoface.bake_markers, model=obj.name, name=name)
    assert out.finished, out
    played = _evaluated_vertices(obj, FRAMES)
    np.testing.assert_allclose(_bake_minus_residual(obj, name, take_data, blend_data), played, atol=TOLERANCE_M)
    return out


# ----------------------------------------------------------------------------------------------------------
# A locked region moves: Alt+D

def _linked_duplicate(obj):
    duplicate = obj.copy()                       # Alt+D: a new object, the same mesh and shape keys
    bpy.context.scene.collection.objects.link(duplicate)
    assert duplicate.data.shape_keys == obj.data.shape_keys
    return duplicate


def test_alt_d_duplicate_with_other_locks_refuses_live_edits_and_the_locked_forehead_stays(projected, live,
                                                                                          blend_data):
    _, obj = projected
    model = _model(obj)
    duplicate = _linked_duplicate(obj)
    obj.orthoface.lock_forehead = True           # the duplicate locks nothing
    before = _curves(obj, blend_data, model.names)
    _shift_keys(_fcurve(obj, blend_data, _component(model, "jaw")), FRAMES[20:30], 1.0)
    bpy.context.view_layer.update()
    after = _curves(obj, blend_data, model.names)
    forehead = model.region_components["forehead"]
    np.testing.assert_array_equal(after[:, forehead], before[:, forehead])
    others = [c for c in range(model.n_components) if c != model.region_components["jaw"][0]]
    np.testing.assert_array_equal(after[:, others], before[:, others])        # nothing propagated at all
    message = live.status(obj)["message"]
    assert "share one set of shape keys" in message and duplicate.name in message and "Make Single User" in message


def test_alt_d_duplicate_with_the_same_locks_propagates_and_the_lock_holds(projected, live, blend_data):
    _, obj = projected
    model = _model(obj)
    duplicate = _linked_duplicate(obj)
    obj.orthoface.lock_forehead = duplicate.orthoface.lock_forehead = True
    before = _curves(obj, blend_data, model.names)
    _shift_keys(_fcurve(obj, blend_data, _component(model, "jaw")), FRAMES[20:30], 1.0)
    bpy.context.view_layer.update()
    after = _curves(obj, blend_data, model.names)
    forehead = model.region_components["forehead"]
    np.testing.assert_array_equal(after[:, forehead], before[:, forehead])
    assert np.abs(after[20:30, model.region_components["lower_lip"]]
                  - before[20:30, model.region_components["lower_lip"]]).max() > 1e-3


def test_alt_d_duplicate_with_other_locks_refuses_the_propagate_button(projected, run_op, blend_data):
    _, obj = projected
    model = _model(obj)
    _linked_duplicate(obj).orthoface.lock_jaw = True
    _shift_keys(_fcurve(obj, blend_data, _component(model, "lower_lip")), FRAMES[5:9], 0.5)
    before = _curves(obj, blend_data, model.names)
    out = run_op(bpy.ops.orthoface.propagate_edits, model=obj.name)
    assert not out.finished and "share one set of shape keys" in out.messages("ERROR")[0]
    np.testing.assert_array_equal(_curves(obj, blend_data, model.names), before)


# ----------------------------------------------------------------------------------------------------------
# Non-finite values never travel

def _set_key(fcurve, frame, value):
    for point in fcurve.keyframe_points:
        if point.co[0] == frame:
            point.co = (frame, value)
            return
    raise AssertionError(f"no key on frame {frame}")


def test_one_nan_key_with_live_on_is_refused_naming_curve_and_frame_and_the_snapshot_stays_sound(
        projected, live, run_op, blend_data, take_data, tmp_path):
    _, obj = projected
    model = _model(obj)
    jaw = _component(model, "jaw")
    before = _curves(obj, blend_data, model.names)
    snapshot = blend_data.load_arrays(obj, "orthoface_weights_snapshot")["weights"].copy()
    _set_key(_fcurve(obj, blend_data, jaw), 25.0, math.nan)          # a script writes one NaN key
    bpy.context.view_layer.update()
    message = live.status(obj)["message"]
    assert f"'{jaw}' is NaN on frame 25" in message
    after = _curves(obj, blend_data, model.names)
    jaw_column = model.names.index(jaw)
    others = [c for c in range(model.n_components) if c != jaw_column]
    np.testing.assert_array_equal(after[:, others], before[:, others])       # the NaN spread nowhere
    stored = addon_module("operators.model").checked_stored(     # not "damaged: rebuild it"
        obj, "orthoface_weights_snapshot", addon_module("core.storage").check_snapshot, model)
    np.testing.assert_array_equal(stored["weights"], snapshot)
    live.stop_live(bpy.context.scene)
    state = scene_state()
    bake = run_op(bpy.ops.orthoface.bake_markers, model=obj.name)
    assert not bake.finished and f"'{jaw}' is NaN on frame 25" in bake.messages("ERROR")[0]
    propagate = run_op(bpy.ops.orthoface.propagate_edits, model=obj.name)
    assert not propagate.finished and f"'{jaw}' is NaN on frame 25" in propagate.messages("ERROR")[0]
    assert scene_state() == state


@pytest.mark.parametrize("value", [math.inf, -math.inf])
def test_an_infinite_key_is_held_at_the_float_limit_and_bakes_as_the_viewport_plays_it(projected, run_op, blend_data,
                                                                                      take_data, value):
    """Blender stores an Inf written to a key as ±FLT_MAX; the slider shows it clamped, and so does the bake (with
    a warning): an Inf never reaches a file."""
    _, obj = projected
    model = _model(obj)
    fcurve = _fcurve(obj, blend_data, _component(model, "jaw"))
    _set_key(fcurve, 12.0, value)
    assert np.isfinite(blend_data.read_fcurve_keys(fcurve)[1]).all()
    out = _assert_bake_is_playback(obj, run_op, take_data, blend_data, "clamped")
    assert "past their shape key's slider range: baked clamped" in out.messages("WARNING")[0]


def test_a_nan_slider_value_with_live_on_is_refused_and_nothing_is_keyed(projected, live, blend_data):
    _, obj = projected
    model = _model(obj)
    bpy.context.scene.frame_set(30)
    before = _curves(obj, blend_data, model.names)
    obj.data.shape_keys.key_blocks[_component(model, "jaw")].value = math.nan
    bpy.context.view_layer.update()
    assert f"'{_component(model, 'jaw')}' is NaN on frame 30" in live.status(obj)["message"]
    np.testing.assert_array_equal(_curves(obj, blend_data, model.names), before)


def test_export_refuses_a_nan_marker_key_naming_marker_and_frame_and_writes_nothing(projected, run_op, blend_data,
                                                                                  take_data, tmp_path):
    coll, _ = projected
    marker = take_data.take_markers(coll)[3]
    fcurve = [f for f in blend_data.fcurve_collection(marker) if f.data_path == "location"][1]
    _set_key(fcurve, 7.0, math.nan)
    path = tmp_path / "out.c3d"
    out = run_op(bpy.ops.export_anim.facial_mocap, take=coll.name, filepath=str(path))
    label = marker["orthoface_label"]
    assert not out.finished and f"'{label} location[1]' is NaN on frame 7" in out.messages("ERROR")[0]
    assert not path.exists()


# ----------------------------------------------------------------------------------------------------------
# What plays is what bakes: NLA, modifiers, mutes

def _push_down(obj):
    """The NLA editor's Push Down: the weights action becomes a strip, no action stays active."""
    anim_data = obj.data.shape_keys.animation_data
    action = anim_data.action
    track = anim_data.nla_tracks.new()
    track.strips.new(action.name, int(FRAMES[0]), action)
    anim_data.action = None
    return action


def test_nla_push_down_then_bake_is_refused_naming_the_strip_and_how_to_proceed(projected, run_op):
    _, obj = projected
    _push_down(obj)
    state = scene_state()
    out = run_op(bpy.ops.orthoface.bake_markers, model=obj.name)
    assert not out.finished
    message = out.messages("ERROR")[0]
    assert "play from NLA strip" in message and "bake the NLA first" in message and "active action" in message
    assert scene_state() == state


def test_nla_push_down_then_propagate_names_the_nla_not_a_lock(projected, run_op, blend_data):
    _, obj = projected
    obj.orthoface.lock_forehead = True
    _push_down(obj)
    out = run_op(bpy.ops.orthoface.propagate_edits, model=obj.name)
    assert not out.finished
    assert "NLA strip" in out.messages("ERROR")[0] and "locked" not in out.messages("ERROR")[0]


def test_nla_push_down_then_a_slider_drag_with_live_on_creates_no_action(projected, live, blend_data):
    _, obj = projected
    model = _model(obj)
    action = _push_down(obj)
    actions = sorted(a.name for a in bpy.data.actions)
    bpy.context.scene.frame_set(20)
    block = obj.data.shape_keys.key_blocks[_component(model, "jaw")]
    block.value = block.value + 1.0
    bpy.context.view_layer.update()
    anim_data = obj.data.shape_keys.animation_data
    assert anim_data.action is None and sorted(a.name for a in bpy.data.actions) == actions
    assert anim_data.nla_tracks[0].strips[0].action == action
    assert "NLA strip" in live.status(obj)["message"]


def test_an_action_over_an_nla_strip_is_refused_by_bake(projected, run_op):
    _, obj = projected
    anim_data = obj.data.shape_keys.animation_data
    track = anim_data.nla_tracks.new()
    track.strips.new("under", 1, anim_data.action.copy())
    out = run_op(bpy.ops.orthoface.bake_markers, model=obj.name)
    assert not out.finished and "under its active action" in out.messages("ERROR")[0]
    track.mute = True                                      # a muted track plays nothing: the bake is playback
    out = run_op(bpy.ops.orthoface.bake_markers, model=obj.name)
    assert out.finished, out


def test_an_additive_generator_modifier_bakes_as_the_viewport_plays_it(projected, run_op, take_data, blend_data):
    _, obj = projected
    model = _model(obj)
    fcurve = _fcurve(obj, blend_data, _component(model, "jaw"))
    modifier = fcurve.modifiers.new('GENERATOR')
    modifier.use_additive = True
    modifier.coefficients = (0.8, 0.02)                 # + 0.8 + 0.02 * frame (σ)
    _assert_bake_is_playback(obj, run_op, take_data, blend_data, "with modifier")
    out = run_op(bpy.ops.orthoface.propagate_edits, model=obj.name)  # edits move keys: refused, and says why
    assert not out.finished and "F-curve modifiers (Generator)" in out.messages("ERROR")[0]


def test_a_muted_shape_key_bakes_as_the_viewport_plays_it(projected, run_op, take_data, blend_data):
    _, obj = projected
    model = _model(obj)
    obj.data.shape_keys.key_blocks[_component(model, "jaw")].mute = True
    _assert_bake_is_playback(obj, run_op, take_data, blend_data, "muted key")
    out = run_op(bpy.ops.orthoface.propagate_edits, model=obj.name)
    assert not out.finished and "is muted" in out.messages("ERROR")[0]


def test_a_muted_fcurve_bakes_as_the_viewport_plays_it(projected, run_op, take_data, blend_data):
    _, obj = projected
    model = _model(obj)
    bpy.context.scene.frame_set(10)
    _fcurve(obj, blend_data, _component(model, "jaw")).mute = True    # the slider holds its frame-10 value
    _assert_bake_is_playback(obj, run_op, take_data, blend_data, "muted curve")


def test_a_driver_on_a_weight_is_refused_by_bake(projected, run_op):
    _, obj = projected
    model = _model(obj)
    obj.data.shape_keys.key_blocks[_component(model, "jaw")].driver_add("value").driver.expression = "0.5"
    out = run_op(bpy.ops.orthoface.bake_markers, model=obj.name)
    assert not out.finished and "driven by a driver" in out.messages("ERROR")[0]


def test_a_plain_projection_bakes_as_the_viewport_plays_it(projected, run_op, take_data, blend_data):
    _assert_bake_is_playback(projected[1], run_op, take_data, blend_data, "plain")


# ----------------------------------------------------------------------------------------------------------
# Stale derived data: head motion removed after projecting

def test_remove_head_motion_after_project_take_refuses_the_bake_until_projected_again(
        projected, run_op, take_data, core, demo_path, tmp_path):
    coll, obj = projected
    assert run_op(bpy.ops.orthoface.stabilize_head, take=coll.name).finished
    state = scene_state()
    out = run_op(bpy.ops.orthoface.bake_markers, model=obj.name)
    assert not out.finished
    message = out.messages("ERROR")[0]
    assert f"take '{coll.name}' changed since it was projected" in message and "head motion was removed" in message
    assert "Project the take again" in message
    assert scene_state() == state
    # As the refusal says: project again, bake, export with the head motion put back: the original file.
    assert run_op(bpy.ops.orthoface.project_take, take=coll.name, model=obj.name).finished
    assert run_op(bpy.ops.orthoface.bake_markers, model=obj.name, name="rebaked").finished
    path = tmp_path / "rebaked.c3d"
    assert run_op(bpy.ops.export_anim.facial_mocap, take="rebaked", filepath=str(path),
                  restore_head_motion=True).finished
    original, exported = core.mocap.read(str(demo_path)), core.mocap.read(str(path))
    columns = [exported.labels.index(label) for label in original.labels]
    assert np.nanmax(np.abs(exported.positions[:, columns] - original.positions)) < 1e-4     # 0.1 mm


def test_a_marker_deleted_after_project_take_refuses_the_bake(projected, run_op, take_data):
    coll, obj = projected
    marker = take_data.take_markers(coll)[-1]
    label = marker["orthoface_label"]
    bpy.data.objects.remove(marker)
    out = run_op(bpy.ops.orthoface.bake_markers, model=obj.name)
    assert not out.finished and f"removed '{label}'" in out.messages("ERROR")[0]


# ----------------------------------------------------------------------------------------------------------
# Tracebacks from ordinary actions

def test_project_take_with_a_marker_linked_twice_is_a_clean_refusal(projected, run_op, demo_path, take_data):
    coll, obj = projected
    out = run_op(bpy.ops.import_anim.facial_mocap, filepath=str(demo_path))      # the same take again
    assert out.finished, out
    other = [c for c in bpy.data.collections if c.name.startswith("demo.")][0]
    coll.objects.link(take_data.take_markers(other)[0])                  # Ctrl+L into the first take
    state = scene_state()
    out = run_op(bpy.ops.orthoface.project_take, take=coll.name, model=obj.name)
    assert not out.finished, out
    assert "duplicate marker labels" in out.messages("ERROR")[0] and "Traceback" not in str(out.reports)
    assert scene_state() == state
    build = run_op(bpy.ops.orthoface.build_model, take=coll.name, name="again")          # as Build and Export
    export = run_op(bpy.ops.export_anim.facial_mocap, take=coll.name, filepath=str(demo_path.with_suffix(".c3d")))
    for out in (build, export):
        assert not out.finished and "duplicate marker label" in out.messages("ERROR")[0], out
    assert scene_state() == state


def test_build_names_a_marker_missing_in_every_frame(scene, run_op, core, tmp_path):
    take = core.synth.demo_take(seconds=1.0, rate=60.0, seed=2)
    label = "mouth_corner_left" if "mouth_corner_left" in take.labels else take.labels[-1]
    take.positions[:, take.labels.index(label)] = np.nan
    path = tmp_path / "missing.csv"
    core.mocap.write(take, str(path))
    assert run_op(bpy.ops.import_anim.facial_mocap, filepath=str(path)).finished
    assert run_op(bpy.ops.orthoface.auto_regions, take="missing").finished
    marker = next(o for o in bpy.data.collections["missing"].objects if o.get("orthoface_label") == label)
    if not marker.get("orthoface_region"):
        marker["orthoface_region"] = "jaw"
    for skip_gaps in (False, True):
        out = run_op(bpy.ops.orthoface.build_model, take="missing", skip_gaps=skip_gaps)
        assert not out.finished and f"'{label}'" in out.messages("ERROR")[0], out
        assert "no sample in any frame" in out.messages("ERROR")[0]


# ----------------------------------------------------------------------------------------------------------
# Promises that quietly lapse: renames, file modes

def test_renaming_the_model_keeps_its_backups_and_restore_works(projected, run_op, blend_data):
    coll, obj = projected
    assert run_op(bpy.ops.orthoface.project_take, take=coll.name, model=obj.name).finished    # keeps a backup
    backups = addon_module("operators.backups")
    assert len(backups.backups_of(obj)) == 1
    obj.name = "Renamed Model"
    assert len(backups.backups_of(obj)) == 1
    out = run_op(bpy.ops.orthoface.restore_weights_backup, model=obj.name)
    assert out.finished, out


def test_renaming_the_model_keeps_its_bound_face(projected, run_op):
    _, obj = projected
    out = run_op(bpy.ops.orthoface.bind_face_mesh, model=obj.name)
    assert out.finished, out
    preview = addon_module("operators.bind")
    faces = preview.bound_faces(obj)
    assert len(faces) == 1
    obj.name = "Renamed Model"
    assert preview.bound_faces(obj) == faces


def test_a_rebuild_keeps_the_model_id(projected, run_op, schema):
    coll, obj = projected
    identity = schema.model_id(obj)
    assert identity
    assert run_op(bpy.ops.orthoface.build_model, take=coll.name, name=obj.name).finished
    assert schema.model_id(obj) == identity


@pytest.mark.parametrize("ext", [".c3d", ".trc", ".csv"])
def test_exports_get_the_users_umask(projected, run_op, tmp_path, ext):
    coll, _ = projected
    previous = os.umask(0o027)
    try:
        path = tmp_path / f"out{ext}"
        assert run_op(bpy.ops.export_anim.facial_mocap, take=coll.name, filepath=str(path)).finished
        assert (path.stat().st_mode & 0o777) == 0o640
    finally:
        os.umask(previous)


def test_fit_curves_refuses_a_nan_key_and_an_nla_push_down(projected, run_op, blend_data):
    _, obj = projected
    model = _model(obj)
    jaw = _component(model, "jaw")
    _set_key(_fcurve(obj, blend_data, jaw), 9.0, math.nan)
    state = scene_state()
    out = run_op(bpy.ops.orthoface.fit_curves, model=obj.name)
    assert not out.finished and f"'{jaw}' is NaN on frame 9" in out.messages("ERROR")[0]
    assert scene_state() == state
    _set_key(_fcurve(obj, blend_data, jaw), 9.0, 0.0)
    _push_down(obj)
    out = run_op(bpy.ops.orthoface.fit_curves, model=obj.name)
    assert not out.finished and "NLA strip" in out.messages("ERROR")[0]


def test_a_renamed_take_is_still_the_projected_one(projected, run_op, take_data, tmp_path):
    """By its stored id: the bake copies its regions, Remove Head Motion after projecting is still refused, and the
    report finds it."""
    coll, obj = projected
    coll.name = "renamed take"
    out = run_op(bpy.ops.orthoface.bake_markers, model=obj.name, name="after rename")
    assert out.finished, out
    baked = take_data.take_markers(bpy.data.collections["after rename"])
    assert any(marker.get("orthoface_region") for marker in baked)
    assert run_op(bpy.ops.orthoface.stabilize_head, take=coll.name).finished
    out = run_op(bpy.ops.orthoface.bake_markers, model=obj.name)
    assert not out.finished and "take 'renamed take' changed since it was projected" in out.messages("ERROR")[0]
    out = run_op(bpy.ops.orthoface.write_report, model=obj.name, directory=str(tmp_path / "report"))
    assert out.finished, out
