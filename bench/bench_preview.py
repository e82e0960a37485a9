"""Face previews: binding a face mesh to the markers (core.bind), on the ICT face and the default head.

Rows: binding time of the 9,409-vertex ICT face to 41 (the AnimFace layout) and 90 virtual markers, against the
textbook Euclidean RBF (scipy ``RBFInterpolator``, thin-plate spline + affine) as the baseline; the error of the
deformed face against ICT's true expression meshes, in mm; lip leakage; and the default head's binding time.

``ict_virtual_markers`` is also what tests/core/test_bind.py uses: virtual markers on ICT vertices placed as the
AnimFace markers are (forehead, brows, eye rims, nose, cheeks, lips, chin), so expressions with a known true mesh
can drive them.
"""

from __future__ import annotations

import time

import numpy as np

import core
from bench.common import SHARED_DATA, Row, best_time, print_table
from core import bind, sample_face

ICT_PATH = SHARED_DATA / "ict_face" / "ict_face_expressions.npz"
ICT_UNIT_MM = 10.0                        # the ICT face is in centimetres

# Frontal (x, y) targets in ICT centimetres for the AnimFace labels, the subject's left (+X) side (right-side labels
# mirror them): the sample face's landmark places (core.sample_face, in metres and Blender's (x, z)).
_ICT_LEFT_TARGETS = {label: (100.0 * x, 100.0 * z) for label, (x, z) in sample_face.ANIMFACE_LEFT_PLACES.items()}
_RIGHT_NAMES = sample_face.RIGHT_LABELS
# The expressions the tests and this benchmark check, as sums of ICT's ARKit-style shapes.
ICT_EXPRESSIONS = {
    "jaw open": ("jawOpen",),
    "smile": ("mouthSmile_L", "mouthSmile_R"),
    "brow raise (inner)": ("browInnerUp_L", "browInnerUp_R"),
    "brow raise (outer)": ("browOuterUp_L", "browOuterUp_R"),
    "lip pucker": ("mouthPucker",),
}


def load_ict():
    """(neutral (N, 3), triangles (T, 3), {name: delta (N, 3)}) of the shared ICT face, or None if absent."""
    if not ICT_PATH.exists():
        return None
    with np.load(ICT_PATH, allow_pickle=False) as data:
        neutral, triangles = data["neutral"].astype(np.float64), data["triangles"].astype(np.int64)
        names, deltas = [str(n) for n in data["expression_names"]], data["deltas"].astype(np.float64)
    if neutral.shape != (9409, 3) or deltas.shape[1:] != neutral.shape or len(names) != deltas.shape[0]:
        raise ValueError(f"{ICT_PATH}: unexpected array shapes {neutral.shape}, {deltas.shape}")
    return neutral, triangles, dict(zip(names, deltas, strict=True))


def ict_expression(deltas: dict, name: str) -> np.ndarray:
    return sum(deltas[part] for part in ICT_EXPRESSIONS[name])


def ict_virtual_markers(neutral: np.ndarray, extra: int = 0) -> tuple[list[str], np.ndarray]:
    """(labels, vertex indices): the front-most ICT vertex within 2.5 mm (frontally) of each AnimFace target,
    plus ``extra`` markers spread by farthest-point sampling over the face between the others."""
    targets = dict(_ICT_LEFT_TARGETS)
    for label, (x, y) in _ICT_LEFT_TARGETS.items():
        if x > 0:
            targets[_RIGHT_NAMES.get(label, "R" + label[1:])] = (-x, y)
    labels, indices = [], []
    for label, (x, y) in targets.items():
        near = np.flatnonzero(np.hypot(neutral[:, 0] - x, neutral[:, 1] - y) < 0.25)
        labels.append(label)
        indices.append(int(near[np.argmax(neutral[near, 2])]))
    if extra:
        placed = neutral[indices]
        lo, hi = placed.min(axis=0), placed.max(axis=0)
        # Candidates: the front of the face inside the markers' frontal box, off the mouth and eye openings.
        face = np.flatnonzero((neutral[:, 0] > lo[0]) & (neutral[:, 0] < hi[0]) & (neutral[:, 1] > lo[1])
                              & (neutral[:, 1] < hi[1]) & (neutral[:, 2] > 8.0))
        distance = np.linalg.norm(neutral[face, None] - placed[None], axis=2).min(axis=1)
        for k in range(extra):
            pick = int(np.argmax(distance))
            labels.append(f"Extra{k + 1:02d}")
            indices.append(int(face[pick]))
            distance = np.minimum(distance, np.linalg.norm(neutral[face] - neutral[face[pick]], axis=1))
    return labels, np.asarray(indices)


