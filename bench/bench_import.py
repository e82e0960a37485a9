"""Import benchmark: a 90-marker x 100,000-frame take into animated empties (27 M keys), in headless Blender.

Rows:
* ``import operator (file -> empties)``: ``bpy.ops.import_anim.facial_mocap`` on a .c3d, end to end.
* ``  read + validate (plan_import)`` and ``  build empties + keys (build_take)``: its two halves.
* ``bulk keys`` baseline: the bare ``keyframe_points.add(n)`` + ``foreach_set("co")`` of the same number of
  keys on the same number of F-curves, measured in the same run: the floor for writing keys from Python.
  Target: build <= 1.5 x baseline.
* ``io_anim_c3d``: the same file through io_anim_c3d's importer (``bpy.ops.import_anim.c3d``, its defaults), when
  its add-on folder is given by ``ORTHOFACE_IO_ANIM_C3D`` (it is not on any package registry: clone it yourself;
  OrthoFace never ships or commits its code). Target: ours >= 1.7x faster (ratio <= 0.59). Skipped otherwise.
* ``per-key keyframe_insert``: ``obj.keyframe_insert("location", frame=f)``, the way naive scripts do it. Its
  per-key cost grows with the curve's length, so it is timed on one empty at several lengths, the growth
  T(n) = a n^b fitted on a log-log line, and extrapolated to the import's length (the fitted b is printed).

The take tiles the real AnimFace JawMoCap take (41 markers, 1590 frames) in markers and frames, or, without
the shared data, synthesises a smooth one. Every row with a target says it, and is flagged when over it.
"""

from __future__ import annotations

import importlib
import os
import sys
import tempfile
import time
from pathlib import Path

from bench.common import SHARED_DATA, Row, print_table

N_MARKERS = 90
N_FRAMES = 100_000
INSERT_LENGTHS = (1_000, 2_000, 4_000, 8_000)     # keyframe_insert growth fit: frames on one empty (3 keys each)
IO_ANIM_C3D_ENV = "ORTHOFACE_IO_ANIM_C3D"
IMPORT_SPEEDUP_TARGET = 1.7


def flagged(row: Row, target: float, text: str | None = None) -> Row:
    """Say the row's target (ratio ours / baseline <= ``target``) in its note; flag it when over."""
    ratio = row.ratio if row.ratio is not None else row.ours / row.baseline
    mark = "" if ratio <= target else " **OVER TARGET**"
    row.note = f"{text or f'target <= {target:g}'}{mark}; {row.note}".rstrip("; ")
    return row


def fitted_growth(time_for, lengths):
    """Times of ``time_for(n)`` at each length, and the fit T(n) = a n^b: (times, b, T)."""
    import numpy as np

    times = np.array([time_for(n) for n in lengths])
    b, log_a = np.polyfit(np.log(lengths), np.log(times), 1)
    return times, float(b), (lambda n: float(np.exp(log_a) * n ** b))


def _blender():
    """bpy with the add-on enabled as an extension, its mocap_files and take_data modules and its core."""
    from cli.headless import addon_module, bpy, enable_addon

    enable_addon()
    return bpy, addon_module("operators.mocap_files"), addon_module("operators.take_data"), addon_module("core")


