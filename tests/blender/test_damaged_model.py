"""A damaged stored model in a .blend: every operator and the live handler report an ERROR ("the stored model is
damaged: rebuild it") with no traceback and no change, a rebuild repairs it, and the decoded-model cache does not
grow with file loads. The damage is done to the ID properties themselves, then the file is saved and reopened."""

import bpy
import numpy as np
import pytest
from conftest import import_and_project, scene_state

from cli.headless import addon_module

DAMAGED = "the stored model is damaged: rebuild it"


@pytest.fixture
def saved(scene, run_op, core, schema, tmp_path):
    take = core.synth.demo_take(seconds=2.0, rate=60.0, seed=4)
    path = tmp_path / "demo.csv"
    core.mocap.write(take, str(path))
    coll, obj = import_and_project(run_op, path)
    return tmp_path / "face.blend", coll.name, obj.name


def entry(obj, schema, key, member):
    return obj[getattr(schema, key)][member]


def set_data(obj, schema, key, member, values, shape=None):
    """Replace a stored array's values (a new ID property: assigning into the old one keeps its length)."""
    old = entry(obj, schema, key, member)
    obj[getattr(schema, key)][member] = {"kind": str(old["kind"]), "data": values,
                                         "shape": str(old["shape"]) if shape is None else shape}


def shift_components(obj, schema):
    data = np.array(entry(obj, schema, "MODEL_KEY", "node_components")["data"])
    data[3] += 1
    data[4] -= 1
    set_data(obj, schema, "MODEL_KEY", "node_components", data.astype(np.int32))


def lose_member(obj, schema):
    del obj[schema.MODEL_KEY]["weight_covariance"]


def wrong_length(obj, schema):
    set_data(obj, schema, "MODEL_KEY", "mean", np.zeros(5))


def bad_shape_text(obj, schema):
    entry(obj, schema, "MODEL_KEY", "basis")["shape"] = "30,x"


def not_a_group(obj, schema):
    obj[schema.MODEL_KEY] = 7


def leaking_basis(obj, schema):
    basis = np.array(entry(obj, schema, "MODEL_KEY", "basis")["data"])
    basis[5] = 0.01                     # forehead.1's weight now moves a marker of another region
    set_data(obj, schema, "MODEL_KEY", "basis", basis)


MODEL_DAMAGE = {"node_components shifted": shift_components, "member deleted": lose_member,
                "wrong length": wrong_length, "malformed shape": bad_shape_text, "not a group": not_a_group,
                "basis leaks across regions": leaking_basis}


def projection_residual_lost(obj, schema):
    del obj[schema.PROJECTION_KEY]["residual"]


def projection_frames_resized(obj, schema):
    set_data(obj, schema, "PROJECTION_KEY", "frames", np.array([1.0, 2.0, 3.0]), shape="3")


def snapshot_weights_resized(obj, schema):
    set_data(obj, schema, "SNAPSHOT_KEY", "weights", np.zeros(60), shape="2,30")


def snapshot_valid_short(obj, schema):
    set_data(obj, schema, "SNAPSHOT_KEY", "valid", np.ones(5, np.int32), shape="5")


def damage_and_reopen(path, model_name, schema, damage):
    damage(bpy.data.objects[model_name], schema)
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    bpy.ops.wm.open_mainfile(filepath=str(path))
    return bpy.data.objects[model_name]


def edit_a_key(obj, blend_data, name):
    fcurve = blend_data.find_fcurve(obj.data.shape_keys, blend_data.shape_key_data_path(name))
    frames, values = blend_data.read_fcurve_keys(fcurve)
    values = values.copy()
    values[10:30] += 1.0
    blend_data.write_keys(fcurve, frames, values)


def curves(obj, blend_data):
    names = [block.name for block in obj.data.shape_keys.key_blocks[1:]]
    return blend_data.read_shape_key_values(obj.data.shape_keys, names, np.arange(1, 121, dtype=float))


def assert_damaged(out):
    assert not out.finished, out
    errors = out.messages("ERROR")
    assert errors and DAMAGED in errors[0], out
    assert "Traceback" not in " ".join(message for _, message in out.reports), out


