"""Catmull-Rom control curves: key reduction and fit time at 0.25, 0.5 and 1 mm of marker error.

Every fit is checked independently: its keys (float32, as Blender stores them) are evaluated, turned back into
weights, and the markers they move are measured against the projected weights' markers (``model.reconstruct``).
The baseline is the naive greedy (``core.catmull_rom.fit_naive_greedy``: each curve alone, interpolating keys,
a third of the tolerance per curve), measured in the same run. Every fit uses Fit Curves' metric
(``core.catmull_rom.region_fit_metric``: the markers and the naturalness bound); the naturalness rows count the
frames over the model's threshold for the dense curves, the fit in mm alone and the default fit, on the AnimFace
takes and on the demo face.
"""

from __future__ import annotations

import time

import numpy as np

import core
from bench.common import SHARED_DATA, Row, best_time, print_table
from core import catmull_rom
from core.model import OrthoBlendshapeModel

ANIMFACE = ("JawMoCap.c3d", "CheeksMoCap.c3d", "EyebrowsMoCap.c3d")
TOLERANCES_MM = (0.25, 0.5, 1.0)
TARGET_REDUCTION = 8.0          # at 0.5 mm on the shared takes
TARGET_SECONDS = 5.0            # 30 curves x 100,000 frames
SYNTH_FRAMES = 100_000


def region_metrics(model, tolerance, naturalness_distance=catmull_rom.NATURALNESS_DISTANCE) -> dict:
    """Per region: (its component columns, the metric Fit Curves fits it with at ``tolerance`` mm: markers, and
    the naturalness bound unless ``naturalness_distance`` is None)."""
    return {region: catmull_rom.region_fit_metric(model, region, tolerance, naturalness_distance)
            for region in model.region_names}


def fit_take(model, metrics, values, tolerance, fitter, **options):
    """Fit all curves of (F, K) slider ``values``; returns (fits per region, seconds)."""
    frames = np.arange(values.shape[0], dtype=np.float64)
    start = time.perf_counter()
    fits = {region: fitter(frames, values[:, comps], metric, tolerance, **options)
            for region, (comps, metric) in metrics.items()}
    return fits, time.perf_counter() - start


def _fitted_values(metrics, values, fits, parameterisation=catmull_rom.DEFAULT_PARAMETERISATION) -> np.ndarray:
    """(F, K) slider values of the fitted curves (float32 keys, as Blender stores them), ``values`` elsewhere."""
    frames = np.arange(values.shape[0], dtype=np.float64)
    fitted = values.copy()
    for region, (comps, _) in metrics.items():
        for c, curve in zip(comps, fits[region].curves, strict=True):
            fitted[:, c] = catmull_rom.evaluate(curve.key_frames, curve.key_values.astype(np.float32), frames,
                                                parameterisation)
    return fitted


def measured_error_mm(model, metrics, values, fits, parameterisation) -> float:
    """Largest marker displacement (mm) of the fitted curves against ``values``, through ``model.reconstruct``."""
    fitted = _fitted_values(metrics, values, fits, parameterisation)
    moved = model.reconstruct(model.values_to_weights(fitted)) - model.reconstruct(model.values_to_weights(values))
    return float(np.linalg.norm(moved, axis=-1).max() * 1e3)


def overshoot_mm(fits, metrics, parameterisation) -> float:
    """Largest excursion (mm at the worst marker) of a segment beyond its two keys' values where the four keys
    around it are monotone, i.e. a bump the keys do not ask for."""
    worst = 0.0
    for region, (_, metric) in metrics.items():
        reach = np.linalg.norm(metric, axis=2).max(axis=1)
        for c, curve in enumerate(fits[region].curves):
            x, y = curve.key_frames, curve.key_values
            if x.size < 4:
                continue
            f = np.linspace(x[0], x[-1], 8 * int(x[-1] - x[0]) + 1)
            value = catmull_rom.evaluate(x, y, f, parameterisation)
            seg = np.clip(np.searchsorted(x, f, side="right") - 1, 0, x.size - 2)
            step = np.sign(np.diff(y))
            monotone = np.zeros(x.size - 1, dtype=bool)
            monotone[1:-1] = (step[:-2] == step[1:-1]) & (step[1:-1] == step[2:]) & (step[1:-1] != 0)
            low, high = np.minimum(y[seg], y[seg + 1]), np.maximum(y[seg], y[seg + 1])
            excess = np.maximum(np.maximum(value - high, low - value), 0.0) * monotone[seg]
            worst = max(worst, float(excess.max()) * reach[c])
    return worst