def _take(core, np):
    jaw = SHARED_DATA / "animface" / "JawMoCap.c3d"
    if jaw.exists():
        base = core.mocap.read(str(jaw))
        positions = base.positions
        source = "tiled AnimFace JawMoCap"
    else:
        t = np.arange(1590)[:, None, None] / 60.0
        rng = np.random.default_rng(0)
        rest = rng.normal(0, 0.05, (1, 41, 3)) + np.array([0.0, 0.8, 0.0])
        positions = rest + 0.005 * np.sin(2 * np.pi * t * rng.uniform(0.2, 2, (1, 41, 3)))
        source = "synthetic"
    reps_m = -(-N_MARKERS // positions.shape[1])
    # Tile markers (shifted copies), then frames, mirroring every other copy so the take stays continuous.
    wide = np.concatenate([positions + [0.3 * k, 0.0, 0.0] for k in range(reps_m)], axis=1)[:, :N_MARKERS]
    reps_f = -(-N_FRAMES // wide.shape[0])
    tall = np.concatenate([wide if k % 2 == 0 else wide[::-1] for k in range(reps_f)], axis=0)[:N_FRAMES]
    labels = [f"M{m:02d}" for m in range(N_MARKERS)]
    return core.mocap.Take(labels, tall, rate=60.0), source


def _reset(bpy):
    """A new empty file: frees every object, action and key of the previous round."""
    bpy.ops.wm.read_homefile(use_empty=True)


def _bare_keys(bpy, np, n_curves, frames, values):
    """The floor: one action (one slot / channelbag), n_curves F-curves, add + foreach_set("co")."""
    obj = bpy.data.objects.new("bare", None)
    bpy.context.scene.collection.objects.link(obj)
    action = bpy.data.actions.new("bare")
    anim = obj.animation_data_create()
    anim.action = action
    if hasattr(action, "slots"):
        from bpy_extras import anim_utils
        slot = action.slots.new(id_type='OBJECT', name="bare")
        anim.action_slot = slot
        fcurves = anim_utils.action_ensure_channelbag_for_slot(action, slot).fcurves
    else:
        fcurves = action.fcurves
    start = time.perf_counter()
    for c in range(n_curves):
        co = np.empty((frames.size, 2), dtype=np.float32)
        co[:, 0] = frames
        co[:, 1] = values[:, c]
        points = fcurves.new(f'["p{c}"]', index=0).keyframe_points
        points.add(frames.size)
        points.foreach_set("co", co.ravel())
    return time.perf_counter() - start


def _keyframe_insert(bpy, n_frames):
    """Seconds to key ``n_frames`` frames of one empty's location with per-frame keyframe_insert."""
    _reset(bpy)
    obj = bpy.data.objects.new("slow", None)
    bpy.context.scene.collection.objects.link(obj)
    start = time.perf_counter()
    for f in range(1, n_frames + 1):
        obj.location = (f * 1e-3, 0.0, 0.0)
        obj.keyframe_insert("location", frame=f)
    return time.perf_counter() - start


def _io_anim_c3d(bpy):
    """io_anim_c3d's import operator, registered from the folder ``ORTHOFACE_IO_ANIM_C3D`` names, or None."""
    folder = os.environ.get(IO_ANIM_C3D_ENV, "")
    if not folder or not (Path(folder) / "__init__.py").exists():
        return None
    folder = Path(folder).resolve()
    if str(folder.parent) not in sys.path:
        sys.path.insert(0, str(folder.parent))
    module = importlib.import_module(folder.name)
    if not hasattr(bpy.types, "IMPORT_ANIM_OT_c3d"):
        module.register()
    return bpy.ops.import_anim.c3d


def main():
    import numpy as np

    bpy, mocap_files, take_data, core = _blender()
    take, source = _take(core, np)
    n_keys = take.n_frames * take.n_markers * 3
    folder = Path(tempfile.mkdtemp(prefix="orthoface_bench_"))
    path = folder / "big.c3d"
    t0 = time.perf_counter()
    core.mocap.write(take, str(path))
    write_time = time.perf_counter() - t0

    frames = np.arange(1, take.n_frames + 1, dtype=np.float64)
    values = core.axes.to_blender(take.positions, "Y").reshape(take.n_frames, -1)
    best = {"op": np.inf, "plan": np.inf, "build": np.inf, "bare": np.inf}
    for _ in range(2):
        _reset(bpy)
        best["bare"] = min(best["bare"], _bare_keys(bpy, np, values.shape[1], frames, values))
        _reset(bpy)
        t0 = time.perf_counter()
        plan = mocap_files.plan_import(str(path), bpy.context.scene)
        t1 = time.perf_counter()
        take_data.build_take(bpy.context, plan)
        t2 = time.perf_counter()
        best["plan"] = min(best["plan"], t1 - t0)
        best["build"] = min(best["build"], t2 - t1)
        del plan
        _reset(bpy)
        t0 = time.perf_counter()
        result = bpy.ops.import_anim.facial_mocap(filepath=str(path))
        best["op"] = min(best["op"], time.perf_counter() - t0)
        assert result == {'FINISHED'}, result
        obj = bpy.data.objects["M89"]
        assert len(take_data.blend_data.find_fcurve(obj, "location", 2).keyframe_points) == take.n_frames
    theirs = _io_anim_c3d(bpy)
    if theirs is not None:
        best["theirs"] = np.inf
        for _ in range(2):
            _reset(bpy)
            t0 = time.perf_counter()
            result = theirs(filepath=str(path))
            best["theirs"] = min(best["theirs"], time.perf_counter() - t0)
            assert result == {'FINISHED'}, result
    times, growth, fitted = fitted_growth(lambda n: _keyframe_insert(bpy, n), INSERT_LENGTHS)
    insert_total = fitted(take.n_frames) * take.n_markers
    _reset(bpy)
    path.unlink()

    size = f"{N_MARKERS} markers x {N_FRAMES:,} frames = {n_keys / 1e6:.0f} M keys, {source}"
    rows = [
        Row("import operator (file -> empties)", best["op"], best["bare"],
            note=f"{size}; includes reading the file; baseline: bulk keys alone"),
    ]
    if theirs is not None:
        rows.append(flagged(Row("import operator vs io_anim_c3d (same file)", best["op"], best["theirs"]),
                            1 / IMPORT_SPEEDUP_TARGET,
                            f"target >= {IMPORT_SPEEDUP_TARGET:g}x faster (ratio <= {1 / IMPORT_SPEEDUP_TARGET:.2f}); "
                            f"io_anim_c3d {best['theirs']:.2f} s with its defaults (an armature, one bone per "
                            f"marker), {best['theirs'] / best['op']:.2f}x ours"))
    else:
        rows.append(Row("import operator vs io_anim_c3d", best["op"],
                        note=f"skipped: set {IO_ANIM_C3D_ENV} to an io_anim_c3d add-on folder to measure it"))
    rows += [
        Row("  read + validate (plan_import)", best["plan"], note="core.mocap.read_header + read of the .c3d + checks"),
        flagged(Row("  build empties + keys (build_take)", best["build"], best["bare"],
                    note="baseline: bulk keys"), 1.5),
        Row("bulk keys baseline (add + foreach_set co)", best["bare"], best["bare"],
            note=f"{values.shape[1]} F-curves, same key count"),
        Row("per-key keyframe_insert, growth fitted", insert_total, best["bare"],
            note=f"one empty timed at {', '.join(f'{n:,}' for n in INSERT_LENGTHS)} frames "
                 f"({', '.join(f'{t:.2f}' for t in times)} s): T ∝ n^{growth:.2f}, extrapolated to "
                 f"{take.n_frames:,} frames x {take.n_markers} empties (an estimate, not a measurement)"),
        Row("keys per second (build)", n_keys / best["build"] / 1e6, unit="M/s"),
        Row("write the .c3d (core.mocap.write)", write_time, note="setup, not part of the import"),
    ]
    print_table(f"Mocap import into empties ({bpy.app.version_string})", rows)


if __name__ == "__main__":
    main()
