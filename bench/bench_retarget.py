"""Retargeting: markers → a character's ARKit weights (``core.retarget.solve_weights``) against scipy.

The problem: the shipped sample face (ICT-FaceKit, 51 ARKit shapes, eyes off as by default: 37 solved) at the 41
AnimFace marker places (``core.retarget.sample_face_layout``), driven by the shared Live Link recording's weights
with 0.5 mm marker noise. 10k frames are the 180-frame recording played forward and back in turn (each pass with
fresh noise). Rows: frames/s of our batched solve and of scipy's ``lsq_linear`` per frame on the same objective
(``trf``, its default, and ``bvls``, its exact active-set method), with the weight and mesh errors of each against
the recording's weights; then *Retarget* end to end (``bpy.ops.orthoface.retarget``, headless) on 10k frames.

Helpers here are shared with ``tests/core/test_retarget.py`` (one source of the experiment).
"""

from __future__ import annotations

import time

import numpy as np

from bench.common import ANIMFACE_REFERENCE, SHARED_DATA, Row, print_table

LIVELINK_PATH = SHARED_DATA / "arkit_livelink" / "livelink_face_recording.csv"
NOISE_MM = 0.5
BENCH_FRAMES = 10_000


def sample_face_problem():
    """(face, mapping, rest (M, 3), deltas at the marker places (K, M, 3), per-vertex deltas (K, N, 3)) of the
    sample face at :func:`core.retarget.sample_face_layout` (vertices exactly: the virtual markers' places)."""
    from core import retarget
    from core.sample_face import load_sample_face
    face = load_sample_face()
    mapping = retarget.map_shapes(face.expression_names)
    _, vertices, _ = retarget.sample_face_layout()
    rest = face.vertices[vertices]
    deltas = face.deltas[:, vertices, :]
    return face, mapping, rest, deltas