def ict_errors(binding: bind.Binding, neutral, deltas, indices, face) -> dict[str, tuple[float, float]]:
    """Per checked expression: (RMS, max) mm error of the deformed face against ICT's true mesh on ``face``."""
    out = {}
    for name in ICT_EXPRESSIONS:
        delta = ict_expression(deltas, name)
        error = np.linalg.norm(binding.deform(delta[indices]) - delta, axis=1)[face] * ICT_UNIT_MM
        out[name] = (float(np.sqrt((error ** 2).mean())), float(error.max()))
    return out


def ict_face_vertices(binding: bind.Binding) -> np.ndarray:
    """The face the markers span: vertices within the falloff's inner radius of a marker."""
    return binding.falloff >= 1.0


def _timed(fn):
    start = time.perf_counter()
    result = fn()
    return time.perf_counter() - start, result


def main():
    rows = []
    ict = load_ict()
    if ict is None:
        print(f"\n### Preview: skipped (shared data not found: {ICT_PATH})")
    else:
        neutral, triangles, deltas = ict
        for extra in (0, 49):
            labels, indices = ict_virtual_markers(neutral, extra)
            markers = neutral[indices]
            ours, binding = _timed(lambda m=markers: bind.bind(neutral, triangles, m))
            base, baseline = _timed(lambda m=markers: bind.bind(neutral, triangles, m, method="rbf",
                                                                  metric="euclidean"))
            rows.append(Row(f"bind ICT face (9,409 vertices) to {len(labels)} markers", ours, base,
                            note="biharmonic on the mesh; baseline: Euclidean thin-plate RBF (scipy)"))
            if extra:
                continue
            face = ict_face_vertices(binding)
            geodesic = bind.bind(neutral, triangles, markers, method="rbf")
            ours_errors = ict_errors(binding, neutral, deltas, indices, face)
            base_errors = ict_errors(baseline, neutral, deltas, indices, face)
            geodesic_errors = ict_errors(geodesic, neutral, deltas, indices, face)
            for name in ICT_EXPRESSIONS:
                rows.append(Row(f"ICT {name}: RMS error over the face, 41 markers", ours_errors[name][0],
                                base_errors[name][0], unit="mm",
                                note=f"max {ours_errors[name][1]:.1f} mm (baseline {base_errors[name][1]:.1f}); "
                                     f"geodesic RBF {geodesic_errors[name][0]:.2f} mm"))
            regions = core.regions.auto_assign(labels).region_map()
            for source, target in (("upper_lip", "lower_lip"), ("lower_lip", "upper_lip")):
                rows.append(Row(f"ICT lip leakage {source} → {target}",
                                bind.region_leakage(binding, labels, regions, source, target),
                                bind.region_leakage(baseline, labels, regions, source, target), unit="",
                                note="mean motion of the other lip's vertices per unit lip-marker motion"))
    head = core.synth.default_head()
    labels, rest = core.synth.demo_rest_pose()
    modelled = [i for i, label in enumerate(labels) if label not in core.synth.REFERENCE_LABELS]
    labels, rest = [labels[i] for i in modelled], rest[modelled]
    ours, binding = _timed(lambda: bind.bind(head.vertices, head.triangles, rest))
    rows.append(Row(f"bind the default head ({len(head.vertices):,} vertices) to {len(labels)} markers", ours,
                    note=f"lip leakage {bind.region_leakage(binding, labels, _demo_lip_regions(labels)):.3f}"))
    print_table("Preview: binding a face mesh to the markers", rows)
    print_table("Preview in Blender: playback and rendering", blender_rows())


PLAYBACK_FRAMES = 240


def _playback_per_frame(bpy, scene, n_frames=PLAYBACK_FRAMES) -> float:
    """Best-of-3 wall time per frame of stepping through ``n_frames`` frames (animation and drivers evaluated)."""
    def run():
        for frame in range(1, n_frames + 1):
            scene.frame_set(frame)
    run()                                                   # warm caches
    best = float("inf")
    for _ in range(3):
        start = time.perf_counter()
        run()
        best = min(best, (time.perf_counter() - start) / n_frames)
    return best


