"""operators/bind.py in headless Blender: bind a face mesh (the sample face, the demo head, the user's), align it,
drive it."""

import json

import bpy
import numpy as np
import pytest
from conftest import animface_path, scene_state
from face_helpers import (
    evaluated_vertices,
    head_object,
    ict_object,
    key_values,
    load_png,
    rms_mm,
)
from test_model_ops import build_and_project

from bench.bench_preview import ICT_PATH, ict_virtual_markers, load_ict


def test_bind_default_head_drivers_follow_the_model(projected, run_op, core, blend_data, model_ops, bind_ops):
    take, obj = projected
    model = model_ops.get_model(obj)
    out = run_op(bpy.ops.orthoface.bind_face_mesh, model=obj.name, default_face='DEMO_HEAD')
    assert out.finished, out
    assert any("residual RMS" in m and "mm" in m for m in out.messages("INFO"))
    face = bpy.data.objects[f"{obj.name} Face"]
    blocks = face.data.shape_keys.key_blocks
    assert [b.name for b in blocks] == ["Basis"] + model.names
    assert bind_ops.bound_faces(obj) == [face]
    # The face's skin sits on the markers (the default head was placed by the demo labels), within 2 mm.
    markers = np.asarray(obj.matrix_world) @ np.c_[model.mean.reshape(-1, 3), np.ones(len(model.model_labels))].T
    basis = blend_data.vertex_positions(face.data)
    world = (np.asarray(face.matrix_world) @ np.c_[basis, np.ones(len(basis))].T).T[:, :3]
    _, _, _, distance = core.surface.SurfaceIndex(world, bind_ops.mesh_triangles(face.data)).nearest(markers[:3].T)
    assert distance.max() < 0.002
    # Scrubbing: the face's values equal the model's on every frame, and its mesh is basis + Σ value·delta.
    for frame in (5, 40, 90):
        bpy.context.scene.frame_set(frame)
        values = key_values(obj, model.names)
        assert np.allclose(key_values(face, model.names), values, atol=1e-6)
    rest = np.array([[v.co[:] for v in blocks["Basis"].data]]).reshape(-1, 3)
    deltas = np.array([[v.co[:] for v in blocks[name].data] for name in model.names]) - rest
    expected = rest + np.einsum("k,knj->nj", values, deltas)
    assert np.abs(evaluated_vertices(face) - expected).max() < 1e-5
    # Binding again replaces the default head rather than adding another.
    assert run_op(bpy.ops.orthoface.bind_face_mesh, model=obj.name, default_face='DEMO_HEAD').finished
    face = bpy.data.objects[f"{obj.name} Face"]
    assert len(bind_ops.bound_faces(obj)) == 1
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
        assert np.allclose(key_values(face, model.names), key_values(obj, model.names), atol=1e-6)

def test_bind_refusals_change_nothing(projected, run_op, core, blend_data):
    take, obj = projected
    flat = bpy.data.meshes.new("points only")
    blend_data.set_mesh_geometry(flat, np.random.default_rng(0).normal(size=(10, 3)))
    bpy.context.scene.collection.objects.link(bpy.data.objects.new("Points", flat))
    head, _ = head_object(core, blend_data)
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
    head_obj, head = head_object(core, blend_data, "User Head", placement)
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
        assert rms_mm(head_obj) < 4.0                          # vertices stand in for surface points (≤ ~1 mm apart)
    del markers
    # Auto: roughly placed is enough.
    out = run_op(bpy.ops.orthoface.bind_face_mesh, model=obj.name, mesh=head_obj.name, alignment='AUTO')
    assert out.finished, out
    assert rms_mm(head_obj) < 1.0
    assert [b.name for b in head_obj.data.shape_keys.key_blocks] == ["Basis"] + model.names   # rebound in place

