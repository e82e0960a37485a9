"""Face previews in headless Blender: bind a face mesh, drive it, show and render the three-panel comparison."""

import json
import sys

import bpy
import numpy as np
import pytest
from conftest import animface_path, scene_state
from test_model_ops import build_and_project, import_demo

from bench.bench_preview import ICT_PATH, ict_virtual_markers, load_ict


@pytest.fixture
def preview_ops(addon):
    return sys.modules[addon.__name__ + ".operators.preview"]


@pytest.fixture
def model_ops(addon):
    return sys.modules[addon.__name__ + ".operators.model"]


@pytest.fixture
def projected(scene, run_op, core, tmp_path):
    take, coll = import_demo(run_op, core, tmp_path, seconds=2.0, rate=60.0)
    assert run_op(bpy.ops.orthoface.auto_regions, take=coll.name).finished
    return take, build_and_project(run_op, coll)


def _evaluated_vertices(obj):
    evaluated = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
    mesh = evaluated.to_mesh()
    out = np.empty(3 * len(mesh.vertices), dtype=np.float32)
    mesh.vertices.foreach_get("co", out)
    evaluated.to_mesh_clear()
    return out.reshape(-1, 3).astype(np.float64)


def _key_values(obj, names):
    return np.array([obj.data.shape_keys.key_blocks[name].value for name in names])