def blender_rows() -> list:
    """Playback cost of a bound face per frame (drivers vs a shared action, over the model alone), and the time of
    a three-panel Workbench preview at 1920x640 (baseline: one panel at 640x640)."""
    import tempfile
    from pathlib import Path

    from cli.headless import addon_module, bpy, enable_addon

    enable_addon()
    bpy.ops.wm.read_homefile(use_empty=True)
    blend_data, model_data = addon_module("operators.blend_data"), addon_module("operators.model_data")
    folder = Path(tempfile.mkdtemp(prefix="orthoface_bench_preview_"))
    take = core.synth.demo_take(seconds=10.0, rate=60.0)
    core.mocap.write(take, str(folder / "demo.c3d"))
    bpy.ops.import_anim.facial_mocap(filepath=str(folder / "demo.c3d"))
    coll = bpy.data.collections["demo"]
    bpy.ops.orthoface.auto_regions(take=coll.name)
    bpy.ops.orthoface.build_model(take=coll.name)
    model_obj = bpy.data.objects[f"{coll.name} Model"]
    bpy.ops.orthoface.project_take(take=coll.name, model=model_obj.name)
    scene = bpy.context.scene
    alone = _playback_per_frame(bpy, scene)
    bpy.ops.orthoface.bind_face_mesh(model=model_obj.name)
    face = bpy.data.objects[f"{model_obj.name} Face"]
    names = model_data.get_model(model_obj).names
    drivers = _playback_per_frame(bpy, scene)
    blend_data.drive_shape_keys(face.data.shape_keys, model_data.model_key(model_obj), names, 'ACTION')
    shared = _playback_per_frame(bpy, scene)
    blend_data.drive_shape_keys(face.data.shape_keys, model_data.model_key(model_obj), names, 'DRIVERS')
    vertices = len(face.data.vertices)
    rows = [
        Row(f"playback per frame, the sample face ({vertices:,} vertices) driven by drivers", drivers, alone,
            note=f"baseline: the points-only scene (take and model); {len(names)} drivers, one variable each"),
        Row("playback per frame, face sharing the model's action", shared, alone,
            note=f"drivers / shared action = {drivers / shared:.2f}"),
    ]
    bpy.ops.orthoface.show_comparison(model=model_obj.name)
    path = folder / "preview.png"
    bpy.ops.orthoface.render_preview(model=model_obj.name, frame_start=300, filepath=str(path))   # warm up
    three = best_time(lambda: bpy.ops.orthoface.render_preview(model=model_obj.name, frame_start=300,
                                                             filepath=str(path)), repeat=3)
    one = best_time(lambda: _render_face_alone(bpy, scene, face, folder / "one.png"), repeat=3)
    rows.append(Row("three-panel Workbench preview at 1920x640 (one frame)", three, one,
                    note="baseline: the bound face alone at 640x640, same engine"))
    rows.extend(_animface_bind_rows(bpy))
    return rows


def _animface_bind_rows(bpy) -> list:
    """Bind Face Mesh with no mesh on the AnimFace JawMoCap model: the sample face (its placement by the AnimFace
    labels, the binding and the shape keys written) against the demo head (placed by region centroids)."""
    path = SHARED_DATA / "animface" / "JawMoCap.c3d"
    if not path.exists():
        return []
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.import_anim.facial_mocap(filepath=str(path), stabilize=True)
    coll = next(c for c in bpy.data.collections if c.get("orthoface_take"))
    bpy.ops.orthoface.auto_regions(take=coll.name)
    bpy.ops.orthoface.build_model(take=coll.name)
    model_obj = bpy.data.objects[f"{coll.name} Model"]
    bpy.ops.orthoface.project_take(take=coll.name, model=model_obj.name)
    times = {face: best_time(lambda f=face: bpy.ops.orthoface.bind_face_mesh(model=model_obj.name, default_face=f),
                             repeat=3) for face in ("SAMPLE_FACE", "DEMO_HEAD")}
    bpy.ops.orthoface.bind_face_mesh(model=model_obj.name)
    face = bpy.data.objects[f"{model_obj.name} Face"]
    return [Row("Bind Face Mesh: the sample face on JawMoCap (36 markers)", times["SAMPLE_FACE"], times["DEMO_HEAD"],
                note=f"baseline: the demo head; {face['orthoface_face_alignment']}")]


def _render_face_alone(bpy, scene, face, path):
    camera = scene.camera
    render = scene.render
    saved = (render.engine, render.resolution_x, render.resolution_y, render.filepath)
    coll = next(c for c in bpy.data.collections if c.get("orthoface_comparison"))
    for obj in coll.objects:
        obj.hide_render = True
    render.engine, render.resolution_x, render.resolution_y = "BLENDER_WORKBENCH", 640, 640
    if camera is None:
        camera = bpy.data.objects.new("bench camera", bpy.data.cameras.new("bench camera"))
        scene.collection.objects.link(camera)
        camera.location = (face.location.x, face.location.y - 0.6, face.location.z)
        camera.rotation_euler = (1.5708, 0.0, 0.0)
        scene.camera = camera
    render.filepath = str(path)
    bpy.ops.render.render(write_still=True)
    render.engine, render.resolution_x, render.resolution_y, render.filepath = saved


def _demo_lip_regions(labels):
    return {"upper_lip": [m for m in labels if m.startswith("UpperLip")],
            "lower_lip": [m for m in labels if m.startswith("LowerLip")]}


if __name__ == "__main__":
    main()
