"""Live propagation benchmark (headless Blender): one edit, end to end, in O(edited frames).

A model is built and projected on a short demo take, then its 30 weight curves are given 10,000 or 100,000
per-frame keys (the demo weights tiled) with a matching snapshot, as Project Take would leave a long take. With
live mode on, each row edits keys through RNA (as the Graph Editor does) and times ``view_layer.update()``, which
runs the depsgraph handler: read the 30 curves into preallocated buffers, diff against the cached ones, propagate
the edited rows, set only the changed keys, update the snapshot rows. Beside each, measured in the same run:

* ``bare foreach_get``: reading the 30 curves' ``co`` into preallocated buffers and nothing else (the floor);
* ``bare core propagate``: ``model.propagate`` of the same edited frames alone.

Targets (issue 21): a one-key edit of per-frame keys, 10k and 100k frames, <= 1.3x Blender's own update of the
same edit with live off (measured in the same run); a 30-key edit on 10k frames <= 12 ms; an unrelated depsgraph
update (another object moved) <= 0.5 ms of handler time; one control key moved on fitted (Catmull-Rom) curves
<= 16 ms at 10k frames and <= 40 ms at 100k, and the 100k case <= 2x the 10k case (the cost follows the edit,
not the take). Rows over target say so.
"""

from __future__ import annotations

import sys
import time

import numpy as np

from bench.common import Row, best_time, print_table


