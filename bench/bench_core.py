"""Core benchmarks: fit at the paper's scale, projection, propagation latency, and quality on real takes."""

from __future__ import annotations

import time

import numpy as np

import core
from bench.common import SHARED_DATA, Row, best_time, peak_memory_mb, print_table
from core.evaluate import add_marker_noise, propagation_quality
from core.model import OrthoBlendshapeModel
from core.propagate import METHODS

ANIMFACE = ("JawMoCap.c3d", "CheeksMoCap.c3d", "EyebrowsMoCap.c3d")
ANIMFACE_REFERENCE = ["Eyebrow_Center", "NoseTop", "NoseHead", "NoseHead_L", "NoseHead_R"]
PAPER_FRAMES = 972_000          # 135 minutes at 120 Hz
NOISE_MM = (0.0, 0.2, 0.5, 1.0)  # σ of the marker noise added to every coordinate (optical capture: 0.1-0.5 mm)
LAGS_S = (0.5, 2.0)


def _demo_stable():
    take = core.synth.demo_take()
    reference = [take.labels.index(label) for label in take.reference_labels]
    return take, core.stabilize.remove_rigid_motion(take.positions, reference).positions


def bench_fit() -> list[Row]:
    take, stable = _demo_stable()
    tiles = -(-PAPER_FRAMES // len(stable))
    big = np.tile(stable.astype(np.float32), (tiles, 1, 1))[:PAPER_FRAMES]
    big += np.random.default_rng(0).normal(0, 1e-4, big.shape).astype(np.float32)  # no two tiles alike
    input_mb = big.nbytes / 1e6

    start = time.perf_counter()
    ours_mb, _ = peak_memory_mb(lambda: OrthoBlendshapeModel.fit(big, take.labels, take.regions, rate=take.rate))
    ours_s = time.perf_counter() - start

    def plain_numpy():
        flat = big.reshape(len(big), -1)
        return np.linalg.eigh(np.cov(flat, rowvar=False))

    start = time.perf_counter()
    base_mb, _ = peak_memory_mb(plain_numpy)
    base_s = time.perf_counter() - start
    note = f"{PAPER_FRAMES:,} frames x 90 markers, float32 input {input_mb:.0f} MB"
    return [Row("fit: wall time (target <= 10 s)", ours_s, base_s, "s",
                note=f"{note}; baseline: np.cov + eigh of the whole face"),
            Row("fit: peak memory above input (target <= 1000 MB)", ours_mb, base_mb, "MB",
                note="tracemalloc peak of numpy allocations")]


def bench_speed() -> list[Row]:
    take, stable = _demo_stable()
    model = OrthoBlendshapeModel.fit(stable, take.labels, take.regions, rate=take.rate)
    frames = np.tile(stable, (5, 1, 1))[:10_000]
    project_s = best_time(lambda: model.project(frames, labels=take.labels), repeat=5)
    plain_s = best_time(lambda: (frames.reshape(len(frames), -1)[:, :258] - model.mean) @ model.basis.T, repeat=5)
    rows = [Row("project 10,000 frames", project_s, plain_s, "s",
                note=f"{10_000 / project_s:,.0f} frames/s; baseline: one bare matmul, no label lookup")]
    weights = model.project(frames, labels=take.labels)
    rng = np.random.default_rng(0)
    jaw = model.region_components["jaw"]
    edited = weights.copy()
    edited[:, jaw] += rng.normal(0, 1, (len(weights), jaw.size)) * model.standard_deviations[jaw]
    for method in METHODS:
        model._operator_cache.clear()
        start = time.perf_counter()
        model.propagate(weights[0], edited[0], locked=["forehead"], method=method)
        cold = time.perf_counter() - start
        one = best_time(lambda method=method: model.propagate(weights[0], edited[0], locked=["forehead"],
                                                              method=method), repeat=7, number=200)
        batch = best_time(lambda method=method: model.propagate(weights, edited, locked=["forehead"], method=method),
                          repeat=5)
        rows.append(Row(f"propagate {method}: 1 frame (target <= 0.2 ms)", one, None, "s",
                        note=f"first call for a new edit pattern (builds its operator): {cold * 1e3:.2f} ms"))
        rows.append(Row(f"propagate {method}: 10,000 frames (target <= 20 ms)", batch, None, "s"))
    rows += _live_edit_rows(model, weights)
    return rows


def _live_edit_rows(model, weights) -> list[Row]:
    """core.live_edits on one edited key of a 100,000-frame take, beside propagating the whole take."""
    from core.live_edits import propagate_edits
    values = model.weights_to_values(np.tile(weights, (10, 1))).astype(np.float32).astype(np.float64)
    current = values.copy()
    current[50_000, model.region_components["jaw"][0]] += 1.0
    incremental = best_time(lambda: propagate_edits(model, values, current, locked=["forehead"]), repeat=5)
    sigma = model.standard_deviations
    full = best_time(lambda: model.propagate(values * sigma, current * sigma, locked=["forehead"]), repeat=3)
    return [Row("live_edits.propagate_edits: one key edited, 100,000 frames", incremental, full, "s",
                note="exact diff of the whole take, then propagate only the edited row; baseline: propagate "
                     "every frame")]


def _animface():
    paths = [SHARED_DATA / "animface" / name for name in ANIMFACE]
    if not all(path.exists() for path in paths):
        return None
    return [core.mocap.read(path) for path in paths]


def stabilised_positions(takes, stabilise: bool = True) -> list[np.ndarray]:
    labels = takes[0].labels
    if not stabilise:
        return [take.positions for take in takes]
    reference = [labels.index(label) for label in ANIMFACE_REFERENCE]
    return [core.stabilize.remove_rigid_motion(take.positions, reference).positions for take in takes]


def quality_on_real_takes(takes, regions, stabilise: bool, positions=None, rate=None, noise_mm: float = 0.0,
                          worst: bool = True):
    """Train on the first 70% of each take, test on the rest; returns a dict of figures (metres).

    ``positions`` (the takes' frames, e.g. resampled to ``rate``) default to the takes', stabilised or not. With
    ``noise_mm`` the model trains and propagates on the takes plus that much noise, scored against the clean
    frames (:func:`core.evaluate.propagation_quality`'s ``clean_takes``)."""
    labels = takes[0].labels
    rate = takes[0].rate if rate is None else rate
    clean = stabilised_positions(takes, stabilise) if positions is None else positions
    noisy = add_marker_noise(clean, noise_mm * 1e-3, seed=18) if noise_mm else clean
    split = [int(0.7 * len(p)) for p in clean]
    train = np.concatenate([p[:n] for p, n in zip(noisy, split, strict=True)])
    tests = [p[n:] for p, n in zip(noisy, split, strict=True)]
    clean_tests = [p[n:] for p, n in zip(clean, split, strict=True)]
    model = OrthoBlendshapeModel.fit(train, labels, regions, take_starts=np.cumsum([0] + split[:-1]), rate=rate)
    index = model.marker_indices(labels)
    figures = {"variance": dict(model.variance_retained)}

    # Held-out reconstruction: 30 region weights vs a 30-component whole-face PCA.
    flat_train = train[:, index].reshape(len(train), -1)
    mean = flat_train.mean(axis=0)
    _, _, vt = np.linalg.svd(flat_train - mean, full_matrices=False)
    whole = vt[:model.n_components]
    region_err, whole_err = [], []
    for test in tests:
        x = test[:, index]
        region_err.append(np.sum((model.reconstruct(model.project(x, model.model_labels)) - x) ** 2, axis=-1))
        flat = x.reshape(len(x), -1) - mean
        whole_err.append(np.sum(((flat @ whole.T @ whole) - flat).reshape(x.shape) ** 2, axis=-1))
    figures["rmse_region_model"] = np.sqrt(np.mean(np.concatenate(region_err)))
    figures["rmse_whole_face_pca"] = np.sqrt(np.mean(np.concatenate(whole_err)))

    for lag_s in LAGS_S:
        figures[lag_s] = propagation_quality(model, tests, labels, int(round(lag_s * rate)),
                                             forecast_takes=[p[:n] for p, n in zip(noisy, split, strict=True)],
                                             clean_takes=clean_tests)
    if worst:
        whole = OrthoBlendshapeModel.fit(np.concatenate(noisy), labels, regions, rate=rate,
                                         take_starts=np.cumsum([0] + [len(p) for p in noisy[:-1]]))
        figures["worst_response"] = {method: worst_free_response(whole, method) for method in METHODS}
    return figures


def resampled(positions: np.ndarray, rate: float, new_rate: float) -> np.ndarray:
    """``positions`` resampled from ``rate`` to ``new_rate`` frames per second (cubic spline through time)."""
    from scipy.interpolate import CubicSpline
    times = np.arange(len(positions)) / rate
    return CubicSpline(times, positions, axis=0)(np.arange(0.0, times[-1] + 1e-9, 1.0 / new_rate))


def gain(figures, lag_s: float, method: str = "conditional") -> float:
    """Error reduction of ``method`` against no propagation, in percent (positive: better)."""
    rmse = figures[lag_s]["rmse"]
    return 100 * (1 - rmse[method] / rmse["none"])


def worst_free_response(model, method: str) -> tuple[float, str]:
    """Largest change of a free weight (in its σ) for a 1σ edit of any region's first weight, with no lock or
    any one other region locked; and the case that reached it."""
    sigma = model.standard_deviations
    zero = np.zeros(model.n_components)
    worst, case = 0.0, ""
    for region in model.region_names:
        first = model.region_components[region][0]
        for lock in [None] + [r for r in model.region_names if r != region]:
            edit = zero.copy()
            edit[first] = sigma[first]
            locked = [] if lock is None else [lock]
            result = model.propagate(zero, edit, locked=locked, method=method)
            free = core.propagate.free_components(model, [region], locked)
            response = float(np.abs(result[free] / sigma[free]).max())
            if response > worst:
                worst, case = response, f"{model.names[first]} edited, {lock or 'nothing'} locked"
    return worst, case


def bench_quality() -> list[Row]:
    takes = _animface()
    if takes is None:
        print("\n(quality benchmark skipped: ../shared/data/animface not found)")
        return []
    # The AnimFace layout as auto-assignment finds it (tests check it equals the data README's map).
    regions = core.regions.auto_assign(takes[0].labels, np.nanmean(takes[0].positions, axis=0)).region_map()
    rows = []
    for stabilise in (False, True):
        label = "stabilised" if stabilise else "raw"
        figures = quality_on_real_takes(takes, regions, stabilise)
        if not stabilise:
            variance = figures["variance"]
            rows.append(Row("variance retained, 3 components per region (min / mean)",
                            min(variance[r] for r in regions), None, "",
                            note=", ".join(f"{r} {variance[r]:.3f}" for r in regions)))
        rows.append(Row(f"held-out RMSE, 30 region weights vs 30-component whole-face PCA ({label})",
                        figures["rmse_region_model"] * 1e3, figures["rmse_whole_face_pca"] * 1e3, "mm"))
        for lag_s in LAGS_S:
            result = figures[lag_s]
            none = result["rmse"]["none"]
            rows.append(Row(f"propagation RMSE, lag {lag_s} s, no propagation ({label})", none * 1e3, None, "mm"))
            forecast = result["rmse"]["forecast"]
            rows.append(Row(f"propagation RMSE, lag {lag_s} s, no-edit forecast ({label})", forecast * 1e3,
                            none * 1e3, "mm", note=f"{100 * (forecast / none - 1):+.1f}% vs none, without the edit: "
                                                   "each weight's lag forecast (pull toward the mean pose)"))
            for method in METHODS:
                rmse = result["rmse"][method]
                rows.append(Row(f"propagation RMSE, lag {lag_s} s, {method} ({label})", rmse * 1e3, none * 1e3,
                                "mm", note=f"{100 * (rmse / none - 1):+.1f}% vs none; edit fidelity "
                                           f"{result['fidelity'][method]:.3f}; locked drift "
                                           f"{result['drift'][method] * 1e3:.1e} mm"))
        for method in METHODS:
            worst, case = figures["worst_response"][method]
            rows.append(Row(f"worst free-weight response to a 1σ edit, {method} ({label}; target <= 3σ)", worst,
                            3.0, "σ", note=f"{case}; all 3 takes, every region edited, no lock or one other locked"
                                           + (" OVER TARGET" if worst > 3.0 + 1e-9 else "")))
    return rows


def bench_noise() -> list[Row]:
    """Every method and both baselines with 0-1 mm of marker noise (stabilised takes, scored against the clean
    frames), and the default's gain at 30 and 120 Hz (the takes resampled) beside 60 Hz."""
    takes = _animface()
    if takes is None:
        print("\n(noise benchmark skipped: ../shared/data/animface not found)")
        return []
    regions = core.regions.auto_assign(takes[0].labels, np.nanmean(takes[0].positions, axis=0)).region_map()
    rows = []
    gains = {}
    for noise_mm in NOISE_MM:
        figures = quality_on_real_takes(takes, regions, True, noise_mm=noise_mm, worst=False)
        for lag_s in LAGS_S:
            result = figures[lag_s]
            none = result["rmse"]["none"]
            rows.append(Row(f"{noise_mm:.1f} mm noise, lag {lag_s} s, no propagation", none * 1e3, None, "mm"))
            for name in ("forecast", *METHODS):
                rmse = result["rmse"][name]
                note = f"{100 * (rmse / none - 1):+.1f}% vs none"
                if name == "conditional":
                    gains[noise_mm, lag_s] = gain(figures, lag_s)
                    note += f"; keeps {gains[noise_mm, lag_s] / gains[0.0, lag_s]:.0%} of its noise-free gain"
                rows.append(Row(f"{noise_mm:.1f} mm noise, lag {lag_s} s, {name}", rmse * 1e3, none * 1e3, "mm",
                                note=note))
    clean = stabilised_positions(takes)
    rate = takes[0].rate
    for noise_mm in (0.0, 0.5):
        at = {new_rate: quality_on_real_takes(takes, regions, True, positions=[resampled(p, rate, new_rate)
                                                                             for p in clean],
                                              rate=new_rate, noise_mm=noise_mm, worst=False)
              for new_rate in (30.0, 120.0)}
        for lag_s in LAGS_S:
            base = gains[noise_mm, lag_s]
            for new_rate, figures in at.items():
                value = gain(figures, lag_s)
                rows.append(Row(f"conditional gain at {new_rate:.0f} Hz vs 60 Hz, {noise_mm:.1f} mm noise, lag "
                                f"{lag_s} s (target: within 10%)", value, base, "%",
                                note=f"takes resampled (cubic spline), then noise; {value - base:+.2f} points"
                                     + (" OVER TARGET" if abs(value - base) > 0.1 * abs(base) else "")))
    return rows


def main():
    print_table("Core: fit at the paper's scale", bench_fit())
    print_table("Core: projection and propagation speed", bench_speed())
    print_table("Core: quality on the AnimFace takes (train on first 70%, test on the rest)", bench_quality())
    print_table("Core: propagation under capture noise and at other frame rates (AnimFace, stabilised)",
                bench_noise())


if __name__ == "__main__":
    main()