def test_bind_operator_offers_the_alignment_choice(addon):
    """From the UI, Bind Face Mesh opens a dialog (invoke_props_dialog; headless cannot show it) whose draw, also
    the Adjust Last Operation panel's, holds the alignment, the mapping file and the driving."""
    from types import SimpleNamespace

    from test_panels import RecordingLayout

    cls = bpy.types.ORTHOFACE_OT_bind_face_mesh
    rna = bpy.ops.orthoface.bind_face_mesh.get_rna_type()
    assert {item.identifier for item in rna.properties["alignment"].enum_items} == {'AUTO', 'AS_PLACED',
                                                                                    'VERTEX_GROUPS', 'MAPPING'}
    assert {"mapping_path", "driving", "mesh", "default_face"} <= set(rna.properties.keys())
    assert "invoke" in vars(cls) and "draw" in vars(cls)
    layout = RecordingLayout()
    cls.draw(SimpleNamespace(layout=layout, bl_rna=rna, mesh="User Face", alignment='MAPPING'), bpy.context)
    shown = [entry[2] for entry in layout.log if entry[0] == "prop"]
    assert shown == ["alignment", "mapping_path", "driving"]
    layout = RecordingLayout()
    cls.draw(SimpleNamespace(layout=layout, bl_rna=rna, mesh="", alignment='AUTO'), bpy.context)
    assert [entry[2] for entry in layout.log if entry[0] == "prop"] == ["default_face", "driving"]   # no mesh

def test_binding_keeps_the_users_own_shape_keys_and_their_animation(projected, run_op, core, blend_data, model_ops):
    take, obj = projected
    model = model_ops.get_model(obj)
    from mathutils import Matrix

    far, _ = head_object(core, blend_data, "Far Head")                  # 1.6 m below the markers, same way up
    out = run_op(bpy.ops.orthoface.bind_face_mesh, model=obj.name, mesh=far.name, alignment='AUTO')
    assert out.finished and any("as placed" in m and "residual RMS 0." in m for m in out.messages("INFO"))
    head_obj, _ = head_object(core, blend_data, "Own Head", Matrix.Translation((0.0, 0.0, 1.60)))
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

@pytest.mark.parametrize("stabilize", [True, False])
def test_default_head_on_the_animface_jaw_take(scene, run_op, core, blend_data, model_ops, bind_ops, tmp_path,
                                               stabilize):
    """A real take (41 markers, mm, Y up, a different layout from the demo's) binds to the default head: aligned by
    the model's region centroids onto the head's, refined by ICP on the skin; a jaw-open frame renders a face."""
    path = animface_path("JawMoCap.c3d")
    assert run_op(bpy.ops.import_anim.facial_mocap, filepath=str(path), stabilize=stabilize).finished
    coll = next(c for c in bpy.data.collections if c.get("orthoface_take"))
    assert run_op(bpy.ops.orthoface.auto_regions, take=coll.name).finished
    obj = build_and_project(run_op, coll)
    model = model_ops.get_model(obj)
    out = run_op(bpy.ops.orthoface.bind_face_mesh, model=obj.name, default_face='DEMO_HEAD')
    assert out.finished, out
    face = bpy.data.objects[f"{obj.name} Face"]
    text = face["orthoface_face_alignment"]
    assert "10 region centroids" in text, text
    residual_mm = float(text.split("residual RMS ")[1].split(" mm")[0])
    print(f"AnimFace JawMoCap on the default head (stabilised {stabilize}): {text}")
    assert residual_mm < 6.0                    # measured 4.2 mm: another person's face on a procedural head
    # Every marker anchors on the skin, none on an eyeball or in the mouth cavity.
    head = core.synth.default_head()
    plan = bind_ops.plan_bind(bpy.context, obj.name, "", 'AUTO', "", 'DEMO_HEAD')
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
    moved = np.linalg.norm(evaluated_vertices(face) - blend_data.vertex_positions(face.data), axis=1)
    scale = float(abs(np.linalg.det(np.asarray(face.matrix_world)[:3, :3])) ** (1 / 3))      # head units → m
    print(f"jaw-open frame {frame}: max vertex motion {moved.max() * scale * 1e3:.1f} mm")
    assert 0.003 < moved.max() * scale < 0.05 and np.isfinite(moved).all()
    assert run_op(bpy.ops.orthoface.show_comparison, model=obj.name).finished
    image_path = tmp_path / "default_head_jaw_open.png"
    assert run_op(bpy.ops.orthoface.render_preview, model=obj.name, frame_start=frame, filepath=str(image_path),
                  resolution_x=720, resolution_y=240).finished
    image = load_png(image_path)
    assert image.std() > 0.05 and (image.max(axis=2) > 0.3).mean() > 0.1
    print(f"rendered {image_path}")

