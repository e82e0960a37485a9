"""Propagate Edits (operators/propagation.py) in real headless Blender: as core propagates, locks kept, refusals."""

import bpy
import numpy as np
import pytest
from conftest import scene_state
from weight_edits import FRAMES
from weight_edits import curves as _curves
from weight_edits import edit_keys as _edit
from weight_edits import sigma_propagate as _sigma_propagate

from cli.headless import addon_module


@pytest.fixture
def projected(projected_demo):
    return projected_demo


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