def check_live_handler(obj, blend_data, name):
    live = addon_module("operators.live")
    live.start_live(bpy.context.scene)           # a file opens with live mode off
    live.last_live_message = ""
    before = curves(obj, blend_data)
    edit_a_key(obj, blend_data, name)
    edited = curves(obj, blend_data)
    obj.data.shape_keys.animation_data.action.update_tag()
    bpy.context.view_layer.update()
    assert DAMAGED in live.last_live_message, live.last_live_message
    after = curves(obj, blend_data)
    np.testing.assert_array_equal(after, edited)           # nothing propagated: no region moved, locked or not
    assert not np.array_equal(before, edited)
    live.stop_live(bpy.context.scene)


@pytest.mark.parametrize("damage", list(MODEL_DAMAGE.values()), ids=list(MODEL_DAMAGE))
def test_damaged_model_gives_an_error_from_every_operator_and_the_handler(saved, run_op, schema, blend_data,
                                                                           damage, capfd):
    path, take_name, model_name = saved
    names = [block.name for block in bpy.data.objects[model_name].data.shape_keys.key_blocks[1:]]
    obj = damage_and_reopen(path, model_name, schema, damage)
    state = scene_state()
    for op, options in ((bpy.ops.orthoface.project_take, {"take": take_name, "model": model_name}),
                        (bpy.ops.orthoface.bake_markers, {"model": model_name}),
                        (bpy.ops.orthoface.propagate_edits, {"model": model_name})):
        assert_damaged(run_op(op, **options))
        assert scene_state() == state
    check_live_handler(obj, blend_data, names[0])
    assert "Traceback" not in capfd.readouterr().err
    # The remedy the message names works.
    out = run_op(bpy.ops.orthoface.build_model, take=take_name)
    assert out.finished, out
    assert run_op(bpy.ops.orthoface.project_take, take=take_name, model=model_name).finished
    assert run_op(bpy.ops.orthoface.bake_markers, model=model_name).finished


@pytest.mark.parametrize("damage, operator", [
    (projection_residual_lost, "bake_markers"),
    (projection_frames_resized, "bake_markers"),
    (snapshot_weights_resized, "propagate_edits"),
    (snapshot_valid_short, "propagate_edits"),
])
def test_damaged_projection_or_snapshot_is_named(saved, run_op, schema, blend_data, damage, operator):
    path, _, model_name = saved
    names = [block.name for block in bpy.data.objects[model_name].data.shape_keys.key_blocks[1:]]
    obj = damage_and_reopen(path, model_name, schema, damage)
    edit_a_key(obj, blend_data, names[0])
    state = scene_state()
    assert_damaged(run_op(getattr(bpy.ops.orthoface, operator), model=model_name))
    assert scene_state() == state
    if operator == "propagate_edits":
        check_live_handler(obj, blend_data, names[1])


def test_the_decoded_model_cache_does_not_grow_with_file_loads(saved, run_op, schema):
    path, _, model_name = saved
    model_ops = addon_module("operators.model")
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    for _ in range(5):
        bpy.ops.wm.open_mainfile(filepath=str(path))
        model_ops.get_model(bpy.data.objects[model_name])
    assert len(addon_module("operators.model_data")._CACHE) == 1


def test_decoded_arrays_are_copies_not_views_of_blender_memory(scene, blend_data):
    """A decoded array must not borrow the ID property's memory: undo and file loads free it under a cached model."""
    holder = bpy.data.objects.new("holder", None)
    scene.collection.objects.link(holder)
    blend_data.store_arrays(holder, "orthoface_test", {"values": np.arange(6, dtype=np.float64).reshape(2, 3)})
    decoded = blend_data.load_arrays(holder, "orthoface_test")["values"]
    holder["orthoface_test"]["values"]["data"][0] = 42.0         # what the stored memory now holds
    assert blend_data.load_arrays(holder, "orthoface_test")["values"][0, 0] == 42.0
    assert decoded[0, 0] == 0.0