def _jaw_opening_edit(model, blend_data, obj, sigmas=3.0):
    """Key the jaw's first blendshape open (its sign chosen so the jaw markers go down) by ``sigmas`` σ on the
    middle third of the frames; returns the frame of the peak."""
    k = model.region_components["jaw"][0]
    jaw_rows = [model.model_labels.index(m) for m in model.regions["jaw"]]
    down = -np.sign(model.basis[k].reshape(-1, 3)[jaw_rows, 2].mean())      # Blender Z is up
    name = model.names[k]
    fcurve = blend_data.find_fcurve(obj.data.shape_keys, blend_data.shape_key_data_path(name))
    frames, values = blend_data.read_fcurve_keys(fcurve)
    peak = frames[len(frames) // 2]
    third = (frames[-1] - frames[0]) / 6
    ramp = np.interp(frames, [peak - third, peak, peak + third], [0.0, sigmas * down, 0.0])
    blend_data.write_keys(fcurve, frames, values + ramp)
    return int(peak), int(frames[0]), int(frames[-1])


def test_bind_default_head_drivers_follow_the_model(projected, run_op, core, blend_data, model_ops, preview_ops):
    take, obj = projected
    model = model_ops.get_model(obj)
    out = run_op(bpy.ops.orthoface.bind_face_mesh, model=obj.name)
    assert out.finished, out
    assert any("residual RMS" in m and "mm" in m for m in out.messages("INFO"))
    face = bpy.data.objects[f"{obj.name} Face"]
    blocks = face.data.shape_keys.key_blocks
    assert [b.name for b in blocks] == ["Basis"] + model.names
    assert preview_ops.bound_faces(obj) == [face]
    # The face's skin sits on the markers (the default head was placed by the demo labels), within 2 mm.
    markers = np.asarray(obj.matrix_world) @ np.c_[model.mean.reshape(-1, 3), np.ones(len(model.model_labels))].T
    basis = blend_data.vertex_positions(face.data)
    world = (np.asarray(face.matrix_world) @ np.c_[basis, np.ones(len(basis))].T).T[:, :3]
    _, _, _, distance = core.surface.SurfaceIndex(world, preview_ops.mesh_triangles(face.data)).nearest(markers[:3].T)
    assert distance.max() < 0.002
    # Scrubbing: the face's values equal the model's on every frame, and its mesh is basis + Σ value·delta.
    for frame in (5, 40, 90):
        bpy.context.scene.frame_set(frame)
        values = _key_values(obj, model.names)
        assert np.allclose(_key_values(face, model.names), values, atol=1e-6)
    rest = np.array([[v.co[:] for v in blocks["Basis"].data]]).reshape(-1, 3)
    deltas = np.array([[v.co[:] for v in blocks[name].data] for name in model.names]) - rest
    expected = rest + np.einsum("k,knj->nj", values, deltas)
    assert np.abs(_evaluated_vertices(face) - expected).max() < 1e-5
    # Binding again replaces the default head rather than adding another.
    assert run_op(bpy.ops.orthoface.bind_face_mesh, model=obj.name).finished
    face = bpy.data.objects[f"{obj.name} Face"]
    assert len(preview_ops.bound_faces(obj)) == 1
    # A slider drag that is not keyed yet shows on the face too (drivers read the value).
    obj.data.shape_keys.animation_data.action = None
    obj.data.shape_keys.key_blocks[model.names[0]].value = 2.5
    bpy.context.view_layer.update()
    assert abs(face.data.shape_keys.key_blocks[model.names[0]].value - 2.5) < 1e-6


def test_bind_with_a_shared_action(projected, run_op, model_ops):
    take, obj = projected
    model = model_ops.get_model(obj)
    assert run_op(bpy.ops.orthoface.bind_face_mesh, model=obj.name, driving='ACTION').finished
    face = bpy.data.objects[f"{obj.name} Face"]
    assert face.data.shape_keys.animation_data.action == obj.data.shape_keys.animation_data.action
    for frame in (3, 77):
        bpy.context.scene.frame_set(frame)
        assert np.allclose(_key_values(face, model.names), _key_values(obj, model.names), atol=1e-6)


def _head_object(core, blend_data, name="Head", matrix=None):
    head = core.synth.default_head()
    mesh = bpy.data.meshes.new(name)
    blend_data.set_mesh_geometry(mesh, core.axes.to_blender(head.vertices), head.triangles)
    obj = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    if matrix is not None:
        obj.matrix_world = matrix
    return obj, head


def test_bind_refusals_change_nothing(projected, run_op, core, blend_data):
    take, obj = projected
    flat = bpy.data.meshes.new("points only")
    blend_data.set_mesh_geometry(flat, np.random.default_rng(0).normal(size=(10, 3)))
    bpy.context.scene.collection.objects.link(bpy.data.objects.new("Points", flat))
    head, _ = _head_object(core, blend_data)
    head.modifiers.new("Subdivision", 'SUBSURF')
    cases = {"Points": "no faces", "Head": "change its topology", "Nothing": "No object named"}
    for mesh, reason in cases.items():
        before = scene_state()
        out = run_op(bpy.ops.orthoface.bind_face_mesh, model=obj.name, mesh=mesh)
        assert not out.finished and any(reason in m for m in out.messages("ERROR")), out
        assert scene_state() == before
    head.modifiers.clear()
    out = run_op(bpy.ops.orthoface.bind_face_mesh, model=obj.name, mesh="Head", alignment='MAPPING',
                 mapping_path="/nonexistent.json")
    assert not out.finished and any("Cannot read the mapping" in m for m in out.messages("ERROR"))
    assert run_op(bpy.ops.orthoface.bind_face_mesh, model=obj.name, mesh="Head", alignment='VERTEX_GROUPS'
                  ).messages("ERROR")
    # Not in Object Mode: the poll refuses and says why.
    bpy.context.view_layer.objects.active = head
    bpy.ops.object.mode_set(mode='EDIT')
    try:
        assert not bpy.ops.orthoface.bind_face_mesh.poll()
    finally:
        bpy.ops.object.mode_set(mode='OBJECT')


def test_alignment_from_vertex_groups_json_and_auto(projected, run_op, core, blend_data, model_ops, tmp_path):
    take, obj = projected
    model = model_ops.get_model(obj)
    labels, rest = core.synth.demo_rest_pose()
    from mathutils import Euler, Matrix

    # The user's head is placed off the markers (turned 8°, 5% larger, moved 1 cm): alignment must find them.
    placement = Matrix.Translation((0.01, -0.005, 1.60)) @ Euler((0.0, 0.0, np.radians(8))).to_matrix().to_4x4() \
        @ Matrix.Scale(1.05, 4)
    markers = np.asarray(obj.matrix_world) @ np.c_[model.mean.reshape(-1, 3), np.ones(len(model.model_labels))].T
    head_obj, head = _head_object(core, blend_data, "User Head", placement)
    vertices = core.axes.to_blender(head.vertices)
    rest_b = core.axes.to_blender(rest)
    picks = {label: int(np.argmin(np.linalg.norm(vertices - rest_b[labels.index(label)], axis=1)))
             for label in model.model_labels[::6]}
    for label, index in picks.items():
        head_obj.vertex_groups.new(name=label).add([index], 1.0, 'REPLACE')
    mapping = tmp_path / "mapping.json"
    mapping.write_text(json.dumps(picks))
    for alignment in ('VERTEX_GROUPS', 'MAPPING'):
        out = run_op(bpy.ops.orthoface.bind_face_mesh, model=obj.name, mesh=head_obj.name, alignment=alignment,
                     mapping_path=str(mapping))
        assert out.finished, out
        text = head_obj["orthoface_face_alignment"]
        assert f"{len(picks)} correspondences" in text
        rms_mm = float(text.split("residual RMS ")[1].split(" mm")[0])
        assert rms_mm < 4.0                          # vertices stand in for surface points (≤ ~1 mm apart)
    del markers
    # Auto: roughly placed is enough.
    out = run_op(bpy.ops.orthoface.bind_face_mesh, model=obj.name, mesh=head_obj.name, alignment='AUTO')
    assert out.finished, out
    rms_mm = float(head_obj["orthoface_face_alignment"].split("residual RMS ")[1].split(" mm")[0])
    assert rms_mm < 1.0
    assert [b.name for b in head_obj.data.shape_keys.key_blocks] == ["Basis"] + model.names   # rebound in place


def _load_png(path):
    image = bpy.data.images.load(str(path))
    pixels = np.empty(image.size[0] * image.size[1] * 4, dtype=np.float32)
    image.pixels.foreach_get(pixels)
    shape = (image.size[1], image.size[0], 4)
    bpy.data.images.remove(image)
    return pixels.reshape(shape)[::-1, :, :3]                   # top row first


def _panels(image):
    """The three panels' faces, left to right (label band at the top cut off): crops of one width at the starts
    of the image's three foreground column runs (panels are a whole number of pixels apart)."""
    height = image.shape[0]
    body = image[int(0.22 * height):]
    columns = (body.max(axis=2) > 0.15).any(axis=0)
    edges = np.flatnonzero(np.diff(np.r_[0, columns.astype(int), 0]))
    runs = sorted(sorted(zip(edges[::2], edges[1::2], strict=True), key=lambda r: r[0] - r[1])[:3])
    assert len(runs) == 3, "three panels expected"
    width = max(b - a for a, b in runs) + 4
    return [body[:, max(a - 2, 0):max(a - 2, 0) + width] for a, _ in runs]


def _changed(panel, reference, margin=2):
    """Pixels inside both faces (``margin`` px away from any silhouette) whose colour differs by over 4%."""
    inside = (panel.max(axis=2) > 0.15) & (reference.max(axis=2) > 0.15)
    interior = inside.copy()
    for axis in (0, 1):
        for shift in range(-margin, margin + 1):
            interior &= np.roll(inside, shift, axis=axis)
    return interior & (np.abs(panel - reference).max(axis=2) > 0.04)


def test_comparison_follows_propagation_and_renders_three_panels(projected, run_op, model_ops, blend_data,
                                                                 preview_ops, tmp_path):
    take, obj = projected
    model = model_ops.get_model(obj)
    assert run_op(bpy.ops.orthoface.bind_face_mesh, model=obj.name).finished
    assert run_op(bpy.ops.orthoface.show_comparison, model=obj.name).finished
    coll = preview_ops.comparison_collection(obj)
    assert coll is not None and len([o for o in coll.objects if o.get("orthoface_comparison_role") == "face"]) == 3
    peak, first, last = _jaw_opening_edit(model, blend_data, obj)
    obj.orthoface.lock_forehead = True
    assert run_op(bpy.ops.orthoface.propagate_edits, model=obj.name).finished
    bpy.context.view_layer.update()                                  # the handler refreshes the edit panel
    bpy.context.scene.frame_set(peak)
    panels = {o.get("orthoface_comparison_panel"): o for o in coll.objects
              if o.get("orthoface_comparison_role") == "face"}
    jaw = model.names[model.region_components["jaw"][0]]
    lip = model.names[model.region_components["lower_lip"][0]]
    values = {p: _key_values(o, [jaw, lip]) for p, o in panels.items()}
    assert values["edit"][0] == pytest.approx(values["final"][0]) and abs(values["edit"][0] - values["original"][0]) > 2
    assert values["edit"][1] == pytest.approx(values["original"][1])        # the edit alone: no propagation
    assert abs(values["final"][1] - values["original"][1]) > 1e-3           # the final: the lips follow

    inside = tmp_path / "inside.png"
    out = run_op(bpy.ops.orthoface.render_preview, model=obj.name, frame_start=peak, filepath=str(inside),
                 resolution_x=960, resolution_y=320)
    assert out.finished, out
    image = _load_png(inside)
    assert image.std() > 0.05 and (image.max(axis=2) > 0.3).mean() > 0.1        # not blank: faces on a background
    original, edit, final = _panels(image)
    changed_edit, changed_final = (_changed(panel, original) for panel in (edit, final))
    rows = np.arange(original.shape[0]) / original.shape[0]
    # The jaw edit changes the lower face only; the forehead (locked) never changes. (Panels sit at sub-pixel
    # offsets from each other: silhouettes are left out, and changes are counted as fractions of a band.)
    upper, lower = rows < 0.20, (rows > 0.45) & (rows < 0.80)                 # the forehead (above the brows)
    print(f"changed pixels, upper/lower band: edit {changed_edit[upper].mean():.4f}/{changed_edit[lower].mean():.4f}, "
          f"final {changed_final[upper].mean():.4f}/{changed_final[lower].mean():.4f}")
    assert changed_edit[lower].mean() > 0.02 and changed_final[lower].mean() > 0.02
    assert changed_edit[upper].mean() < 0.002 and changed_final[upper].mean() < 0.002
    outside = tmp_path / "outside.png"
    assert run_op(bpy.ops.orthoface.render_preview, model=obj.name, frame_start=first + 2, filepath=str(outside),
                  resolution_x=960, resolution_y=320).finished
    original, edit, final = _panels(_load_png(outside))
    still = [_changed(panel, original).mean() for panel in (edit, final)]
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
    coll = preview_ops.comparison_collection(obj)
    assert all(o.hide_render for o in coll.objects if o.get("orthoface_comparison_role") == "face")
    assert run_op(bpy.ops.orthoface.hide_comparison, model=obj.name).finished
    assert preview_ops.comparison_collection(obj) is None


def test_eevee_engine_name_is_found_at_runtime(preview_ops):
    identifier = preview_ops.engine_identifier('EEVEE')
    assert identifier in ("BLENDER_EEVEE", "BLENDER_EEVEE_NEXT")
    assert identifier in {i.identifier for i in bpy.types.RenderSettings.bl_rna.properties["engine"].enum_items}


# ------------------------------------------------------------------------------------------ ICT on AnimFace

def _ict_object(blend_data, core, neutral, triangles):
    mesh = bpy.data.meshes.new("ICT Face")
    blend_data.set_mesh_geometry(mesh, core.axes.to_blender(neutral * 0.01), triangles)   # cm → m, Y up → Z up
    mesh.polygons.foreach_set("use_smooth", np.ones(len(mesh.polygons), dtype=bool))
    obj = bpy.data.objects.new("ICT Face", mesh)
    bpy.context.scene.collection.objects.link(obj)
    return obj


@pytest.mark.parametrize("take_name, region, direction", [("JawMoCap.c3d", "jaw", -1.0),
                                                          ("EyebrowsMoCap.c3d", "left_eyebrow", 1.0)])
def test_ict_face_on_animface_takes(scene, run_op, core, blend_data, model_ops, tmp_path, take_name, region,
                                    direction):
    """The documented alignment for a real take on the ICT face: a JSON mapping of the AnimFace labels to the ICT
    vertices where those markers sit (bench.bench_preview.ict_virtual_markers)."""
    path = animface_path(take_name)
    ict = load_ict()
    if ict is None:
        pytest.skip(f"shared data not found: {ICT_PATH}")
    assert run_op(bpy.ops.import_anim.facial_mocap, filepath=str(path), stabilize=True).finished
    coll = next(c for c in bpy.data.collections if c.get("orthoface_take"))
    assert run_op(bpy.ops.orthoface.auto_regions, take=coll.name).finished
    obj = build_and_project(run_op, coll)
    model = model_ops.get_model(obj)
    neutral, triangles, _ = ict
    face = _ict_object(blend_data, core, neutral, triangles)
    labels, indices = ict_virtual_markers(neutral)
    mapping = tmp_path / "ict_animface.json"
    mapping.write_text(json.dumps(dict(zip(labels, indices.tolist(), strict=True))))
    out = run_op(bpy.ops.orthoface.bind_face_mesh, model=obj.name, mesh=face.name, alignment='MAPPING',
                 mapping_path=str(mapping))
    assert out.finished, out
    rms_mm = float(face["orthoface_face_alignment"].split("residual RMS ")[1].split(" mm")[0])
    print(f"{take_name}: {face['orthoface_face_alignment']}")
    assert rms_mm < 20.0                   # a different person's face: proportions differ by several mm
    # The frame where the region's markers are furthest along ``direction`` (jaw down, brows up).
    frames, _ = blend_data.read_fcurve_keys(blend_data.find_fcurve(obj.data.shape_keys,
                                                                    blend_data.shape_key_data_path(model.names[0])))
    values = blend_data.read_shape_key_values(obj.data.shape_keys, model.names, frames)
    markers = model.reconstruct(model.values_to_weights(values)).reshape(len(frames), -1, 3)
    rows = [model.model_labels.index(m) for m in model.regions[region]]
    frame = int(frames[np.argmax(direction * markers[:, rows, 2].mean(axis=1))])
    assert run_op(bpy.ops.orthoface.show_comparison, model=obj.name).finished
    image_path = tmp_path / f"ict_{region}.png"
    assert run_op(bpy.ops.orthoface.render_preview, model=obj.name, frame_start=frame, filepath=str(image_path),
                  resolution_x=960, resolution_y=320).finished
    bpy.context.scene.frame_set(frame)
    moved = np.linalg.norm(_evaluated_vertices(face) - blend_data.vertex_positions(face.data), axis=1)
    assert moved.max() > 0.003 and np.isfinite(moved).all()
    print(f"{take_name} frame {frame}: {image_path}, max vertex motion {moved.max() * 1e3:.1f} mm")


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


def test_bind_operator_offers_the_alignment_choice(addon):
    """From the UI, Bind Face Mesh opens a dialog (invoke_props_dialog; headless cannot show it) whose draw, also
    the Adjust Last Operation panel's, holds the alignment, the mapping file and the driving."""
    from types import SimpleNamespace

    from test_panels import RecordingLayout

    cls = bpy.types.ORTHOFACE_OT_bind_face_mesh
    rna = bpy.ops.orthoface.bind_face_mesh.get_rna_type()
    assert {item.identifier for item in rna.properties["alignment"].enum_items} == {'AUTO', 'VERTEX_GROUPS',
                                                                                    'MAPPING'}
    assert {"mapping_path", "driving", "mesh"} <= set(rna.properties.keys())
    assert "invoke" in vars(cls) and "draw" in vars(cls)
    layout = RecordingLayout()
    cls.draw(SimpleNamespace(layout=layout, bl_rna=rna, mesh="User Face", alignment='MAPPING'), bpy.context)
    shown = [entry[2] for entry in layout.log if entry[0] == "prop"]
    assert shown == ["alignment", "mapping_path", "driving"]
    layout = RecordingLayout()
    cls.draw(SimpleNamespace(layout=layout, bl_rna=rna, mesh="", alignment='AUTO'), bpy.context)
    assert [entry[2] for entry in layout.log if entry[0] == "prop"] == ["driving"]          # the default head


def test_binding_keeps_the_users_own_shape_keys_and_their_animation(projected, run_op, core, blend_data, model_ops):
    take, obj = projected
    model = model_ops.get_model(obj)
    from mathutils import Matrix

    far, _ = _head_object(core, blend_data, "Far Head")                  # 1.6 m below the markers, same way up
    out = run_op(bpy.ops.orthoface.bind_face_mesh, model=obj.name, mesh=far.name, alignment='AUTO')
    assert out.finished and any("as placed" in m and "residual RMS 0." in m for m in out.messages("INFO"))
    head_obj, _ = _head_object(core, blend_data, "Own Head", Matrix.Translation((0.0, 0.0, 1.60)))
    head_obj.shape_key_add(name="Basis")
    smile = head_obj.shape_key_add(name="MySmile")
    smile.value = 0.5
    smile.keyframe_insert("value", frame=1)
    own_action = head_obj.data.shape_keys.animation_data.action
    out = run_op(bpy.ops.orthoface.bind_face_mesh, model=obj.name, mesh=head_obj.name, driving='ACTION',
                 alignment='AUTO')
    assert not out.finished and any("its own shape-key action" in m for m in out.messages("ERROR"))
    out = run_op(bpy.ops.orthoface.bind_face_mesh, model=obj.name, mesh=head_obj.name, alignment='AUTO')
    assert out.finished, out
    key = head_obj.data.shape_keys
    assert key.animation_data.action == own_action and key.key_blocks.get("MySmile") is not None
    assert [b.name for b in key.key_blocks][2:] == model.names


def test_the_comparison_follows_live_propagation(projected, run_op, model_ops, preview_ops, blend_data, addon):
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
        coll = preview_ops.comparison_collection(obj)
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



@pytest.mark.parametrize("stabilize", [True, False])
def test_default_head_on_the_animface_jaw_take(scene, run_op, core, blend_data, model_ops, preview_ops, tmp_path,
                                               stabilize):
    """A real take (41 markers, mm, Y up, a different layout from the demo's) binds to the default head: aligned by
    the model's region centroids onto the head's, refined by ICP on the skin; a jaw-open frame renders a face."""
    path = animface_path("JawMoCap.c3d")
    assert run_op(bpy.ops.import_anim.facial_mocap, filepath=str(path), stabilize=stabilize).finished
    coll = next(c for c in bpy.data.collections if c.get("orthoface_take"))
    assert run_op(bpy.ops.orthoface.auto_regions, take=coll.name).finished
    obj = build_and_project(run_op, coll)
    model = model_ops.get_model(obj)
    out = run_op(bpy.ops.orthoface.bind_face_mesh, model=obj.name)
    assert out.finished, out
    face = bpy.data.objects[f"{obj.name} Face"]
    text = face["orthoface_face_alignment"]
    assert "10 region centroids" in text, text
    rms_mm = float(text.split("residual RMS ")[1].split(" mm")[0])
    print(f"AnimFace JawMoCap on the default head (stabilised {stabilize}): {text}")
    assert rms_mm < 6.0                    # measured 4.2 mm: another person's face on a procedural head
    # Every marker anchors on the skin, none on an eyeball or in the mouth cavity.
    head = core.synth.default_head()
    plan = preview_ops.plan_bind(bpy.context, obj.name, "", 'AUTO', "")
    assert (head.parts[head.triangles[plan.binding.anchor_triangles, 0]] == 0).all()
    # Upper-lip markers anchor above the mouth slit, lower-lip and jaw markers below it (so the lips can part).
    slit_z = core.synth.MOUTH_Y
    anchors_y = plan.binding.anchors[:, 2]                               # Blender Z is the head's Y
    upper = [model.model_labels.index(m) for m in ("Mouth_Up", "Mouth_UpL1", "Mouth_UpR1")]
    lower = [model.model_labels.index(m) for m in model.regions["lower_lip"] + model.regions["jaw"]]
    assert anchors_y[upper].min() > slit_z > anchors_y[lower].max()
    if not stabilize:
        return
    # The jaw's widest opening on the take, rendered: the face moves there, and nothing flies off.
    frames, _ = blend_data.read_fcurve_keys(blend_data.find_fcurve(obj.data.shape_keys,
                                                                    blend_data.shape_key_data_path(model.names[0])))
    values = blend_data.read_shape_key_values(obj.data.shape_keys, model.names, frames)
    markers = model.reconstruct(model.values_to_weights(values)).reshape(len(frames), -1, 3)
    jaw = [model.model_labels.index(m) for m in model.regions["jaw"]]
    frame = int(frames[np.argmin(markers[:, jaw, 2].mean(axis=1))])
    bpy.context.scene.frame_set(frame)
    moved = np.linalg.norm(_evaluated_vertices(face) - blend_data.vertex_positions(face.data), axis=1)
    scale = float(abs(np.linalg.det(np.asarray(face.matrix_world)[:3, :3])) ** (1 / 3))      # head units → m
    print(f"jaw-open frame {frame}: max vertex motion {moved.max() * scale * 1e3:.1f} mm")
    assert 0.003 < moved.max() * scale < 0.05 and np.isfinite(moved).all()
    assert run_op(bpy.ops.orthoface.show_comparison, model=obj.name).finished
    image_path = tmp_path / "default_head_jaw_open.png"
    assert run_op(bpy.ops.orthoface.render_preview, model=obj.name, frame_start=frame, filepath=str(image_path),
                  resolution_x=720, resolution_y=240).finished
    image = _load_png(image_path)
    assert image.std() > 0.05 and (image.max(axis=2) > 0.3).mean() > 0.1
    print(f"rendered {image_path}")


def test_automatic_alignment_of_a_mesh_in_centimetres(scene, run_op, core, blend_data, model_ops, preview_ops):
    """The ICT face as an OBJ import leaves it: centimetres as Blender units, 100× the markers' size. Automatic
    alignment finds the scale (it used to shrink the markers to a point) and reports the residual in the capture's
    millimetres."""
    ict = load_ict()
    if ict is None:
        pytest.skip(f"shared data not found: {ICT_PATH}")
    path = animface_path("JawMoCap.c3d")
    assert run_op(bpy.ops.import_anim.facial_mocap, filepath=str(path), stabilize=True).finished
    coll = next(c for c in bpy.data.collections if c.get("orthoface_take"))
    assert run_op(bpy.ops.orthoface.auto_regions, take=coll.name).finished
    obj = build_and_project(run_op, coll)
    neutral, triangles, _ = ict
    mesh = bpy.data.meshes.new("ICT cm")
    blend_data.set_mesh_geometry(mesh, core.axes.to_blender(neutral), triangles)        # cm, Y up → Z up
    face = bpy.data.objects.new("ICT cm", mesh)
    bpy.context.scene.collection.objects.link(face)
    out = run_op(bpy.ops.orthoface.bind_face_mesh, model=obj.name, mesh=face.name, alignment='AUTO')
    assert out.finished, out
    text = face["orthoface_face_alignment"]
    print(f"ICT in cm, Automatic: {text}")
    rms_mm = float(text.split("residual RMS ")[1].split(" mm")[0])
    assert 0.5 < rms_mm < 5.0                                    # measured 2.7 mm; not 0, not 270
    matrix = np.asarray(face["orthoface_face_alignment_matrix"]).reshape(4, 4)[:3, :3]
    scale = abs(np.linalg.det(matrix)) ** (1 / 3)
    assert 80 < scale < 125                                      # m → cm, give or take the other person's size
    assert np.degrees(np.arccos(np.clip((np.trace(matrix / scale) - 1) / 2, -1, 1))) < 30     # upright


def test_render_with_faces_asked_but_none_bound_renders_points_and_warns(projected, run_op, preview_ops, tmp_path):
    take, obj = projected
    path = tmp_path / "points.png"
    out = run_op(bpy.ops.orthoface.render_preview, model=obj.name, display='FACE', filepath=str(path),
                 resolution_x=192, resolution_y=64)
    assert out.finished and path.exists(), out
    assert any("rendered the marker points instead of faces" in m and "Bind Face Mesh" in m
               for m in out.messages("WARNING")), out
    assert preview_ops.comparison_collection(obj)["orthoface_comparison_role"] == 'POINTS'
    out = run_op(bpy.ops.orthoface.render_preview, model=obj.name, display='POINTS', filepath=str(path),
                 resolution_x=192, resolution_y=64)
    assert out.finished and not out.messages("WARNING"), out
