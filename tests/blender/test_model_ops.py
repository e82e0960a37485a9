"""Build / project / bake of the blendshape face model through the real operators, headless Blender, no mocks."""

import sys

import bpy
import numpy as np
import pytest
from conftest import animface_path, scene_state

TOL = 1e-6          # metres


@pytest.fixture
def model_ops(addon):
    return sys.modules[addon.__name__ + ".operators.model"]


def full_state():
    state = scene_state()
    state["meshes"] = sorted(m.name for m in bpy.data.meshes)
    state["keys"] = sorted(k.name for k in bpy.data.shape_keys)
    state["props"] = sorted((o.name, tuple(sorted(o.keys()))) for o in bpy.data.objects)
    return state


def import_demo(run_op, core, tmp_path, name="demo", seconds=2.0, rate=60.0, transform=None):
    take = core.synth.demo_take(seconds=seconds, rate=rate)
    if transform is not None:
        take = transform(take)
    path = tmp_path / f"{name}.c3d"
    core.mocap.write(take, str(path))
    out = run_op(bpy.ops.import_anim.facial_mocap, filepath=str(path))
    assert out.finished, out
    return take, bpy.data.collections[name]


@pytest.fixture
def demo(scene, run_op, core, tmp_path):
    take, coll = import_demo(run_op, core, tmp_path)
    assert run_op(bpy.ops.orthoface.auto_regions, take=coll.name).finished
    return take, coll


def blender_positions(take_data, schema, coll):
    markers = take_data.take_markers(coll)
    return [schema.marker_label(m) for m in markers], take_data.read_take_positions(coll, markers)


def build_and_project(run_op, coll, **build):
    out = run_op(bpy.ops.orthoface.build_model, take=coll.name, **build)
    assert out.finished, out
    obj = bpy.data.objects[f"{coll.name} Model"]
    out = run_op(bpy.ops.orthoface.project_take, take=coll.name, model=obj.name)
    assert out.finished, out
    return obj


def evaluated_values(obj, names, frame):
    bpy.context.scene.frame_set(int(frame))
    blocks = obj.data.shape_keys.key_blocks
    return np.array([blocks[name].value for name in names])