def test_automatic_alignment_of_a_mesh_in_centimetres(scene, run_op, core, blend_data, model_ops):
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
    residual_mm = float(text.split("residual RMS ")[1].split(" mm")[0])
    assert 0.5 < residual_mm < 5.0                                    # measured 2.7 mm; not 0, not 270
    matrix = np.asarray(face["orthoface_face_alignment_matrix"]).reshape(4, 4)[:3, :3]
    scale = abs(np.linalg.det(matrix)) ** (1 / 3)
    assert 80 < scale < 125                                      # m → cm, give or take the other person's size
    assert np.degrees(np.arccos(np.clip((np.trace(matrix / scale) - 1) / 2, -1, 1))) < 30     # upright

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
    face = ict_object(blend_data, core, neutral, triangles)
    labels, indices = ict_virtual_markers(neutral)
    mapping = tmp_path / "ict_animface.json"
    mapping.write_text(json.dumps(dict(zip(labels, indices.tolist(), strict=True))))
    out = run_op(bpy.ops.orthoface.bind_face_mesh, model=obj.name, mesh=face.name, alignment='MAPPING',
                 mapping_path=str(mapping))
    assert out.finished, out
    print(f"{take_name}: {face['orthoface_face_alignment']}")
    assert rms_mm(face) < 20.0                   # a different person's face: proportions differ by several mm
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
    moved = np.linalg.norm(evaluated_vertices(face) - blend_data.vertex_positions(face.data), axis=1)
    assert moved.max() > 0.003 and np.isfinite(moved).all()
    print(f"{take_name} frame {frame}: {image_path}, max vertex motion {moved.max() * 1e3:.1f} mm")


# ------------------------------------------------------------------------------------------ the sample face

@pytest.mark.parametrize("take_name", ["JawMoCap.c3d", "CheeksMoCap.c3d", "EyebrowsMoCap.c3d"])
def test_the_sample_face_binds_to_every_animface_take_by_default(scene, run_op, core, blend_data, model_ops, bind_ops,
                                                                 take_name):
    """No mesh given: the sample face, placed by its AnimFace landmarks. The residual stays under a bound measured
    on the three takes; on the take's frame of largest motion the face moves the way the markers do and about as
    far; the parts no marker reaches (the back of the neck, the eyeballs, the mouth cavity) do not move."""
    assert run_op(bpy.ops.import_anim.facial_mocap, filepath=str(animface_path(take_name)), stabilize=True).finished
    coll = next(c for c in bpy.data.collections if c.get("orthoface_take"))
    assert run_op(bpy.ops.orthoface.auto_regions, take=coll.name).finished
    obj = build_and_project(run_op, coll)
    model = model_ops.get_model(obj)
    out = run_op(bpy.ops.orthoface.bind_face_mesh, model=obj.name)
    assert out.finished, out
    face = bpy.data.objects[f"{obj.name} Face"]
    print(f"{take_name}: {face['orthoface_face_alignment']}")
    assert "sample face, 36 marker correspondences" in face["orthoface_face_alignment"]
    assert rms_mm(face) < 3.5                                   # measured 2.5-2.8 mm RMS
    plan = bind_ops.plan_bind(bpy.context, obj.name, "", 'AUTO', "")
    parts = core.sample_face.preview_face(core.sample_face.load_sample_face()).parts
    assert (parts[plan.triangles[plan.binding.anchor_triangles, 0]] == 0).all()       # anchors on the skin
    # The frame of largest motion: each marker's displacement against the face's at its anchor.
    snapshot = model_ops.load_stored(obj, "orthoface_weights_snapshot")
    frame = core.comparison.largest_motion_frame(snapshot["frames"], snapshot["weights"])
    bpy.context.scene.frame_set(frame)
    values = np.array([obj.data.shape_keys.key_blocks[n].value for n in model.names])
    marker_motion = (model.values_to_weights(values[None]) @ model.basis).reshape(-1, 3)      # model space
    to_world = np.asarray(obj.matrix_world)[:3, :3]
    marker_world = marker_motion @ to_world.T
    moved = evaluated_vertices(face) - blend_data.vertex_positions(face.data)
    face_world = moved @ np.asarray(face.matrix_world)[:3, :3].T
    anchor_motion = np.einsum("mk,mkj->mj", plan.binding.anchor_barycentric,
                              face_world[plan.triangles[plan.binding.anchor_triangles]])
    big = np.linalg.norm(marker_world, axis=1) > 0.5 * np.linalg.norm(marker_world, axis=1).max()
    cosine = (anchor_motion[big] * marker_world[big]).sum(1) / (
        np.linalg.norm(anchor_motion[big], axis=1) * np.linalg.norm(marker_world[big], axis=1))
    ratio = np.linalg.norm(anchor_motion[big], axis=1) / np.linalg.norm(marker_world[big], axis=1)
    print(f"  frame {frame}: largest marker motion {np.linalg.norm(marker_world, axis=1).max() * 1e3:.1f} mm, "
          f"direction cosine min {cosine.min():.3f}, size ratio {ratio.min():.2f}-{ratio.max():.2f}")
    assert cosine.min() > 0.95 and ratio.min() > 0.8 and ratio.max() < 1.2
    assert np.abs(moved[parts > 0]).max() < 1e-7                                 # eyeballs, mouth cavity
    # The lips part cleanly: across the mouth, the upper lip's inner edge stays above the lower lip's.
    sample = core.sample_face.load_sample_face()
    mouth = sorted(core.sample_face.boundary_loops(sample.triangles), key=len)[2]
    rest = sample.vertices[mouth]
    now = rest + moved[mouth]
    upper = rest[:, 2] > rest[:, 2].mean()
    for x in np.linspace(-0.015, 0.015, 7):
        near = np.abs(rest[:, 0] - x) < 0.004
        gap = now[near & upper, 2].min() - now[near & ~upper, 2].max()
        assert gap > -0.0005, (x, gap)                                            # no crossing (0.5 mm slack)
    far = plan.binding.falloff[:len(parts)] == 0
    assert far.sum() > 500 and np.abs(moved[far]).max() < 1e-7                  # the neck, the ears, the scalp