def _keys(fits) -> int:
    return sum(fit.n_keys for fit in fits.values())


def _reduction_rows(label, model, metrics, takes_values, tolerance, target=None) -> list[Row]:
    """Ours vs the naive greedy on ``takes_values`` (a list of (F, K) arrays) at ``tolerance``."""
    dense = sum(v.size for v in takes_values)
    ours_keys = naive_keys = 0
    ours_time = naive_time = 0.0
    worst = 0.0
    for values in takes_values:
        fits, seconds = fit_take(model, metrics, values, tolerance, catmull_rom.fit_region)
        ours_keys, ours_time = ours_keys + _keys(fits), ours_time + seconds
        worst = max(worst, measured_error_mm(model, metrics, values, fits, catmull_rom.DEFAULT_PARAMETERISATION))
        fits, seconds = fit_take(model, metrics, values, tolerance, catmull_rom.fit_naive_greedy)
        naive_keys, naive_time = naive_keys + _keys(fits), naive_time + seconds
    ours, naive = dense / ours_keys, dense / naive_keys
    over = worst > tolerance + 1e-6
    flag = " **OVER TARGET**" if (target is not None and ours < target) or over else ""
    target_text = f" (target >= {target:g}x)" if target is not None else ""
    return [
        Row(f"{label}, {tolerance:g} mm: key reduction{target_text}", ours, naive, "x",
            ratio=naive_keys / ours_keys,
            note=f"{dense:,} dense keys -> {ours_keys:,} (naive greedy {naive_keys:,}); ratio = naive keys / ours; "
                 f"measured max marker error {worst:.3f} mm{flag}"),
        Row(f"{label}, {tolerance:g} mm: fit time", ours_time, naive_time, "s"),
    ]


def _naturalness_rows(label, model, takes_values, tolerance=0.5) -> list[Row]:
    """Frames over the model's naturalness threshold: the dense curves, the fit in mm alone, and the fit with
    the naturalness bound (the default), with their key reductions: what the bound costs and buys."""
    threshold = model.naturalness_threshold

    def over(values):
        return int((model.naturalness(model.values_to_weights(values)) > threshold).sum())

    dense_over = sum(over(v) for v in takes_values)
    n_frames = sum(v.shape[0] for v in takes_values)
    rows = []
    for name, distance in (("mm alone", None), ("mm and naturalness (default)", catmull_rom.NATURALNESS_DISTANCE)):
        metrics = region_metrics(model, tolerance, distance)
        keys, fitted_over, rise = 0, 0, 0.0
        for values in takes_values:
            fits, _ = fit_take(model, metrics, values, tolerance, catmull_rom.fit_region)
            keys += _keys(fits)
            fitted = _fitted_values(metrics, values, fits)
            fitted_over += over(fitted)
            rise = max(rise, float((model.naturalness(model.values_to_weights(fitted))
                                    - model.naturalness(model.values_to_weights(values))).max()))
        flag = " **OVER TARGET**" if distance is not None and fitted_over > dense_over else ""
        rows.append(Row(f"{label}, {tolerance:g} mm, fit in {name}: frames over the naturalness threshold",
                        fitted_over, dense_over, "frames",
                        note=f"of {n_frames:,}; baseline: the dense curves; threshold {threshold:.2f}; largest rise "
                             f"of a frame's distance {rise:.2f}; {sum(v.size for v in takes_values) / keys:.1f}x "
                             f"fewer keys{flag}"))
    return rows


def bench_demo_face() -> list[Row]:
    """The demo's face (bench/demo.py: 20 s at 120 Hz): its Gaussian is tight where the upper lip follows the
    jaw, which is what the naturalness bound is for."""
    take = core.synth.demo_take(seconds=20.0, rate=120.0)
    reference = [take.labels.index(label) for label in take.reference_labels]
    stable = core.stabilize.remove_rigid_motion(take.positions, reference).positions
    regions = core.regions.auto_assign(take.labels, np.nanmean(stable, axis=0)).region_map()
    model = OrthoBlendshapeModel.fit(stable, take.labels, regions)
    return _naturalness_rows("demo face", model, [model.weights_to_values(model.project(stable, take.labels))])