def _setup(bpy, modules, n_frames: int):
    core, take_data, model_ops, blend_data, schema = modules
    bpy.ops.wm.read_homefile(use_empty=True)
    take = core.synth.demo_take(seconds=4.0, rate=60.0, seed=4)
    frames = np.arange(1, take.n_frames + 1, dtype=np.float64)
    plan = take_data.ImportPlan(name="live", take=take, positions=core.axes.to_blender(take.positions, "Y"),
                                frames=frames, frame_step=1.0, up_axis="Y", scale=1.0, scene_fps=(60, 1.0))
    coll = take_data.build_take(bpy.context, plan)
    bpy.ops.orthoface.auto_regions(take=coll.name)
    bpy.ops.orthoface.build_model(take=coll.name)
    obj = bpy.data.objects[f"{coll.name} Model"]
    bpy.ops.orthoface.project_take(take=coll.name, model=obj.name)
    model = model_ops.get_model(obj)
    stored = blend_data.load_arrays(obj, schema.SNAPSHOT_KEY)
    weights = np.tile(stored["weights"], (-(-n_frames // len(stored["weights"])), 1))[:n_frames]
    long_frames = np.arange(1, n_frames + 1, dtype=np.float64)
    values = model.weights_to_values(weights).astype(np.float32).astype(np.float64)
    key = obj.data.shape_keys
    blend_data.write_shape_key_values(key, model.names, long_frames, values,
                                      [model_ops.component_region(n) for n in model.names])
    blend_data.store_arrays(obj, schema.SNAPSHOT_KEY, {"frames": long_frames, "valid": np.ones(n_frames, bool),
                                                       "weights": model.values_to_weights(values)})
    bpy.context.scene.frame_end = n_frames
    bpy.context.scene.frame_set(1)
    return obj, model, key, values


def _bare_read(blend_data, key, model, n_frames):
    fcurves = blend_data.fcurve_collection(key)
    curves = [fcurves.find(blend_data.shape_key_data_path(n)) for n in model.names]
    buffers = [np.empty(2 * n_frames, np.float32) for _ in curves]

    def read():
        for fcurve, buffer in zip(curves, buffers, strict=True):
            fcurve.keyframe_points.foreach_get("co", buffer)
    return read


def _edit_keys(fcurve, indices, amount):
    for index in indices:
        point = fcurve.keyframe_points[int(index)]
        point.co = (point.co[0], point.co[1] + amount)


def main():
    from bench.bench_import import _blender

    bpy, _mocap_files, take_data, core = _blender()
    addon = take_data.__name__.rsplit(".", 2)[0]
    model_ops = sys.modules[f"{addon}.operators.model"]
    blend_data = sys.modules[f"{addon}.operators.blend_data"]
    schema = sys.modules[f"{addon}.schema"]
    live = sys.modules[f"{addon}.operators.live"]
    propagation = sys.modules[f"{addon}.operators.propagation"]
    modules = (core, take_data, model_ops, blend_data, schema)
    rows = []
    cases = [("one-key edit", 10_000, 1, None), ("one-key edit", 100_000, 1, None),
             ("30-key edit", 10_000, 30, 12e-3)]
    for label, n_frames, n_keys, target in cases:
        obj, model, key, values = _setup(bpy, modules, n_frames)
        scene = bpy.context.scene
        fcurve = blend_data.find_fcurve(key, blend_data.shape_key_data_path(model.names[0]))
        edits = np.arange(n_frames // 2, n_frames // 2 + n_keys)
        sign = [1.0]

        def edit(fcurve=fcurve, edits=edits, sign=sign):
            _edit_keys(fcurve, edits, 0.25 * sign[0])
            sign[0] = -sign[0]

        def edit_and_update(edit=edit):
            edit()
            bpy.context.view_layer.update()

        blender_only = best_time(edit_and_update, repeat=5)      # live off: Blender's own cost of the edit
        bpy.ops.orthoface.live_propagation()                      # execute: live mode on
        bpy.context.view_layer.update()                           # first update builds the cache (full path)
        ours = best_time(edit_and_update, repeat=7)
        assert f"over {n_keys} frame(s)" in live.last_live_message, live.last_live_message
        handler = []
        for _ in range(5):
            edit()
            start = time.perf_counter()
            propagation.sync_model(obj, scene)
            handler.append(time.perf_counter() - start)
        bpy.context.view_layer.update()
        bare_read = best_time(_bare_read(blend_data, key, model, n_frames), repeat=7)
        sigma = model.standard_deviations
        before = values[edits] * sigma
        after = before.copy()
        after[:, 0] += 0.25 * sigma[0]
        model.propagate(before, after)
        bare_propagate = best_time(lambda b=before, a=after, m=model: m.propagate(b, a), repeat=7, number=5)
        if target is None:            # a ratio to Blender's own update of the same edit
            over = " **OVER TARGET**" if ours > 1.3 * blender_only else ""
            name = f"live: {label}, {n_frames:,} frames, end to end (target <= 1.3x Blender's own update)"
        else:
            over = " **OVER TARGET**" if ours > target else ""
            name = f"live: {label}, {n_frames:,} frames, end to end (target <= {target * 1e3:.0f} ms)"
        rows.append(Row(name, ours, blender_only, "s",
                        note=f"baseline: Blender's own update of the edit with live off; bare foreach_get of the "
                             f"30 curves {bare_read * 1e3:.1f} ms; bare core propagate of the {n_keys} frame(s) "
                             f"{bare_propagate * 1e3:.2f} ms; our handler alone {min(handler) * 1e3:.1f} ms{over}"))
        if n_frames == 10_000 and n_keys == 1:
            rows.append(_unrelated_update_row(bpy, live, scene, bare_read))
        if n_keys == 1:
            rows.append(_slider_drag_row(bpy, live, scene, key, model, n_frames, bare_read))
        live.stop_live(scene)
    fitted = {n_frames: fitted_curves_rows(bpy, modules, live, n_frames, target)
              for n_frames, target in ((10_000, 16e-3), (100_000, 40e-3))}
    for ours_row, blender_row in fitted.values():
        rows += [ours_row, blender_row]
    ratio = fitted[100_000][0].ours / fitted[10_000][0].ours
    rows.append(Row("live: one control key moved, fitted curves, 100k vs 10k frames (target <= 2x)",
                    fitted[100_000][0].ours, fitted[10_000][0].ours, "s",
                    note=f"the cost follows the edit, not the take{' **OVER TARGET**' if ratio > 2 else ''}"))
    print_table("Live propagation (headless Blender)", rows)


def fitted_curves_rows(bpy, modules, live, n_frames: int, target: float) -> tuple[Row, Row]:
    """One control key moved on fitted (Catmull-Rom) curves, as the Graph Editor moves it (its FREE handles with
    it): live mode gives it and its neighbours Catmull-Rom handles, propagates the frames the spline changed on,
    and refits each free region's curves on that span as control keys. Baseline: Blender's own update of the
    same move with live off. Second row: that baseline, against a one-key edit of one key per frame (live on)."""
    _core, _take_data, model_ops, blend_data, _schema = modules
    obj, model, key, _values = _setup(bpy, modules, n_frames)
    scene = bpy.context.scene
    dense_curve = blend_data.find_fcurve(key, blend_data.shape_key_data_path(model.names[0]))
    sign = [1.0]

    def dense_edit():
        _edit_keys(dense_curve, [n_frames // 2], 0.25 * sign[0])
        sign[0] = -sign[0]
        bpy.context.view_layer.update()

    bpy.ops.orthoface.live_propagation()
    bpy.context.view_layer.update()
    dense = best_time(dense_edit, repeat=5)
    live.stop_live(scene)
    start = time.perf_counter()
    # In mm alone: this synthetic face's regions move in lockstep, and the naturalness bound would key it
    # nearly densely (bench_curves), which is not the sparse curves this row is about.
    bpy.ops.orthoface.fit_curves(model=obj.name, tolerance=0.5, naturalness=0.0)
    fit_seconds = time.perf_counter() - start
    fcurve = blend_data.find_fcurve(key, blend_data.shape_key_data_path(model.names[0]))
    index = len(fcurve.keyframe_points) // 2

    def move_key():
        point = fcurve.keyframe_points[index]
        for vector in (point.co, point.handle_left, point.handle_right):
            vector.y += 0.25 * sign[0]
        sign[0] = -sign[0]
        bpy.context.view_layer.update()

    blender_only = best_time(move_key, repeat=5)             # live off: Blender's own cost of the move
    bpy.ops.orthoface.live_propagation()
    bpy.context.view_layer.update()
    ours = best_time(move_key, repeat=7)
    assert "Propagated edits of" in live.last_live_message, live.last_live_message
    keys = sum(len(blend_data.find_fcurve(key, blend_data.shape_key_data_path(n)).keyframe_points)
               for n in model.names)
    live.stop_live(scene)
    over = " **OVER TARGET**" if ours > target else ""
    return (Row(f"live: one control key moved, fitted curves, {n_frames:,} frames, end to end "
                f"(target <= {target * 1e3:.0f} ms)", ours, blender_only, "s",
                note=f"handles fixed, the changed frames propagated, free regions refitted on that span "
                     f"({keys:,} keys after; Fit Curves {fit_seconds:.1f} s); baseline: Blender's own update of the "
                     f"move with live off{over}"),
            Row(f"live: one control key moved, fitted curves, {n_frames:,} frames, Blender's own update (live off)",
                blender_only, dense, "s", note="baseline: a one-key edit of per-frame keys, live on"))


def _slider_drag_row(bpy, live, scene, key, model, n_frames, bare_read) -> Row:
    """A slider dragged at the current frame: only the Key is tagged (not the action), so no curve is read;
    the drag and its propagation are keyed at that frame."""
    scene.frame_set(n_frames // 3)
    bpy.context.view_layer.update()
    block = key.key_blocks[model.names[0]]
    sign = [1.0]

    def drag():
        block.value = block.value + 0.25 * sign[0]
        sign[0] = -sign[0]
        bpy.context.view_layer.update()

    ours = best_time(drag, repeat=7)
    assert "over 1 frame(s)" in live.last_live_message, live.last_live_message
    return Row(f"live: slider drag at a frame, {n_frames:,} frames, end to end", ours, bare_read, "s",
               note="keys the dragged and propagated values at that frame; baseline: bare foreach_get of the 30 "
                    "curves (not needed here: a drag does not touch the action)")


def _unrelated_update_row(bpy, live, scene, bare_read) -> Row:
    """Handler time for a depsgraph update that does not touch the model: another object moved."""
    empty = bpy.data.objects.new("unrelated", None)
    scene.collection.objects.link(empty)
    timings = []

    def probe(probe_scene, depsgraph):
        start = time.perf_counter()
        live.live_update(probe_scene, depsgraph)
        timings.append(time.perf_counter() - start)

    bpy.app.handlers.depsgraph_update_post.append(probe)
    try:
        for i in range(50):
            empty.location.x = float(i)
            bpy.context.view_layer.update()
    finally:
        bpy.app.handlers.depsgraph_update_post.remove(probe)
    ours = float(np.min(timings)) if timings else float("nan")
    median = float(np.median(timings)) if timings else float("nan")
    over = " OVER TARGET" if ours > 0.5e-3 else ""
    return Row("live: unrelated depsgraph update, handler time (target <= 0.5 ms)", ours, bare_read, "s",
               note=f"median {median * 1e6:.0f} µs over {len(timings)} updates; baseline: bare foreach_get of "
                    f"the 30 curves (10,000 frames){over}")


if __name__ == "__main__":
    main()