def _smooth_mesh(name, vertices, triangles, blend_data):
    mesh = bpy.data.meshes.new(name)
    blend_data.set_mesh_geometry(mesh, vertices, triangles)
    obj = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    return obj


@pytest.mark.parametrize("shape", ["sphere", "cylinder", "mediapipe"])
def test_a_smooth_mesh_placed_over_a_real_takes_markers_binds(scene, run_op, core, blend_data, model_ops, shape):
    """The issue's refusal: a smooth mesh placed over the markers, of their size, facing the same way. Automatic
    keeps the placement (a warning gives the residual when the shape differs); As Placed reports the distances."""
    from meshes import cylinder_over, mediapipe_over, sphere_over

    assert run_op(bpy.ops.import_anim.facial_mocap, filepath=str(animface_path("JawMoCap.c3d")),
                  stabilize=True).finished
    coll = next(c for c in bpy.data.collections if c.get("orthoface_take"))
    assert run_op(bpy.ops.orthoface.auto_regions, take=coll.name).finished
    obj = build_and_project(run_op, coll)
    model = model_ops.get_model(obj)
    markers = model.mean.reshape(-1, 3) @ np.asarray(obj.matrix_world)[:3, :3].T + np.asarray(obj.matrix_world)[:3, 3]
    make = {"sphere": sphere_over, "cylinder": cylinder_over, "mediapipe": mediapipe_over}[shape]
    mesh = _smooth_mesh(shape, *make(markers), blend_data)
    out = run_op(bpy.ops.orthoface.bind_face_mesh, model=obj.name, mesh=mesh.name, alignment='AUTO')
    assert out.finished, out
    assert "as placed" in mesh["orthoface_face_alignment"]
    warnings = out.messages("WARNING")
    assert not warnings or all("kept as placed" in m and "mm RMS" in m for m in warnings)
    out = run_op(bpy.ops.orthoface.bind_face_mesh, model=obj.name, mesh=mesh.name, alignment='AS_PLACED')
    assert out.finished, out
    text = mesh["orthoface_face_alignment"]
    assert text.startswith("as placed: scale 1,") and "residual RMS" in text
    print(f"{shape}: {text}; {out.messages('INFO')[-1]}")


def test_bind_after_a_model_shape_key_was_deleted_says_rebuild_it(projected, run_op, model_ops):
    take, obj = projected
    model = model_ops.get_model(obj)
    obj.shape_key_remove(obj.data.shape_keys.key_blocks[model.names[4]])
    before = scene_state()
    out = run_op(bpy.ops.orthoface.bind_face_mesh, model=obj.name)
    assert not out.finished and any(model.names[4] in m and "rebuild it" in m for m in out.messages("ERROR")), out
    assert scene_state() == before and f"{obj.name} Face" not in bpy.data.objects
