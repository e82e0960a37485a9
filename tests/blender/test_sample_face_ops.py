"""operators/sample_face.py in headless Blender: Add Sample Face makes a ready ARKit character in metres."""

import bpy
import numpy as np
from face_helpers import evaluated_vertices


def test_add_sample_face_is_an_arkit_character_in_metres_facing_minus_y(scene, run_op, core, blend_data):
    bpy.context.scene.cursor.location = (0.5, 0.0, 1.6)
    out = run_op(bpy.ops.orthoface.add_sample_face)
    assert out.finished, out
    assert any("MIT" in m and "ARKit shape keys" in m for m in out.messages("INFO"))
    obj = bpy.data.objects["Sample Face"]
    assert bpy.context.view_layer.objects.active == obj and obj.select_get()     # as Blender's Add operators do
    face = core.sample_face.load_sample_face()
    names = [b.name for b in obj.data.shape_keys.key_blocks]
    assert names == ["Basis", *face.expression_names] and len(names) == 52
    assert "jawOpen" in names and "eyeBlinkLeft" in names and "browInnerUp" in names and "tongueOut" not in names
    assert np.allclose(obj.location, (0.5, 0.0, 1.6), atol=1e-6)             # at the 3D cursor
    basis = blend_data.vertex_positions(obj.data)
    skin = basis[:len(face.vertices)]
    size = np.ptp(skin, axis=0)
    assert 0.15 < size[0] < 0.22 and 0.25 < size[2] < 0.32                 # metres, Z up
    assert abs(skin[np.argmin(skin[:, 1]), 0]) < 1e-3                       # the nose is the front-most (-Y)
    parts = core.sample_face.preview_face(face).parts
    assert set(np.unique(parts)) == {0, 1, 2, 3}                             # skin, two eyeballs, mouth cavity
    # jawOpen at 1 drops the chin by its ICT delta (3 cm); the eyeballs and the mouth cavity stay.
    obj.data.shape_keys.key_blocks["jawOpen"].value = 1.0
    bpy.context.view_layer.update()
    moved = evaluated_vertices(obj) - basis
    np.testing.assert_allclose(moved[:len(face.vertices)], face.expression("jawOpen"), atol=1e-6)
    assert np.abs(moved[parts > 0]).max() < 1e-9
    assert obj.data.shape_keys.key_blocks["jawOpen"].slider_max == 1.0


def test_the_added_sample_face_binds_as_placed_at_the_origin(projected, run_op, model_ops):
    """An animator adds the sample face and binds it to the demo take's model: Automatic finds the markers."""
    take, obj = projected
    assert run_op(bpy.ops.orthoface.add_sample_face).finished
    out = run_op(bpy.ops.orthoface.bind_face_mesh, model=obj.name, mesh="Sample Face", alignment='AUTO')
    assert out.finished, out
    face = bpy.data.objects["Sample Face"]
    keys = [b.name for b in face.data.shape_keys.key_blocks]
    assert keys[:52][-1] == "noseSneerRight" and keys[52:] == model_ops.get_model(obj).names   # both kept
