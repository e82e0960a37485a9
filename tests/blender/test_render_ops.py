"""operators/render.py in headless Blender: render the comparison (images, sequences, video), its framing and its
refusals."""

import bpy
import numpy as np
import pytest
from face_helpers import (
    changed,
    jaw_opening_edit,
    key_values,
    load_png,
    panels,
)


def test_comparison_follows_propagation_and_renders_three_panels(projected, run_op, model_ops, blend_data,
                                                                 comparison_ops, tmp_path):
    take, obj = projected
    model = model_ops.get_model(obj)
    assert run_op(bpy.ops.orthoface.bind_face_mesh, model=obj.name).finished
    assert run_op(bpy.ops.orthoface.show_comparison, model=obj.name).finished
    coll = comparison_ops.comparison_collection(obj)
    assert coll is not None and len([o for o in coll.objects if o.get("orthoface_comparison_role") == "face"]) == 3
    peak, first, last = jaw_opening_edit(model, blend_data, obj)
    obj.orthoface.lock_forehead = True
    assert run_op(bpy.ops.orthoface.propagate_edits, model=obj.name).finished
    bpy.context.view_layer.update()                                  # the handler refreshes the edit panel
    bpy.context.scene.frame_set(peak)
    faces = {o.get("orthoface_comparison_panel"): o for o in coll.objects
              if o.get("orthoface_comparison_role") == "face"}
    jaw = model.names[model.region_components["jaw"][0]]
    lip = model.names[model.region_components["lower_lip"][0]]
    values = {p: key_values(o, [jaw, lip]) for p, o in faces.items()}
    assert values["edit"][0] == pytest.approx(values["final"][0]) and abs(values["edit"][0] - values["original"][0]) > 2
    assert values["edit"][1] == pytest.approx(values["original"][1])        # the edit alone: no propagation
    assert abs(values["final"][1] - values["original"][1]) > 1e-3           # the final: the lips follow

    inside = tmp_path / "inside.png"
    out = run_op(bpy.ops.orthoface.render_preview, model=obj.name, frame_start=peak, filepath=str(inside),
                 resolution_x=960, resolution_y=320)
    assert out.finished, out
    image = load_png(inside)
    assert image.std() > 0.05 and (image.max(axis=2) > 0.3).mean() > 0.1        # not blank: faces on a background
    original, edit, final = panels(image)
    changed_edit, changed_final = (changed(panel, original) for panel in (edit, final))
    rows = np.arange(original.shape[0]) / original.shape[0]
    # The jaw edit changes the lower face only; the forehead (locked) never changes. (Panels sit at sub-pixel
    # offsets from each other: silhouettes are left out, and changes are counted as fractions of a band.)
    upper, lower = rows < 0.10, (rows > 0.45) & (rows < 0.80)                 # the forehead (above the brows)
    print(f"changed pixels, upper/lower band: edit {changed_edit[upper].mean():.4f}/{changed_edit[lower].mean():.4f}, "
          f"final {changed_final[upper].mean():.4f}/{changed_final[lower].mean():.4f}")
    assert changed_edit[lower].mean() > 0.02 and changed_final[lower].mean() > 0.02
    assert changed_edit[upper].mean() < 0.002 and changed_final[upper].mean() < 0.002
    outside = tmp_path / "outside.png"
    assert run_op(bpy.ops.orthoface.render_preview, model=obj.name, frame_start=first + 2, filepath=str(outside),
                  resolution_x=960, resolution_y=320).finished
    original, edit, final = panels(load_png(outside))
    still = [changed(panel, original).mean() for panel in (edit, final)]
    assert max(still) < 0.002                                          # no edit on this frame, no change
    print(f"comparison renders: {inside} {outside}")
    # A range: an image sequence, and a video through FFmpeg; the scene's settings come back.
    scene = bpy.context.scene
    before = (scene.render.engine, scene.render.resolution_x, scene.frame_current, scene.camera)
    prefix = tmp_path / "sequence_"
    out = run_op(bpy.ops.orthoface.render_preview, model=obj.name, frame_start=peak, frame_end=peak + 1,
                 filepath=str(prefix), resolution_x=192, resolution_y=64)
    assert out.finished and len(list(tmp_path.glob("sequence_*.png"))) == 2, out
    video = tmp_path / "preview.mp4"
    out = run_op(bpy.ops.orthoface.render_preview, model=obj.name, frame_start=peak, frame_end=peak + 2,
                 filepath=str(video), resolution_x=192, resolution_y=64)
    assert out.finished and video.exists() and video.stat().st_size > 0, out
    assert (scene.render.engine, scene.render.resolution_x, scene.frame_current, scene.camera) == before
    # Points display, then the comparison goes away cleanly.
    assert run_op(bpy.ops.orthoface.show_comparison, model=obj.name, display='POINTS').finished
    coll = comparison_ops.comparison_collection(obj)
    assert all(o.hide_render for o in coll.objects if o.get("orthoface_comparison_role") == "face")
    assert run_op(bpy.ops.orthoface.hide_comparison, model=obj.name).finished
    assert comparison_ops.comparison_collection(obj) is None

