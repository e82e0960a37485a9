"""The README's quick start, step by step, with the UI's defaults (Import Demo Take needs no file): each claim
the quick start makes is checked here."""

import bpy
import numpy as np

from cli.headless import addon_module


def test_the_quick_start(scene, run_op, blend_data, schema, take_data, tmp_path):
    # 2. Import: the demo take, head motion removed, 10 s at 60 Hz.
    assert run_op(bpy.ops.orthoface.import_demo_take).finished
    take = bpy.data.collections[bpy.context.scene.orthoface.take]
    info = schema.read_take_info(take)
    assert info.stabilized and info.n_frames == 600 and info.rate == 60.0
    # 3. Regions: every face marker in one of the 10 regions, coloured.
    assert run_op(bpy.ops.orthoface.auto_regions).finished
    regions = {schema.marker_region(m) for m in take_data.take_markers(take)} - {""}
    assert len(regions) == 10
    # 4. Build and project: 30 sliders keyed on every frame.
    assert run_op(bpy.ops.orthoface.build_model).finished
    assert run_op(bpy.ops.orthoface.project_take).finished
    obj = bpy.context.scene.orthoface.model
    model = addon_module("operators.model").get_model(obj)
    frames = np.arange(1.0, 601.0)
    assert len(model.names) == 30
    # 5. First edit: live on, drag Jaw › Open on a frame: 12 frames either side change, the lips follow.
    labels, _ = addon_module("operators.animator_tools").slider_labels(obj, model)
    jaw = model.region_components["jaw"][0]
    assert labels[jaw] == "Open"
    live = addon_module("operators.live")
    assert run_op(bpy.ops.orthoface.live_propagation).finished
    try:
        bpy.context.scene.frame_set(300)
        before = blend_data.read_shape_key_values(obj.data.shape_keys, model.names, frames)
        block = obj.data.shape_keys.key_blocks[model.names[jaw]]
        block.value = block.value + 2.0
        bpy.context.view_layer.update()
        after = blend_data.read_shape_key_values(obj.data.shape_keys, model.names, frames)
    finally:
        live.stop_live(bpy.context.scene)
    changed = np.flatnonzero(np.abs(after[:, jaw] - before[:, jaw]) > 1e-5)
    assert frames[changed].tolist() == list(np.arange(288.0, 313.0))       # 12 frames either side of 300
    for region in ("lower_lip", "upper_lip", "left_cheek"):
        columns = model.region_components[region]
        assert np.abs(after[299, columns] - before[299, columns]).max() > 1e-3, region
    # 6. Look: a face on the markers, the three-panel comparison, the original as a ghost.
    assert run_op(bpy.ops.orthoface.bind_face_mesh, model=obj.name).finished
    assert run_op(bpy.ops.orthoface.show_comparison, model=obj.name, display='FACE').finished
    assert run_op(bpy.ops.orthoface.show_original, model=obj.name, display='FACE').finished
    # 7. Export: bake, then export the baked take.
    assert run_op(bpy.ops.orthoface.bake_markers).finished
    path = tmp_path / "edited.c3d"
    out = run_op(bpy.ops.export_anim.facial_mocap, filepath=str(path))
    assert out.finished and path.stat().st_size > 0, out
    assert obj[schema.LAST_BAKE_KEY] in out.messages("INFO")[-1]