def check_values_follow_projection(obj, model, labels, positions, frames):
    weights = model.project(positions, labels)
    for i in (0, len(frames) // 3, len(frames) - 1):
        values = evaluated_values(obj, model.names, frames[i])
        expected = weights[i] / model.standard_deviations
        np.testing.assert_allclose(values, expected, rtol=1e-5, atol=1e-5)


# ----------------------------------------------------------------------------------------------------------
# Full pipeline on the demo take

def test_build_model_object(demo, run_op, model_ops, take_data, core, blend_data, schema):
    take, coll = demo
    out = run_op(bpy.ops.orthoface.build_model, take=coll.name, leaf_components=3, mid_components=10,
                 root_components=20)
    assert out.finished, out
    obj = bpy.data.objects[f"{coll.name} Model"]
    assert schema.is_model_object(obj) and bpy.context.scene.orthoface.model == obj
    model = model_ops.get_model(obj)
    labels, positions = blender_positions(take_data, schema, coll)
    reference = core.model.OrthoBlendshapeModel.fit(positions, labels, take.regions)
    core.sliders.orient(reference, core.axes.BLENDER_UP, core.axes.BLENDER_FORWARD)   # build orients the sliders
    assert model.names == reference.names and len(model.names) == 30
    np.testing.assert_allclose(model.basis, reference.basis, atol=1e-9)
    mesh = obj.data
    assert len(mesh.vertices) == len(model.model_labels) == 86
    assert len(mesh.polygons) > 100 and all(len(p.vertices) == 3 for p in mesh.polygons)
    blocks = mesh.shape_keys.key_blocks
    assert [b.name for b in blocks] == ["Basis"] + model.names
    mean = model.mean.reshape(-1, 3)
    np.testing.assert_allclose(blend_data.vertex_positions(mesh), mean, atol=TOL)
    sigma = model.standard_deviations
    for k, name in enumerate(model.names):
        co = blend_data.shape_key_coordinates(blocks[name])
        np.testing.assert_allclose(co, mean + sigma[k] * model.basis[k].reshape(-1, 3), atol=TOL)
        assert blocks[name].slider_min <= -4 and blocks[name].slider_max >= 4
    # slider 1.0 is one σ: the one conversion function
    w = np.arange(len(sigma), dtype=float)
    np.testing.assert_allclose(model.weights_to_values(w), w / sigma)
    np.testing.assert_allclose(model.values_to_weights(model.weights_to_values(w)), w)
    assert "variance kept" in out.messages("INFO")[-1]


def test_model_cache_and_storage(demo, run_op, model_ops, core, schema, blend_data):
    take, coll = demo
    assert run_op(bpy.ops.orthoface.build_model, take=coll.name).finished
    obj = bpy.data.objects[f"{coll.name} Model"]
    model = model_ops.get_model(obj)
    assert model_ops.get_model(obj) is model                         # cached by session UID
    model_ops.forget_model(obj)
    decoded = model_ops.get_model(obj)                               # decoded from the ID properties
    assert decoded is not model
    stored = blend_data.load_arrays(obj, schema.MODEL_KEY)
    for key, value in model.to_dict().items():
        if np.asarray(value).dtype.kind in "US":
            assert [str(s) for s in np.ravel(stored[key])] == [str(s) for s in np.ravel(value)]
        else:
            np.testing.assert_array_equal(stored[key], value)
    np.testing.assert_array_equal(decoded.basis, model.basis)
    assert decoded.names == model.names and decoded.regions == model.regions
    # The change statistics' span, at the take's rate, survives the ID properties (not an "older version" model).
    assert decoded.fit_rate == model.fit_rate == take.rate
    assert decoded.change_lag_frames == core.model.lag_frames_for(take.rate) and decoded.statistics_note is None
    np.testing.assert_array_equal(decoded.weight_noise_covariance, model.weight_noise_covariance)


def test_project_keys_and_evaluation(demo, run_op, model_ops, take_data, blend_data, schema):
    _, coll = demo
    obj = build_and_project(run_op, coll)
    model = model_ops.get_model(obj)
    key = obj.data.shape_keys
    fcurves = blend_data.fcurve_collection(key)
    labels, positions = blender_positions(take_data, schema, coll)
    frames = take_data.take_sample_frames(coll)
    assert len(fcurves) == len(model.names)
    for name in model.names:
        fc = fcurves.find(f'key_blocks["{name}"].value')
        assert fc is not None and fc.group.name == name.rsplit(".", 1)[0]
        key_frames, _ = blend_data.read_fcurve_keys(fc)
        np.testing.assert_array_equal(key_frames, frames)           # one key per frame
    check_values_follow_projection(obj, model, labels, positions, frames)


def test_mesh_follows_the_capture(demo, run_op, model_ops, take_data, schema):
    _, coll = demo
    obj = build_and_project(run_op, coll)
    model = model_ops.get_model(obj)
    labels, positions = blender_positions(take_data, schema, coll)
    frame = 30
    bpy.context.scene.frame_set(frame)
    evaluated = obj.evaluated_get(bpy.context.evaluated_depsgraph_get()).data
    co = np.array([v.co[:] for v in evaluated.vertices])
    index = [labels.index(label) for label in model.model_labels]
    reconstruction = model.reconstruct(model.project(positions[frame - 1], labels))
    np.testing.assert_allclose(co, reconstruction, atol=1e-5)
    # 30 components of a ~9-driver face keep the capture to within sensor noise
    assert np.abs(co - positions[frame - 1, index]).max() < 1e-3


def test_bake_unedited_gives_the_original(demo, run_op, model_ops, take_data, tmp_path, core, schema):
    _, coll = demo
    obj = build_and_project(run_op, coll)
    out = run_op(bpy.ops.orthoface.bake_markers, model=obj.name, name="baked")
    assert out.finished, out
    baked = bpy.data.collections["baked"]
    assert schema.is_take(baked) and bpy.context.scene.orthoface.take == coll.name
    original, result = take_data.collection_to_take(coll), take_data.collection_to_take(baked)
    assert result.labels == original.labels and result.rate == original.rate
    assert np.abs(result.positions - original.positions).max() <= TOL
    # region assignments carry over; the exporter accepts the baked take
    assert [m.get("orthoface_region") for m in take_data.take_markers(baked)] == \
        [m.get("orthoface_region") for m in take_data.take_markers(coll)]
    path = tmp_path / "baked.csv"
    assert run_op(bpy.ops.export_anim.facial_mocap, filepath=str(path), take="baked").finished
    exported = core.mocap.read(str(path))
    assert np.abs(exported.positions - original.positions).max() <= TOL


def test_bare_export_after_a_bake_writes_the_baked_take(demo, run_op, take_data, blend_data, core, tmp_path):
    """Export with no take named writes what the animator just baked (the active take stays the source, for
    more editing); with another take made active, that take; with the bake deleted, the active take."""
    _, coll = demo
    obj = build_and_project(run_op, coll)
    fcurve = blend_data.find_fcurve(obj.data.shape_keys, 'key_blocks["jaw.1"].value')
    frames, values = blend_data.read_fcurve_keys(fcurve)
    blend_data.write_keys(fcurve, frames, values + 1.0)             # an edit, so bake and source differ
    assert run_op(bpy.ops.orthoface.bake_markers, model=obj.name).finished
    baked = bpy.data.collections[f"{coll.name} Baked"]
    assert bpy.context.scene.orthoface.take == coll.name
    path = tmp_path / "bare.csv"
    out = run_op(bpy.ops.export_anim.facial_mocap, filepath=str(path))
    assert out.finished and f"Exported '{baked.name}'" in out.messages("INFO")[0], out
    written = core.mocap.read(str(path)).positions
    assert np.abs(written - take_data.collection_to_take(baked).positions).max() <= TOL
    assert np.abs(written - take_data.collection_to_take(coll).positions).max() > 1e-3   # 1 mm: not the source

    other = take_data.collection_to_take(coll)
    other_path = tmp_path / "other.c3d"
    core.mocap.write(other, str(other_path))
    assert run_op(bpy.ops.import_anim.facial_mocap, filepath=str(other_path)).finished
    bpy.context.scene.orthoface.take = "other"
    out = run_op(bpy.ops.export_anim.facial_mocap, filepath=str(path))
    assert out.finished and "Exported 'other'" in out.messages("INFO")[0], out

    bpy.context.scene.orthoface.take = coll.name
    bpy.data.collections.remove(baked)
    out = run_op(bpy.ops.export_anim.facial_mocap, filepath=str(path))
    assert out.finished and f"Exported '{coll.name}'" in out.messages("INFO")[0], out


def test_bake_of_a_stabilised_take_exports_with_its_head_motion(scene, run_op, core, take_data, tmp_path):
    take = core.synth.demo_take(seconds=2.0, rate=60.0)
    path = tmp_path / "moving.c3d"
    core.mocap.write(take, str(path))
    assert run_op(bpy.ops.import_anim.facial_mocap, filepath=str(path), stabilize=True,
                  reference_markers=",".join(take.reference_labels)).finished
    coll = bpy.data.collections["moving"]
    assert run_op(bpy.ops.orthoface.auto_regions, take=coll.name).finished
    obj = build_and_project(run_op, coll)
    assert run_op(bpy.ops.orthoface.bake_markers, model=obj.name, name="baked").finished
    baked = bpy.data.collections["baked"]
    assert take_data.take_head(baked) == take_data.take_head(coll) is not None
    out = tmp_path / "baked.c3d"
    assert run_op(bpy.ops.export_anim.facial_mocap, filepath=str(out), take="baked",
                  restore_head_motion=True).finished
    assert np.abs(core.mocap.read(str(out)).positions - take.positions).max() < 1e-5   # the original, world motion
    refused = run_op(bpy.ops.orthoface.stabilize_head, take="baked")
    assert not refused.finished and "already stabilised" in refused.messages("ERROR")[0]


def test_bake_edited_weights_moves_only_the_edit(demo, run_op, model_ops, take_data, blend_data, schema):
    _, coll = demo
    obj = build_and_project(run_op, coll)
    model = model_ops.get_model(obj)
    key = obj.data.shape_keys
    name = "jaw.1"
    k = model.names.index(name)
    fc = blend_data.find_fcurve(key, f'key_blocks["{name}"].value')
    frames, values = blend_data.read_fcurve_keys(fc)
    blend_data.write_keys(fc, frames, values + 1.0)                  # +1 σ on the whole take
    assert run_op(bpy.ops.orthoface.bake_markers, model=obj.name, name="edited").finished
    labels, before = blender_positions(take_data, schema, coll)
    _, after = blender_positions(take_data, schema, bpy.data.collections["edited"])
    expected = before.copy()
    index = [labels.index(label) for label in model.model_labels]
    expected[:, index] += (model.standard_deviations[k] * model.basis[k]).reshape(-1, 3)
    assert np.abs(after - expected).max() <= TOL
    moved = np.abs(after - before).max(axis=(0, 2)) > 1e-7
    assert {labels[i] for i in np.flatnonzero(moved)} <= set(model.regions["jaw"])


@pytest.mark.parametrize("amount", [8.0, 1e4])
def test_bake_is_what_the_viewport_shows_for_a_curve_past_its_slider(demo, run_op, model_ops, take_data, blend_data,
                                                                     schema, amount):
    """A curve keyed past its shape key's slider range by hand (no propagation to widen it): Blender shows the
    value clamped to the slider, and the bake uses exactly that (and says so), never the raw key."""
    _, coll = demo
    obj = build_and_project(run_op, coll)
    model = model_ops.get_model(obj)
    key = obj.data.shape_keys
    k = model.names.index("jaw.1")
    fc = blend_data.find_fcurve(key, 'key_blocks["jaw.1"].value')
    frames, values = blend_data.read_fcurve_keys(fc)
    original = blend_data.read_shape_key_values(key, model.names, frames)
    blend_data.write_keys(fc, frames, values + amount)
    out = run_op(bpy.ops.orthoface.bake_markers, model=obj.name, name="edited")
    assert out.finished, out
    assert any("past their shape key's slider range" in m for m in out.messages("WARNING")), out.reports
    labels, before = blender_positions(take_data, schema, coll)
    _, after = blender_positions(take_data, schema, bpy.data.collections["edited"])
    index = [labels.index(label) for label in model.model_labels]
    block = key.key_blocks["jaw.1"]
    for i in (0, len(frames) // 2, len(frames) - 1):
        shown = evaluated_values(obj, model.names, frames[i])            # what the viewport shows (float32)
        assert shown[k] == pytest.approx(block.slider_max) and shown[k] < values[i] + amount
        expected = before[i].copy()
        expected[index] += ((shown[k] - original[i, k]) * model.standard_deviations[k] * model.basis[k]).reshape(-1, 3)
        assert np.abs(after[i] - expected).max() <= TOL


def test_save_reload_keeps_the_model(demo, run_op, model_ops, take_data, tmp_path, schema):
    _, coll = demo
    obj = build_and_project(run_op, coll)
    model = model_ops.get_model(obj)
    labels, positions = blender_positions(take_data, schema, coll)
    frames = take_data.take_sample_frames(coll)
    path = tmp_path / "saved.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    bpy.ops.wm.read_homefile(use_empty=True)
    assert "demo Model" not in bpy.data.objects
    bpy.ops.wm.open_mainfile(filepath=str(path))
    obj = bpy.data.objects["demo Model"]
    assert schema.is_model_object(obj)
    reloaded = model_ops.get_model(obj)                              # no rebuild: decoded from the .blend
    assert reloaded is not model and reloaded.names == model.names
    np.testing.assert_array_equal(reloaded.basis, model.basis)
    check_values_follow_projection(obj, reloaded, labels, positions, frames)
    coll = bpy.data.collections["demo"]
    assert run_op(bpy.ops.orthoface.bake_markers, model=obj.name, name="baked").finished
    diff = take_data.collection_to_take(bpy.data.collections["baked"]).positions - \
        take_data.collection_to_take(coll).positions
    assert np.abs(diff).max() <= TOL


def test_rebuild_replaces_cleanly(demo, run_op, model_ops, blend_data, schema):
    _, coll = demo
    obj = build_and_project(run_op, coll)
    old_token = obj["orthoface_model_token"]
    obj[schema.PREFIX + "added_by_a_later_step"] = 1.0        # whatever a capability stored on the model
    obj["the_animators_own"] = "kept"
    obj.orthoface.lock_jaw = True
    meshes, actions = len(bpy.data.meshes), len(bpy.data.actions)
    out = run_op(bpy.ops.orthoface.build_model, take=coll.name, leaf_components=2)
    assert out.finished, out
    assert bpy.data.objects[f"{coll.name} Model"] == obj and obj["orthoface_model_token"] != old_token
    model = model_ops.get_model(obj)
    assert len(model.names) == 20
    assert [b.name for b in obj.data.shape_keys.key_blocks] == ["Basis"] + model.names
    # The old weights action is replaced by its backup (never lose an edit: operators/backups.py).
    assert len(bpy.data.meshes) == meshes and len(bpy.data.actions) == actions
    assert [a[schema.BACKUP_OF_KEY] for a in bpy.data.actions if schema.BACKUP_OF_KEY in a] == [schema.model_id(obj)]
    assert len(bpy.data.shape_keys) == 1
    assert schema.PROJECTION_KEY not in obj                       # the old projection does not apply
    assert schema.PREFIX + "added_by_a_later_step" not in obj and obj["the_animators_own"] == "kept"
    assert obj.orthoface.lock_jaw                                # the locks are settings, not build data
    out = run_op(bpy.ops.orthoface.bake_markers, model=obj.name)
    assert not out.finished and "Project Take" in " ".join(out.messages("ERROR"))


@pytest.mark.parametrize("layered", [True])
def test_layered_action_on_key(demo, run_op, blend_data, layered):
    """Blender 5.0: the Key datablock plays a slot of a layered action; the weights live in its channelbag."""
    _, coll = demo
    obj = build_and_project(run_op, coll)
    key = obj.data.shape_keys
    assert key.animation_data.action is not None
    if blend_data.LAYERED_ACTIONS:
        assert key.animation_data.action_slot is not None
        assert blend_data.channelbag(key) is not None


# ----------------------------------------------------------------------------------------------------------
# The shared AnimFace take

def test_animface_pipeline(scene, run_op, model_ops, take_data, schema):
    path = animface_path("JawMoCap.c3d")
    assert run_op(bpy.ops.import_anim.facial_mocap, filepath=str(path)).finished
    coll = bpy.data.collections["JawMoCap"]
    assert run_op(bpy.ops.orthoface.auto_regions, take=coll.name).finished
    obj = build_and_project(run_op, coll)
    model = model_ops.get_model(obj)
    assert len(model.model_labels) == 36 and len(model.names) == 30
    labels, positions = blender_positions(take_data, schema, coll)
    check_values_follow_projection(obj, model, labels, positions, take_data.take_sample_frames(coll))
    assert run_op(bpy.ops.orthoface.bake_markers, model=obj.name, name="baked").finished
    diff = take_data.collection_to_take(bpy.data.collections["baked"]).positions - \
        take_data.collection_to_take(coll).positions
    assert np.abs(diff).max() <= TOL


# ----------------------------------------------------------------------------------------------------------
# Bad input: a clear report and nothing changed

def test_build_without_take_changes_nothing(demo, run_op):
    before = full_state()
    out = run_op(bpy.ops.orthoface.build_model, take="Nope")
    assert not out.finished and "Nope" in " ".join(out.messages("ERROR"))
    assert full_state() == before


def test_build_unassigned_take_refused(scene, run_op, core, tmp_path):
    _, coll = import_demo(run_op, core, tmp_path)
    before = full_state()
    out = run_op(bpy.ops.orthoface.build_model, take=coll.name)
    assert not out.finished and "assigned to a region" in " ".join(out.messages("ERROR"))
    assert full_state() == before


def test_build_too_few_markers_in_a_region(demo, run_op, take_data):
    _, coll = demo
    markers = [m for m in take_data.take_markers(coll) if m.get("orthoface_region") == "jaw"]
    for m in markers[1:]:
        del m["orthoface_region"]
    before = full_state()
    out = run_op(bpy.ops.orthoface.build_model, take=coll.name, leaf_components=4)
    message = " ".join(out.messages("ERROR"))
    assert not out.finished and "jaw (1 marker)" in message
    assert full_state() == before


def test_build_gaps_refused_or_skipped(scene, run_op, core, tmp_path, model_ops, take_data):
    def with_gaps(take):
        take.positions[10:15, 60] = np.nan                           # an upper-lip marker drops out
        return take

    take, coll = import_demo(run_op, core, tmp_path, transform=with_gaps)
    assert run_op(bpy.ops.orthoface.auto_regions, take=coll.name).finished
    before = full_state()
    out = run_op(bpy.ops.orthoface.build_model, take=coll.name, skip_gaps=False)
    assert not out.finished and "gaps" in " ".join(out.messages("ERROR"))
    assert "5 of 120 frames" in " ".join(out.messages("ERROR"))
    assert full_state() == before
    out = run_op(bpy.ops.orthoface.build_model, take=coll.name, skip_gaps=True)
    assert out.finished and "Skipped 5 of 120" in " ".join(out.messages("WARNING"))
    obj = bpy.data.objects[f"{coll.name} Model"]
    assert model_ops.get_model(obj).n_frames_fit == 115
    # the gap frames get no weight keys and stay gaps when baked
    assert run_op(bpy.ops.orthoface.project_take, take=coll.name, model=obj.name).finished
    assert run_op(bpy.ops.orthoface.bake_markers, model=obj.name, name="baked").finished
    baked = bpy.data.collections["baked"]
    result = take_data.collection_to_take(baked)
    original = take_data.collection_to_take(coll)
    assert np.isnan(result.positions[10:15, 60]).all()
    ok = ~np.isnan(original.positions)
    assert np.abs(result.positions[ok] - original.positions[ok]).max() <= TOL


def test_project_mismatched_labels_names_what_is_missing(demo, run_op, core, tmp_path):
    _, coll = demo
    assert run_op(bpy.ops.orthoface.build_model, take=coll.name).finished

    def drop(take):
        keep = [i for i, label in enumerate(take.labels) if label not in ("Jaw03", "LBrow02")]
        return core.mocap.Take(labels=[take.labels[i] for i in keep], positions=take.positions[:, keep],
                               rate=take.rate)

    import_demo(run_op, core, tmp_path, name="short", transform=drop)
    before = full_state()
    out = run_op(bpy.ops.orthoface.project_take, take="short", model=f"{coll.name} Model")
    message = " ".join(out.messages("ERROR"))
    assert not out.finished and "LBrow02" in message and "Jaw03" in message
    assert full_state() == before


def test_bake_before_project_refused(demo, run_op):
    _, coll = demo
    assert run_op(bpy.ops.orthoface.build_model, take=coll.name).finished
    before = full_state()
    out = run_op(bpy.ops.orthoface.bake_markers)
    assert not out.finished and "Project Take" in " ".join(out.messages("ERROR"))
    assert full_state() == before


def test_polls_explain(scene):
    for op in (bpy.ops.orthoface.build_model, bpy.ops.orthoface.project_take, bpy.ops.orthoface.bake_markers):
        assert not op.poll()
        with pytest.raises(RuntimeError):
            op()


def test_store_arrays_round_trip_edge_cases(scene, blend_data):
    obj = bpy.data.objects.new("holder", None)
    arrays = {"empty_f": np.zeros((4, 0, 3)), "empty_s": np.array([], dtype=str), "scalar": np.array(7),
              "text": np.array("Y"), "flags": np.array([True, False]), "keys:with:colons": np.arange(6.0).reshape(2, 3)}
    blend_data.store_arrays(obj, "test", arrays)
    back = blend_data.load_arrays(obj, "test")
    assert back["empty_f"].shape == (4, 0, 3) and back["empty_s"].shape == (0,)
    assert int(back["scalar"]) == 7 and str(back["text"]) == "Y"
    assert back["flags"].tolist() == [True, False]
    np.testing.assert_array_equal(back["keys:with:colons"], arrays["keys:with:colons"])
    single = np.linspace(0, 1, 12, dtype=np.float32).reshape(3, 4)
    blend_data.store_arrays(obj, "single", {"f4": single, "f8": single.astype(np.float64) / 3})
    back = blend_data.load_arrays(obj, "single")
    assert back["f4"].dtype == np.float32 and obj["single"]["f4"]["data"].typecode == "f"
    np.testing.assert_array_equal(back["f4"], single)
    assert back["f8"].dtype == np.float64 and np.array_equal(back["f8"], single.astype(np.float64) / 3)


def test_locks_are_stored_per_model(demo, run_op, addon):
    _, coll = demo
    assert run_op(bpy.ops.orthoface.build_model, take=coll.name, name="A").finished
    assert run_op(bpy.ops.orthoface.build_model, take=coll.name, name="B").finished
    props = sys.modules[addon.__name__ + ".props"]
    a, b = bpy.data.objects["A"], bpy.data.objects["B"]
    a.orthoface.lock_jaw = True
    a.orthoface.lock_left_eye = True
    assert props.locked_regions(a) == ["left_eye", "jaw"] and props.locked_regions(b) == []
    assert a.orthoface.method in ("hierarchical", "pinned", "conditional")


def test_damaged_stored_data_is_refused_with_a_reason(demo, run_op, model_ops, schema):
    """Stored arrays are validated on decode: a damaged projection or model is an ERROR naming it, no traceback,
    and nothing changes."""
    _, coll = demo
    obj = build_and_project(run_op, coll)
    obj[schema.PROJECTION_KEY]["residual"]["shape"] = "1,2"
    before = scene_state()
    out = run_op(bpy.ops.orthoface.bake_markers, model=obj.name)
    assert not out.finished and "'residual'" in " ".join(out.messages("ERROR")), out
    assert scene_state() == before
    obj[schema.MODEL_KEY]["mean"]["kind"] = "pickle"
    model_ops.forget_model(obj)
    out = run_op(bpy.ops.orthoface.project_take, take=coll.name, model=obj.name)
    assert not out.finished and "unknown kind" in " ".join(out.messages("ERROR")), out
    assert scene_state() == before


def test_operators_on_projected_curves_wait_for_a_projection(demo, run_op):
    """Bake Markers (like Fit Curves, Propagate Edits, Write Report) is greyed out, saying what to do, until a
    take is projected onto a model; building a model alone is not enough."""
    _, coll = demo
    assert run_op(bpy.ops.orthoface.build_model, take=coll.name).finished
    assert not bpy.ops.orthoface.bake_markers.poll()
    with pytest.raises(RuntimeError, match="Project a take onto the model first"):
        bpy.ops.orthoface.bake_markers()
    assert run_op(bpy.ops.orthoface.project_take, take=coll.name).finished
    assert bpy.ops.orthoface.bake_markers.poll()