def livelink_markers(n_frames: int | None = None, seed: int = 0):
    """(true weights (F, 51), noisy markers (F, M, 3)) from the shared recording; ``n_frames`` longer than the
    recording plays it forward and back in turn."""
    from core import livelink
    face, mapping, rest, deltas = sample_face_problem()
    recording = livelink.read(LIVELINK_PATH)
    weights = mapping.character_weights(recording.weights)
    if n_frames is not None:
        passes = [weights if i % 2 == 0 else weights[::-1] for i in range(-(-n_frames // len(weights)))]
        weights = np.concatenate(passes)[:n_frames]
    rng = np.random.default_rng(seed)
    clean = rest + np.einsum("fk,kmj->fmj", weights, deltas)
    noisy = clean + rng.normal(0.0, NOISE_MM * 1e-3 / np.sqrt(3.0), clean.shape)
    return weights, noisy


def mesh_errors(face, true_weights, weights) -> tuple[float, float]:
    """(RMS, 99th percentile) in mm over every vertex and frame of the mesh difference the weight error makes."""
    flat = face.deltas.reshape(face.deltas.shape[0], -1)
    difference = ((true_weights - weights) @ flat).reshape(len(weights), -1, 3)
    distance = np.linalg.norm(difference, axis=2)
    return float(np.sqrt((distance ** 2).mean()) * 1e3), float(np.percentile(distance, 99) * 1e3)


def animface_to_sample_face(name: str, **solve_options):
    """Solve the shared AnimFace take ``name`` for the sample face's weights: stabilised to the skull-fixed
    markers, its first frame aligned to the face (``core.align.align_auto``), displacements from that frame solved
    at the markers' nearest surface points. Returns (take labels, aligned positions (F, M, 3), mapping, solve)."""
    from core import align, axes, mocap, retarget, stabilize
    from core.sample_face import load_sample_face
    face = load_sample_face()
    take = mocap.read(SHARED_DATA / "animface" / name)
    positions = axes.to_blender(take.positions, "Y")
    positions = stabilize.remove_rigid_motion(positions, [take.labels.index(m) for m in ANIMFACE_REFERENCE],
                                              diagnostics=False).positions
    alignment = align.align_auto(positions[0], face.vertices, face.triangles)
    aligned = alignment.transform.apply(positions.reshape(-1, 3)).reshape(positions.shape)
    bound = retarget.bound_points(face.vertices, face.triangles, face.deltas, aligned[0])
    mapping = retarget.map_shapes(face.expression_names)
    solve_options.setdefault("exclude", mapping.eye_indices())
    solve = retarget.solve_weights(aligned, bound.targets(aligned[0]), aligned[0], **solve_options)
    return take.labels, aligned, mapping, solve


def main() -> None:
    from core import retarget
    if not LIVELINK_PATH.exists():
        print(f"\n### Retargeting\n\nskipped: shared data not found at {LIVELINK_PATH}")
        return
    face, mapping, rest, deltas = sample_face_problem()
    truth, markers = livelink_markers(BENCH_FRAMES)
    eyes = mapping.eye_indices()
    solved = [i for i in range(len(mapping)) if i not in eyes]
    targets = rest + deltas
    reference = truth.copy()
    reference[:, eyes] = 0.0        # what the markers can say with the eyes off: the mesh error is measured on it

    def errors(weights):
        rms, p99 = mesh_errors(face, reference, weights)
        return float(np.abs(weights - truth)[:, solved].mean()), rms, p99

    start = time.perf_counter()
    ours = retarget.solve_weights(markers, targets, rest, exclude=eyes)
    ours_time = time.perf_counter() - start
    scipy_frames = 1000                 # scipy per frame is slow: timed on the first 1000 frames
    rows = []
    ours_rate = len(markers) / ours_time
    w_err, rms, p99 = errors(ours.weights)
    rows.append(Row(f"solve, {len(markers)} frames, {len(solved)} shapes, 41 markers: frames/s", ours_rate,
                    unit="frames/s", note=f"weight error {w_err:.4f}, mesh {rms:.3f} mm RMS / {p99:.2f} mm p99; "
                                          f"{ours.factorisations} factorisations, {ours.fallbacks} fallbacks"))
    for method in ("trf", "bvls"):
        start = time.perf_counter()
        theirs = retarget.solve_weights_scipy(markers[:scipy_frames], targets, rest, exclude=eyes, method=method)
        rate = scipy_frames / (time.perf_counter() - start)
        w_err_s, rms_s, p99_s = (float(np.abs(theirs - truth[:scipy_frames])[:, solved].mean()),
                                 *mesh_errors(face, reference[:scipy_frames], theirs))
        agree = float(np.abs(theirs - ours.weights[:scipy_frames]).max())
        rows.append(Row(f"scipy lsq_linear ({method}) per frame: frames/s (ours ÷ scipy in ratio)", rate,
                        baseline=None, unit="frames/s", ratio=ours_rate / rate,
                        note=f"first {scipy_frames} frames: weight error {w_err_s:.4f} (ours "
                             f"{np.abs(ours.weights - truth)[:scipy_frames][:, solved].mean():.4f}), mesh "
                             f"{rms_s:.3f} mm RMS / {p99_s:.2f} mm p99; largest weight difference from ours "
                             f"{agree:.1e}{'  OVER TARGET (< 3x)' if ours_rate / rate < 3 else ''}"))
    rows.extend(_end_to_end())
    print_table("Retargeting (markers → ARKit weights of the sample face)", rows)


def _end_to_end() -> list[Row]:
    """*Retarget* in headless Blender on a 10k-frame marker take of the sample face's 41 markers (the recording
    played forward and back, 0.5 mm noise), modelled and projected: the first retarget (every frame written),
    then an edit of 41 frames propagated and a second retarget (only the changed frames rewritten)."""
    import tempfile
    from pathlib import Path

    from cli.headless import addon_module, bpy, enable_addon
    from core import mocap, retarget
    enable_addon()
    face, mapping, rest, deltas = sample_face_problem()
    truth, markers = livelink_markers(BENCH_FRAMES, seed=1)
    labels, _, regions = retarget.sample_face_layout()
    take = mocap.Take(labels=labels, positions=markers, rate=60.0)
    rows = []
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "livelink10k.csv"
        mocap.write(take, str(path))
        bpy.ops.wm.read_homefile(use_empty=True)
        bpy.ops.import_anim.facial_mocap(filepath=str(path), up_axis="Z")
        coll = bpy.data.collections[path.stem]
        bpy.ops.orthoface.auto_regions(take=coll.name)
        bpy.ops.orthoface.build_model(take=coll.name)
        model_obj = bpy.data.objects[f"{coll.name} Model"]
        bpy.ops.orthoface.project_take(take=coll.name, model=model_obj.name)
        bpy.ops.orthoface.add_sample_face()
        character = addon_module("operators.sample_face").SAMPLE_FACE_NAME
        start = time.perf_counter()
        bpy.ops.orthoface.retarget(model=model_obj.name, character=character)
        first = time.perf_counter() - start
        residual = bpy.context.scene.orthoface.retarget_residual
        rows.append(Row(f"Retarget end to end, {BENCH_FRAMES} frames, 51 shape keys (every frame written)", first,
                        unit="s", note=f"{BENCH_FRAMES / first:.0f} frames/s; {residual}"))
        blend_data = addon_module("operators.blend_data")
        model = addon_module("operators.model_data").get_model(model_obj)
        name = model.names[model.region_components["jaw"][0]]
        fcurve = blend_data.find_fcurve(model_obj.data.shape_keys, blend_data.shape_key_data_path(name))
        for point in list(fcurve.keyframe_points)[5000:5041]:
            point.co = (point.co[0], point.co[1] + 1.0)
        bpy.ops.orthoface.propagate_edits(model=model_obj.name)
        start = time.perf_counter()
        bpy.ops.orthoface.retarget(model=model_obj.name, character=character)
        again = time.perf_counter() - start
        rows.append(Row("Retarget again after a 41-frame edit (only the changed frames rewritten)", again,
                        baseline=first, unit="s"))
        bpy.ops.wm.read_homefile(use_empty=True)
    return rows


if __name__ == "__main__":
    main()
