"""Helpers of the face-preview tests (tests/blender/test_bind_ops.py, test_comparison_ops.py, test_render_ops.py,
test_sample_face_ops.py): evaluated meshes, shape-key values, an edit, reading renders (fixtures: conftest.py)."""

import bpy
import numpy as np


def rms_mm(face) -> float:
    """The residual RMS (mm) a bound face's alignment summary gives."""
    return float(face["orthoface_face_alignment"].split("residual RMS ")[1].split(" mm")[0])


def evaluated_vertices(obj):
    evaluated = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
    mesh = evaluated.to_mesh()
    out = np.empty(3 * len(mesh.vertices), dtype=np.float32)
    mesh.vertices.foreach_get("co", out)
    evaluated.to_mesh_clear()
    return out.reshape(-1, 3).astype(np.float64)

def key_values(obj, names):
    return np.array([obj.data.shape_keys.key_blocks[name].value for name in names])

def jaw_opening_edit(model, blend_data, obj, sigmas=3.0):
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

def head_object(core, blend_data, name="Head", matrix=None):
    head = core.synth.default_head()
    mesh = bpy.data.meshes.new(name)
    blend_data.set_mesh_geometry(mesh, core.axes.to_blender(head.vertices), head.triangles)
    obj = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    if matrix is not None:
        obj.matrix_world = matrix
    return obj, head

def load_png(path):
    image = bpy.data.images.load(str(path))
    pixels = np.empty(image.size[0] * image.size[1] * 4, dtype=np.float32)
    image.pixels.foreach_get(pixels)
    shape = (image.size[1], image.size[0], 4)
    bpy.data.images.remove(image)
    return pixels.reshape(shape)[::-1, :, :3]                   # top row first

def panels(image):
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

def changed(panel, reference, margin=2):
    """Pixels inside both faces (``margin`` px away from any silhouette) whose colour differs by over 4%."""
    inside = (panel.max(axis=2) > 0.15) & (reference.max(axis=2) > 0.15)
    interior = inside.copy()
    for axis in (0, 1):
        for shift in range(-margin, margin + 1):
            interior &= np.roll(inside, shift, axis=axis)
    return interior & (np.abs(panel - reference).max(axis=2) > 0.04)

def ict_object(blend_data, core, neutral, triangles):
    mesh = bpy.data.meshes.new("ICT Face")
    blend_data.set_mesh_geometry(mesh, core.axes.to_blender(neutral * 0.01), triangles)   # cm → m, Y up → Z up
    mesh.polygons.foreach_set("use_smooth", np.ones(len(mesh.polygons), dtype=bool))
    obj = bpy.data.objects.new("ICT Face", mesh)
    bpy.context.scene.collection.objects.link(obj)
    return obj