def _animface():
    paths = [SHARED_DATA / "animface" / name for name in ANIMFACE]
    if not all(path.exists() for path in paths):
        return None
    takes = [core.mocap.read(path) for path in paths]
    regions = core.regions.auto_assign(takes[0].labels, np.nanmean(takes[0].positions, axis=0)).region_map()
    model = OrthoBlendshapeModel.fit(np.concatenate([t.positions for t in takes]), takes[0].labels, regions)
    values = [model.weights_to_values(model.project(t.positions, t.labels)) for t in takes]
    return model, values


def bench_shared_takes() -> list[Row]:
    loaded = _animface()
    if loaded is None:
        print(f"\n(curves benchmark on the shared takes skipped: {SHARED_DATA / 'animface'} not found)")
        return []
    model, values = loaded
    rows = []
    for tolerance in TOLERANCES_MM:
        rows += _reduction_rows("AnimFace takes", model, region_metrics(model, tolerance), values, tolerance,
                                TARGET_REDUCTION if tolerance == 0.5 else None)
    rows += _naturalness_rows("AnimFace takes", model, values)
    metrics, markers_only = region_metrics(model, 0.5), region_metrics(model, 0.5, None)
    # The choices behind the defaults, at 0.5 mm: parameterisation, least squares, joint key times.
    dense = sum(v.size for v in values)
    variants = [(name, {"parameterisation": name}) for name in catmull_rom.PARAMETERISATIONS]
    variants += [("no least squares (greedy + pruning only)", {"refine": False}),
                 ("joint key times", {"joint_keys": True})]
    for name, options in variants:
        keys, seconds, overshoot = 0, 0.0, 0.0
        parameterisation = options.get("parameterisation", catmull_rom.DEFAULT_PARAMETERISATION)
        for take_values in values:
            fits, t = fit_take(model, metrics, take_values, 0.5, catmull_rom.fit_region, **options)
            keys, seconds = keys + _keys(fits), seconds + t
            overshoot = max(overshoot, overshoot_mm(fits, markers_only, parameterisation))
        default = " (default)" if name == catmull_rom.DEFAULT_PARAMETERISATION else ""
        rows.append(Row(f"AnimFace 0.5 mm, {name}{default}: key reduction", dense / keys, None, "x",
                        note=f"{keys:,} keys; fit {seconds:.2f} s; largest unasked-for overshoot {overshoot:.3f} mm"))
    return rows


def bench_synthetic() -> list[Row]:
    take = core.synth.demo_take(seconds=SYNTH_FRAMES / 120.0, rate=120.0, seed=3)
    reference = [take.labels.index(label) for label in take.reference_labels]
    stable = core.stabilize.remove_rigid_motion(take.positions, reference).positions
    model = OrthoBlendshapeModel.fit(stable, take.labels, take.regions)
    values = model.weights_to_values(model.project(stable, take.labels))
    rows = []
    for tolerance in TOLERANCES_MM:
        metrics = region_metrics(model, tolerance)
        one_region = {"jaw": metrics["jaw"]}
        fits, seconds = fit_take(model, metrics, values, tolerance, catmull_rom.fit_region)
        worst = measured_error_mm(model, metrics, values, fits, catmull_rom.DEFAULT_PARAMETERISATION)
        over = seconds > TARGET_SECONDS or worst > tolerance + 1e-6
        # The naive greedy inserts one key at a time in Python: on one region (3 curves) only, scaled to 30.
        ours_jaw, ours_jaw_s = fit_take(model, one_region, values, tolerance, catmull_rom.fit_region)
        naive_jaw, naive_jaw_s = fit_take(model, one_region, values, tolerance, catmull_rom.fit_naive_greedy)
        rows.append(Row(f"30 x 100k synthetic, {tolerance:g} mm: fit time (target <= {TARGET_SECONDS:g} s)",
                        seconds, naive_jaw_s * len(metrics), "s",
                        note=f"{values.size / _keys(fits):.1f}x fewer keys ({_keys(fits):,}); measured max marker "
                             f"error {worst:.3f} mm; baseline: naive greedy on the jaw's 3 curves "
                             f"({naive_jaw_s:.2f} s, ours {ours_jaw_s:.2f} s there) x {len(metrics)} regions"
                             f"{' **OVER TARGET**' if over else ''}"))
        rows.append(Row(f"30 x 100k synthetic, {tolerance:g} mm: key reduction, jaw", 3 * SYNTH_FRAMES /
                        _keys(ours_jaw), 3 * SYNTH_FRAMES / _keys(naive_jaw), "x",
                        ratio=_keys(naive_jaw) / _keys(ours_jaw), note="ratio = naive keys / ours"))
    return rows


