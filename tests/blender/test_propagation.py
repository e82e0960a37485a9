"""Propagate Edits (operators/propagation.py) in real headless Blender: as core propagates, locks kept, refusals."""

import bpy
import numpy as np
import pytest
from conftest import import_and_project, scene_state

from cli.headless import addon_module


@pytest.fixture
def projected(scene, run_op, core, take_data, tmp_path, schema):
    take = core.synth.demo_take(seconds=2.0, rate=60.0, seed=2)
    path = tmp_path / "demo.csv"
    core.mocap.write(take, str(path))
    obj = import_and_project(run_op, path)[1]
    obj.orthoface.edit_falloff = 0          # these tests count the frames an edit changes: no falloff unless set
    return obj


FRAMES = np.arange(1, 121, dtype=float)


def _curves(obj, blend_data, names, frames=FRAMES):
    return blend_data.read_shape_key_values(obj.data.shape_keys, names, frames)


def _fcurve(obj, blend_data, name):
    return blend_data.find_fcurve(obj.data.shape_keys, blend_data.shape_key_data_path(name))


def _edit(obj, blend_data, model, region, frames, amount, component=0):
    """Raise ``region``'s blendshape by ``amount`` σ on ``frames``: what dragging its keys in the Graph Editor
    does (values set through RNA, which tags the depsgraph as the editor does). Returns its name."""
    name = model.names[model.region_components[region][component]]
    fcurve = _fcurve(obj, blend_data, name)
    key_frames, values = blend_data.read_fcurve_keys(fcurve)
    for index in np.flatnonzero(np.isin(key_frames, frames)):
        point = fcurve.keyframe_points[int(index)]
        point.co = (point.co[0], point.co[1] + amount)
    return name


def _update():
    bpy.context.view_layer.update()


def _sigma_propagate(model, before_values, after_values, **kwargs):
    sigma = model.standard_deviations
    return model.propagate(before_values * sigma, after_values * sigma, **kwargs) / sigma


# ----------------------------------------------------------------------------------------------------------
# The button

def test_button_propagates_like_core_and_keeps_edits_and_locks(projected, run_op, blend_data):
    model_ops = addon_module("operators.model")
    obj = projected
    model = model_ops.get_model(obj)
    obj.orthoface.lock_forehead = True
    before = _curves(obj, blend_data, model.names)
    _edit(obj, blend_data, model, "jaw", FRAMES[20:50], 1.5)
    edited = _curves(obj, blend_data, model.names)

    out = run_op(bpy.ops.orthoface.propagate_edits, model=obj.name)
    assert out.finished, out
    assert "Propagated edits of jaw over 30 frame(s)" in out.messages("INFO")[-1]
    after = _curves(obj, blend_data, model.names)
    expected = _sigma_propagate(model, before, edited, locked=["forehead"], method=obj.orthoface.method)
    np.testing.assert_allclose(after, expected, atol=1e-6)
    jaw, forehead = model.region_components["jaw"], model.region_components["forehead"]
    np.testing.assert_array_equal(after[:, jaw], edited[:, jaw])                 # edit kept exactly
    np.testing.assert_array_equal(after[:, forehead], before[:, forehead])       # lock held
    assert np.abs(after[20:50, model.region_components["lower_lip"]]
                  - before[20:50, model.region_components["lower_lip"]]).max() > 1e-3
    np.testing.assert_array_equal(after[:20], before[:20])                     # unedited frames untouched

    again = run_op(bpy.ops.orthoface.propagate_edits, model=obj.name)
    assert again.finished and "No edits" in again.messages("INFO")[-1]
    np.testing.assert_array_equal(_curves(obj, blend_data, model.names), after)


def test_button_refuses_an_edit_of_a_locked_region_and_changes_nothing(projected, run_op, blend_data):
    obj = projected
    model = addon_module("operators.model").get_model(obj)
    obj.orthoface.lock_jaw = True
    _edit(obj, blend_data, model, "jaw", FRAMES[10:20], 1.0)
    values = _curves(obj, blend_data, model.names)
    state = scene_state()
    out = run_op(bpy.ops.orthoface.propagate_edits, model=obj.name)
    assert not out.finished
    assert "region 'jaw' is both edited and locked" in out.messages("ERROR")[0]
    np.testing.assert_array_equal(_curves(obj, blend_data, model.names), values)
    assert scene_state() == state
