"""operators/comparison.py in headless Blender: the three-panel comparison follows propagation; the Preview panel."""

import sys

import bpy
from test_model_ops import build_and_project, import_demo


def test_the_comparison_follows_live_propagation(projected, run_op, model_ops, comparison_ops, blend_data, addon):
    """Live mode on: an edit made through RNA (as the Graph Editor does) propagates, and the edit panel of the
    comparison is rewritten in the same depsgraph update."""
    take, obj = projected
    model = model_ops.get_model(obj)
    live = sys.modules[addon.__name__ + ".operators.live"]
    assert run_op(bpy.ops.orthoface.show_comparison, model=obj.name, display='POINTS').finished
    assert run_op(bpy.ops.orthoface.live_propagation).finished and live.is_live(bpy.context.scene)
    try:
        name = model.names[model.region_components["jaw"][0]]
        fcurve = blend_data.find_fcurve(obj.data.shape_keys, blend_data.shape_key_data_path(name))
        for point in fcurve.keyframe_points[40:60]:
            point.co = (point.co[0], point.co[1] + 2.0)
        bpy.context.view_layer.update()
        assert int(obj.get("orthoface_propagation_count", 0)) >= 1
        coll = comparison_ops.comparison_collection(obj)
        assert int(coll.get("orthoface_propagation_count", 0)) == int(obj["orthoface_propagation_count"])
        edit = next(o for o in coll.objects if o.get("orthoface_comparison_panel") == "edit"
                    and o.get("orthoface_comparison_role") == "points")
        original = next(o for o in coll.objects if o.get("orthoface_comparison_panel") == "original"
                        and o.get("orthoface_comparison_role") == "points")
        frame = int(fcurve.keyframe_points[50].co[0])
        bpy.context.scene.frame_set(frame)
        edit_value = edit.data.shape_keys.key_blocks[name].value
        assert abs(edit_value - original.data.shape_keys.key_blocks[name].value - 2.0) < 1e-3
        assert abs(edit_value - obj.data.shape_keys.key_blocks[name].value) < 1e-4
    finally:
        live.stop_live(bpy.context.scene)

def test_preview_panel_draws_in_each_state(scene, run_op, core, tmp_path):
    from test_panels import draw

    assert ("label", "Build a model first") in draw("VIEW3D_PT_orthoface_preview")
    take, coll = import_demo(run_op, core, tmp_path, seconds=1.0, rate=60.0)
    assert run_op(bpy.ops.orthoface.auto_regions, take=coll.name).finished
    obj = build_and_project(run_op, coll)
    log = draw("VIEW3D_PT_orthoface_preview")
    assert ("operator", "orthoface.bind_face_mesh") in log and ("operator", "orthoface.render_preview") not in log
    assert run_op(bpy.ops.orthoface.bind_face_mesh, model=obj.name).finished
    assert run_op(bpy.ops.orthoface.show_comparison, model=obj.name).finished
    log = draw("VIEW3D_PT_orthoface_preview")
    assert {("operator", "orthoface.show_comparison"), ("operator", "orthoface.hide_comparison"),
            ("operator", "orthoface.render_preview")} <= set(log)
    assert any(entry[0] == "label" and f"{obj.name} Face" in entry[1] for entry in log)
    # With the animator's own mesh active, the alignment can be chosen: a menu of it beside the Bind button.
    user = bpy.data.objects.new("User Face", bpy.data.meshes.new("User Face"))
    bpy.context.scene.collection.objects.link(user)
    bpy.context.view_layer.objects.active = user
    log = draw("VIEW3D_PT_orthoface_preview")
    assert ("operator_menu_enum", "orthoface.bind_face_mesh", "alignment") in log


def test_a_new_bind_remakes_the_comparison_from_the_new_face(projected, run_op, comparison_ops, core):
    take, obj = projected
    assert run_op(bpy.ops.orthoface.bind_face_mesh, model=obj.name).finished
    assert run_op(bpy.ops.orthoface.show_comparison, model=obj.name).finished
    head = core.synth.head_template()
    assert run_op(bpy.ops.orthoface.bind_face_mesh, model=obj.name, default_face='DEMO_HEAD').finished
    coll = comparison_ops.comparison_collection(obj)
    copies = [o for o in coll.objects if o.get("orthoface_comparison_role") == "face"]
    assert len(copies) == 3 and all(len(o.data.vertices) == len(head.vertices) for o in copies)
    assert coll["orthoface_comparison_role"] == 'FACE'