def test_eevee_engine_name_is_found_at_runtime(render_ops):
    identifier = render_ops.engine_identifier('EEVEE')
    assert identifier in ("BLENDER_EEVEE", "BLENDER_EEVEE_NEXT")
    assert identifier in {i.identifier for i in bpy.types.RenderSettings.bl_rna.properties["engine"].enum_items}

def test_render_with_faces_asked_but_none_bound_renders_points_and_warns(projected, run_op, comparison_ops, tmp_path):
    take, obj = projected
    path = tmp_path / "points.png"
    out = run_op(bpy.ops.orthoface.render_preview, model=obj.name, display='FACE', filepath=str(path),
                 resolution_x=192, resolution_y=64)
    assert out.finished and path.exists(), out
    assert any("rendered the marker points instead of faces" in m and "Bind Face Mesh" in m
               for m in out.messages("WARNING")), out
    assert comparison_ops.comparison_collection(obj)["orthoface_comparison_role"] == 'POINTS'
    out = run_op(bpy.ops.orthoface.render_preview, model=obj.name, display='POINTS', filepath=str(path),
                 resolution_x=192, resolution_y=64)
    assert out.finished and not out.messages("WARNING"), out


def test_render_preview_to_a_path_it_cannot_write_refuses_and_changes_nothing(projected, run_op, comparison_ops,
                                                                              tmp_path):
    """The default path ('//orthoface_preview.png') in a file never saved, a missing folder, a read-only place:
    a clear report, no traceback, and no comparison made."""
    from conftest import scene_state

    take, obj = projected
    assert not bpy.data.filepath
    not_a_folder = tmp_path / "a file"
    not_a_folder.write_text("")
    cases = {"//orthoface_preview.png": "never saved", str(tmp_path / "missing" / "p.png"): "does not exist",
             str(not_a_folder / "p.png"): "does not exist", "/proc/orthoface_preview.png": "not writable",
             str(tmp_path): "is a folder"}
    for path, reason in cases.items():
        before = scene_state()
        out = run_op(bpy.ops.orthoface.render_preview, model=obj.name, filepath=path, resolution_x=96,
                     resolution_y=32)
        assert not out.finished and any(reason in m for m in out.messages("ERROR")), (path, out)
        assert scene_state() == before and comparison_ops.comparison_collection(obj) is None


def test_each_face_is_centred_in_its_third_and_fills_it(projected, run_op, comparison_ops, tmp_path):
    """1920 x 640: each panel's face (titles hidden to measure it) is centred in its third, and fills at least 70%
    of the image height or of the third's width."""
    take, obj = projected
    assert run_op(bpy.ops.orthoface.bind_face_mesh, model=obj.name).finished
    assert run_op(bpy.ops.orthoface.show_comparison, model=obj.name).finished
    for label in [o for o in comparison_ops.comparison_collection(obj).objects
                  if o.get("orthoface_comparison_role") == "label"]:
        label.hide_render = True
    for size in ((1920, 640), (960, 540)):
        path = tmp_path / f"framed_{size[0]}.png"
        assert run_op(bpy.ops.orthoface.render_preview, model=obj.name, filepath=str(path), resolution_x=size[0],
                      resolution_y=size[1]).finished
        image = load_png(path)
        face = image.max(axis=2) > 0.08                                   # the background is black
        third = size[0] // 3
        for k in range(3):
            columns = np.flatnonzero(face[:, k * third:(k + 1) * third].any(axis=0))
            rows = np.flatnonzero(face[:, k * third:(k + 1) * third].any(axis=1))
            width_fill, height_fill = (columns[-1] - columns[0] + 1) / third, (rows[-1] - rows[0] + 1) / size[1]
            off_centre = abs(0.5 * (columns[0] + columns[-1]) - 0.5 * (third - 1)) / third
            print(f"{size}: panel {k}: height {height_fill:.0%}, width {width_fill:.0%}, off centre {off_centre:.1%}")
            assert max(width_fill, height_fill) >= 0.70 and off_centre < 0.03
            assert columns[0] > 0 and columns[-1] < third - 1 and rows[0] > 0 and rows[-1] < size[1] - 1
