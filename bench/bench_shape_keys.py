"""Shape-key benchmark: the face model's weights as F-curves, and a model build from a long take (headless Blender).

Rows:
* ``project: write 100,000 frames x 30 weights`` — ``blend_data.write_shape_key_values`` (the write half of
  ``orthoface.project_take``: F-curves on the Key's layered action, groups, keys) — beside the bare
  ``keyframe_points.add(n)`` + ``foreach_set("co")`` of the same keys on the same 30 F-curves, measured in the
  same run. Target: <= 1.5 x.
* ``project_take operator`` — end to end: read the 90 empties (bulk), project, write keys, store residuals.
* ``key_block.keyframe_insert`` — per-key inserts (the naive way). The per-key cost grows with the curve's
  length, so it is timed on a fresh model at several lengths, T(n) = a n^b fitted on a log-log line, and
  extrapolated to the projected take's length (the fitted b is printed: an estimate, not a measurement).
* ``build_model operator`` — 90 empties x 100,000 frames: bulk read of 27 M location keys + the chunked fit.
* ``propagate_edits`` — one region's curve edited on 120 frames, then the operator (read 30 curves, propagate,
  rewrite the moved regions' curves, update the snapshot), on the 100,000-frame take and on a 7,200-frame one
  (two minutes at 60 Hz), beside ``project_take``'s own key write of the same take: the cost of one live update.
"""

from __future__ import annotations

import sys
import time

import numpy as np

from bench.common import Row, best_time, print_table

N_FRAMES = 100_000
INSERT_LENGTHS = (250, 500, 1_000, 2_000)     # keyframe_insert growth fit: frames x 30 shape keys


def _timed(fn):
    start = time.perf_counter()
    result = fn()
    return time.perf_counter() - start, result


def main():
    from bench.bench_import import _blender, fitted_growth, flagged

    bpy, _mocap_files, take_data, core = _blender()
    addon = take_data.__name__.rsplit(".", 2)[0]
    schema = sys.modules[f"{addon}.schema"]
    model_ops = sys.modules[f"{addon}.operators.model"]
    blend_data = sys.modules[f"{addon}.operators.blend_data"]
    bpy.ops.wm.read_homefile(use_empty=True)

    # A 90-marker demo face, 100,000 frames (about 14 min at 120 Hz), as a take of empties.
    take = core.synth.demo_take(seconds=N_FRAMES / 120.0, rate=120.0)
    frames = np.arange(1, take.n_frames + 1, dtype=np.float64)
    plan = take_data.ImportPlan(name="bench", take=take, positions=core.axes.to_blender(take.positions, "Y"),
                                frames=frames, frame_step=1.0, up_axis="Y", scale=1.0, scene_fps=(120, 1.0))
    t_take, coll = _timed(lambda: take_data.build_take(bpy.context, plan))
    bpy.ops.orthoface.auto_regions(take=coll.name)

    rows = []
    t_build, _ = _timed(lambda: bpy.ops.orthoface.build_model(take=coll.name))
    obj = bpy.data.objects[f"{coll.name} Model"]
    model = model_ops.get_model(obj)
    rows.append(Row(f"build_model operator ({take.n_markers} empties x {take.n_frames:,} frames)", t_build,
                    note=f"making the take's empties: {t_take:.1f} s"))

    t_project, _ = _timed(lambda: bpy.ops.orthoface.project_take(take=coll.name, model=obj.name))
    rows.append(Row(f"project_take operator ({take.n_frames:,} frames x {len(model.names)} weights)", t_project,
                    note="read empties + project + keys + residuals"))

    key = obj.data.shape_keys
    labels = [schema.marker_label(m) for m in take_data.take_markers(coll)]
    positions = take_data.read_take_positions(coll)
    values = model.weights_to_values(model.project(positions, labels))
    groups = [model_ops.component_region(n) for n in model.names]
    paths = [blend_data.shape_key_data_path(n) for n in model.names]

    def ours():
        blend_data.write_shape_key_values(key, model.names, frames, values, groups)

    co = np.empty((len(model.names), frames.size, 2), dtype=np.float32)
    co[:, :, 0] = frames
    co[:, :, 1] = values.T
    fcurves = blend_data.fcurve_collection(key)

    def baseline():
        for k, path in enumerate(paths):
            points = fcurves.find(path).keyframe_points
            points.clear()
            points.add(frames.size)
            points.foreach_set("co", co[k].ravel())

    t_ours = best_time(ours, repeat=3)
    t_base = best_time(baseline, repeat=3)
    n_keys = frames.size * len(model.names)
    rows.append(flagged(Row(f"project: write {frames.size:,} frames x {len(model.names)} weights "
                            f"({n_keys / 1e6:.1f} M keys)", t_ours, t_base,
                            note="baseline: bare keyframe_points.add + foreach_set('co')"), 1.5))

    # Per-key keyframe_insert on fresh model objects at several curve lengths; the growth is fitted.
    def insert(n_frames):
        name = f"insert sample {n_frames}"
        bpy.ops.orthoface.build_model(take=coll.name, name=name)
        blocks = [bpy.data.objects[name].data.shape_keys.key_blocks[n] for n in model.names]
        start = time.perf_counter()
        for f in range(n_frames):
            for k, block in enumerate(blocks):
                block.value = float(values[f, k])
                block.keyframe_insert("value", frame=float(f + 1))
        return time.perf_counter() - start

    times, growth, fitted = fitted_growth(insert, INSERT_LENGTHS)
    rows.append(Row("key_block.keyframe_insert, growth fitted", fitted(frames.size), t_base,
                    note=f"{len(model.names)} shape keys timed at {', '.join(f'{n:,}' for n in INSERT_LENGTHS)} "
                         f"frames ({', '.join(f'{t:.2f}' for t in times)} s): T ∝ n^{growth:.2f}, extrapolated to "
                         f"{frames.size:,} frames (an estimate, not a measurement)"))

    propagation = sys.modules[f"{addon}.operators.propagation"]
    for n_frames in (frames.size, 7_200):
        if n_frames != frames.size:
            short = take_data.ImportPlan(name="short",
                                         take=core.mocap.Take(take.labels, take.positions[:n_frames], 60.0),
                                         positions=core.axes.to_blender(take.positions[:n_frames], "Y"),
                                         frames=frames[:n_frames], frame_step=1.0, up_axis="Y", scale=1.0,
                                         scene_fps=(60, 1.0))
            short_coll = take_data.build_take(bpy.context, short)
            bpy.ops.orthoface.auto_regions(take=short_coll.name)
            bpy.ops.orthoface.build_model(take=short_coll.name, name="short model")
            target = bpy.data.objects["short model"]
            bpy.ops.orthoface.project_take(take=short_coll.name, model=target.name)
        else:
            target = obj
            bpy.ops.orthoface.project_take(take=coll.name, model=obj.name)
        fcurve = blend_data.find_fcurve(target.data.shape_keys, blend_data.shape_key_data_path("jaw.1"))

        def edit_and_propagate(fcurve=fcurve, target=target):
            key_frames, key_values = blend_data.read_fcurve_keys(fcurve)
            key_values[100:220] += 0.5
            blend_data.write_keys(fcurve, key_frames, key_values)
            propagation.propagate_model_edits(target)

        t_live = best_time(edit_and_propagate, repeat=3)
        rows.append(Row(f"propagate_edits: jaw.1 edited on 120 frames, {n_frames:,}-frame take", t_live,
                        note="read 30 curves, propagate, rewrite the moved regions' curves, store the snapshot"))

    print_table("Shape keys: weights as F-curves, model build", rows)


if __name__ == "__main__":
    main()