def bench_blender() -> list[Row]:
    """The Fit Curves operator on the AnimFace takes in headless Blender, and what reading fitted curves costs."""
    paths = [SHARED_DATA / "animface" / name for name in ANIMFACE]
    if not all(path.exists() for path in paths):
        print(f"\n(Blender curves benchmark skipped: {SHARED_DATA / 'animface'} not found)")
        return []
    from cli.headless import addon_module, bpy, enable_addon

    enable_addon()
    blend_data, model_ops = addon_module("operators.blend_data"), addon_module("operators.model")
    rows = []
    for path in paths:
        bpy.ops.wm.read_homefile(use_empty=True)
        bpy.ops.import_anim.facial_mocap(filepath=str(path))
        coll = bpy.data.collections[path.stem]
        bpy.ops.orthoface.auto_regions(take=coll.name)
        bpy.ops.orthoface.build_model(take=coll.name)
        obj = bpy.data.objects[f"{coll.name} Model"]
        bpy.ops.orthoface.project_take(take=coll.name, model=obj.name)
        model, key = model_ops.get_model(obj), obj.data.shape_keys
        frames = model_ops.load_stored(obj, "orthoface_projection")["frames"]
        def read(key=key, names=model.names, frames=frames):
            return blend_data.read_shape_key_values(key, names, frames)

        dense_read = best_time(read, repeat=3)
        start = time.perf_counter()
        bpy.ops.orthoface.fit_curves(model=obj.name, tolerance=0.5)
        fit_seconds = time.perf_counter() - start
        record = addon_module("operators.control_curves").curve_record(obj)
        fitted_read = best_time(read, repeat=3)
        bisection_read = _bisection_read_time(addon_module("core.curves"), read)
        rows.append(Row(f"fit_curves operator, {path.stem} ({frames.size:,} frames x 30), 0.5 mm", fit_seconds,
                        note=f"{record['dense_keys']:,} keys -> {record['control_keys']:,} "
                             f"({record['dense_keys'] / record['control_keys']:.1f}x fewer), backup kept"))
        rows.append(Row(f"read the 30 curves back, {path.stem}: fitted vs one key per frame", fitted_read,
                        dense_read, "s", note="Catmull-Rom segments solved directly (handles at the thirds in "
                                              "time); baseline: keys read as they are"))
        rows.append(Row(f"read the 30 curves back, {path.stem}: fitted, every segment by the general time solve vs "
                        f"one key per frame", bisection_read, dense_read, "s",
                        note=f"every Bezier frame solved for x(t) = frame (bracketed Newton, bisection where it "
                             f"does not settle; 48 bisection steps before): {bisection_read / fitted_read:.1f}x the "
                             f"direct read"))
    return rows


def _bisection_read_time(curves_module, read) -> float:
    """``read``'s best time with the direct path of core.curves switched off (every segment by bisection)."""
    saved = curves_module.THIRDS_TOLERANCE
    curves_module.THIRDS_TOLERANCE = -1.0
    try:
        return best_time(read, repeat=3)
    finally:
        curves_module.THIRDS_TOLERANCE = saved


def main(argv=None):
    """All tables; ``blender`` as the only argument: the Blender table alone (fit operator, reading curves back)."""
    import sys
    only_blender = (sys.argv[1:] if argv is None else argv) == ["blender"]
    if not only_blender:
        print_table("Curves: Catmull-Rom control keys on the AnimFace takes (ours vs naive greedy)",
                    bench_shared_takes())
        print_table("Curves: the fit and the naturalness, demo face (2,400 frames)", bench_demo_face())
        print_table("Curves: 30 curves x 100,000 frames (synthetic demo face, seed 3)", bench_synthetic())
    print_table("Curves: in Blender (headless)", bench_blender())


if __name__ == "__main__":
    main()
