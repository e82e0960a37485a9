"""The quality report: a fitted model's figures on a take, as a plain dict, Markdown, JSON and PNG charts.

What a supervisor gets (all distances in millimetres):

* **variance kept** by each region's blendshapes and each internal node of the hierarchy (fraction, fit take);
* **held-out reconstruction**: the same model settings refitted on the first 70% of the take (in time), and the
  rest reconstructed from its 30 region weights, per region and overall, beside a whole-face PCA with as many
  components (what orthogonal, local controls cost);
* **propagation quality** of each method (:func:`core.evaluate.propagation_quality` on the held-out part, with
  the refitted model) at lags of 0.5 s and 2 s;
* **naturalness** of every frame: the model's naturalness (the Mahalanobis distance of its weights under the
  fit take's Gaussian, ``weight_covariance``), against the model's warning threshold;
* **key reduction** of the curve fit, when the caller passes its figures (``curve_fit``).

:func:`quality_figures` computes the dict (JSON-ready: finite floats or None), :func:`render_markdown` turns it
into Markdown, :func:`write_plots` draws the charts with :mod:`core.plot`, and :func:`write_report` writes
everything into a folder.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from scipy.stats import chi2

from . import model as _model_module
from . import plot
from .edits import EDIT_TOLERANCE, changed_weights
from .evaluate import propagation_quality
from .propagate import DEFAULT_METHOD, METHODS

TRAIN_FRACTION = 0.7
LAGS_SECONDS = (0.5, 2.0)
NATURALNESS_QUANTILE = 0.99
# Most (s, s + lag) frame pairs the propagation protocol measures; more are sampled as even stretches.
PROTOCOL_MAX_PAIRS = 4000
FORECAST_MAX_PAIRS = 20000
MM = 1e3
REPORT_FORMAT = 1


# ----------------------------------------------------------------------------------------------- naturalness

def weight_naturalness(model, weights) -> np.ndarray:
    """The model's naturalness (:meth:`~core.model.OrthoBlendshapeModel.naturalness`: the Mahalanobis distance of
    a frame's weights under the fit take's Gaussian, about sqrt(K) for a typical frame) of each row of ``weights``
    (F, K), NaN where a frame's weights are not finite (a gap). The one definition lives in the model, so the
    report and live propagation's warnings agree."""
    weights = np.atleast_2d(np.asarray(weights, dtype=np.float64))
    if weights.shape[1] != model.n_components:
        raise ValueError(f"weights have {weights.shape[1]} columns but the model has {model.n_components} "
                         f"components")
    finite = np.isfinite(weights).all(axis=1)
    distance = np.full(len(weights), np.nan)
    if finite.any():
        distance[finite] = np.asarray(model.naturalness(weights[finite]), dtype=np.float64).reshape(-1)
    return distance


def gaussian_threshold(n_components: int, quantile: float = NATURALNESS_QUANTILE) -> float:
    """The distance a fraction ``quantile`` of Gaussian frames stay under: sqrt of the χ² quantile, K dof."""
    return float(np.sqrt(chi2.ppf(quantile, n_components)))


def naturalness_threshold(model) -> tuple[float, str]:
    """(threshold, what it means): the model's own ``naturalness_threshold`` (the distance live propagation warns
    above: a high percentile of the fit take's frames) when it has one, else the Gaussian's
    ``NATURALNESS_QUANTILE`` quantile (a model stored before thresholds were)."""
    own = getattr(model, "naturalness_threshold", None)
    if own is not None and np.isfinite(own):
        percentile = getattr(_model_module, "NATURALNESS_PERCENTILE", None)
        where = f" ({percentile:g}th percentile of the fit take's frames)" if percentile else ""
        return float(own), f"the model's warning threshold{where}"
    return gaussian_threshold(model.n_components), f"{NATURALNESS_QUANTILE:.0%} of Gaussian frames"


# ----------------------------------------------------------------------------------------------- held out

def _valid_frames(positions: np.ndarray) -> np.ndarray:
    return np.isfinite(positions).all(axis=(1, 2))


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(start, stop) of each run of True in ``mask``."""
    padded = np.concatenate([[False], mask, [False]]).astype(np.int8)
    edges = np.flatnonzero(np.diff(padded))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True))


def refit_settings(model) -> dict:
    """The keyword arguments that refit ``model``'s settings on other frames."""
    settings = dict(model.hyperparameters)
    leaf_variance = settings.get("leaf_variance", float("nan"))
    children = {node: list(kids) for node, kids in model.hierarchy.children.items()}
    return {"leaf_components": int(settings.get("leaf_components", 3)),
                "mid_components": int(settings.get("mid_components", 10)),
                "root_components": int(settings.get("root_components", 20)),
                "leaf_variance": None if not np.isfinite(leaf_variance) else float(leaf_variance),
                "hierarchy": children,
                **({} if model.fit_rate is None else {"rate": model.fit_rate})}


def split_in_time(positions: np.ndarray, train_fraction: float = TRAIN_FRACTION):
    """(train frames, train take_starts, test runs): the first ``train_fraction`` of the frames in time, gap
    frames dropped (each gap starts a new piece, so no motion is learned across it), and the rest as contiguous
    gap-free runs."""
    if not 0.0 < train_fraction < 1.0:
        raise ValueError(f"train_fraction must be in (0, 1), got {train_fraction!r}")
    valid = _valid_frames(positions)
    split = int(round(train_fraction * len(positions)))
    train_mask = valid.copy()
    train_mask[split:] = False
    train_runs = _runs(train_mask)
    train = positions[train_mask]
    starts = np.cumsum([0] + [stop - start for start, stop in train_runs])[:-1]
    test_mask = valid.copy()
    test_mask[:split] = False
    tests = [positions[start:stop] for start, stop in _runs(test_mask)]
    return train, starts[1:] if len(starts) > 1 else np.zeros(0, int), tests


def held_out_figures(model, positions, labels: Sequence[str], train_fraction: float = TRAIN_FRACTION,
                     scale: float = 1.0):
    """Refit ``model``'s settings on the first part of the take and reconstruct the rest.

    ``positions`` (F, M, 3) in ``labels`` order, in the model's units: metres times ``scale``. Returns
    ``(figures, train_model, test_runs, train_runs)``; the runs are gap-free (f, Mm, 3) stretches in
    ``model_labels`` order, for the propagation protocol (the test runs) and its no-edit forecast (the train runs).
    """
    mm = MM / scale
    index = model.marker_indices(labels)
    x = np.asarray(positions, dtype=np.float64)[:, index]
    train, take_starts, tests = split_in_time(x, train_fraction)
    n_test = sum(len(t) for t in tests)
    if len(train) < 2 or n_test == 0:
        raise ValueError(f"the take has too few gap-free frames to hold out {1 - train_fraction:.0%} of them "
                         f"({len(train)} training, {n_test} test frames)")
    trained = type(model).fit(train, model.model_labels, model.regions, take_starts=take_starts,
                              **refit_settings(model))
    test = np.concatenate(tests)
    error = trained.reconstruct(trained.project(test, trained.model_labels)) - test
    squared = np.sum(error ** 2, axis=-1)                       # (f, Mm)
    per_region = {region: float(np.sqrt(np.mean(squared[:, trained.region_columns[region][::3] // 3])) * mm)
                  for region in trained.region_names}

    # The whole-face PCA from its covariance (D x D), not an SVD of the frames: a long take stays cheap.
    flat_train = train.reshape(len(train), -1)
    mean = flat_train.mean(axis=0)
    centred = flat_train - mean
    values, vectors = np.linalg.eigh(centred.T @ centred)
    whole = vectors[:, ::-1][:, :min(trained.n_components, len(values))].T
    flat = test.reshape(len(test), -1) - mean
    whole_squared = np.sum(((flat @ whole.T) @ whole - flat).reshape(test.shape) ** 2, axis=-1)
    figures = {
        "train_fraction": float(train_fraction),
        "train_frames": int(len(train)),
        "test_frames": int(n_test),
        "rmse_mm": float(np.sqrt(np.mean(squared)) * mm),
        "per_region_mm": per_region,
        "whole_face_pca_components": int(len(whole)),
        "whole_face_pca_rmse_mm": float(np.sqrt(np.mean(whole_squared)) * mm),
        "whole_face_pca_per_region_mm": {
            region: float(np.sqrt(np.mean(whole_squared[:, trained.region_columns[region][::3] // 3])) * mm)
            for region in trained.region_names},
    }
    return figures, trained, tests, np.split(train, take_starts)


def protocol_stretches(tests, lag: int, max_pairs: int = PROTOCOL_MAX_PAIRS) -> list[np.ndarray]:
    """The held-out runs, or evenly spaced stretches of them when they hold more than ``max_pairs`` (s, s + lag)
    frame pairs: the protocol costs a propagation per pair, region and method, and a long take's estimate is
    already steady at a few thousand pairs."""
    usable = [t for t in tests if len(t) > lag]
    total = sum(len(t) - lag for t in usable)
    if total <= max_pairs:
        return usable
    length = max(4 * lag, 1000)                        # few, long stretches: the protocol's cost is per stretch
    starts = [(i, s) for i, t in enumerate(usable) for s in range(0, len(t) - length + 1, length)]
    if not starts:
        return usable
    count = max(1, min(len(starts), max_pairs // (length - lag)))
    picked = np.linspace(0, len(starts) - 1, count).round().astype(int)
    return [usable[i][s:s + length] for i, s in (starts[j] for j in np.unique(picked))]


def propagation_figures(trained_model, tests, rate: float, lags_seconds=LAGS_SECONDS, methods=METHODS,
                        scale: float = 1.0, max_pairs: int = PROTOCOL_MAX_PAIRS, train_runs=None) -> dict:
    """:func:`core.evaluate.propagation_quality` of each method at each lag, in mm (positions are metres times
    ``scale``), with the error reduction against no propagation. Lags longer than every held-out run are listed
    with ``skipped``; a long take is measured on evenly spaced stretches (:func:`protocol_stretches`). With
    ``train_runs`` (the training frames), the no-edit ``"forecast"`` baseline is measured too: a method that only
    beats ``"none"`` by pulling the face back toward its mean pose does no better than it."""
    mm = MM / scale
    out = {}
    for lag_s in lags_seconds:
        lag = max(int(round(lag_s * rate)), 1)
        key = f"{lag_s:g}s"
        if not any(len(t) > lag for t in tests):
            out[key] = {"lag_seconds": float(lag_s), "lag_frames": lag,
                        "skipped": f"no held-out stretch is longer than {lag} frames"}
            continue
        stretches = protocol_stretches(tests, lag, max_pairs)
        forecast = None
        if train_runs is not None and any(len(run) > lag for run in train_runs):
            # One factor per weight: a few ten thousand training pairs pin it down.
            forecast = protocol_stretches(train_runs, lag, FORECAST_MAX_PAIRS)
        quality = propagation_quality(trained_model, stretches, trained_model.model_labels, lag, methods,
                                      forecast_takes=forecast)
        none = quality["rmse"]["none"]
        out[key] = {
            "lag_seconds": float(lag_s), "lag_frames": lag,
            "frame_pairs": int(sum(len(t) - lag for t in stretches)),
            "rmse_mm": {name: value * mm for name, value in quality["rmse"].items()},
            "reduction": {name: (1.0 - quality["rmse"][name] / none) if none > 0 else None for name in methods},
            "fidelity": dict(quality["fidelity"]),
            "drift_mm": {name: value * mm for name, value in quality["drift"].items()},
        }
    return out


# ----------------------------------------------------------------------------------------------- figures

def curve_fit_figures(curve_fit: Mapping | None) -> dict | None:
    """The curve fit's figures as given (``keys_before``, ``keys_after`` and any other numbers), plus the key
    reduction they imply."""
    if curve_fit is None:
        return None
    figures = {str(k): v for k, v in curve_fit.items()}
    try:
        before, after = int(figures["keys_before"]), int(figures["keys_after"])
    except (KeyError, TypeError, ValueError):
        raise ValueError("curve_fit needs whole numbers 'keys_before' and 'keys_after'") from None
    if before < 0 or after < 0:
        raise ValueError(f"curve_fit key counts must not be negative, got {before} and {after}")
    figures["keys_before"], figures["keys_after"] = before, after
    figures["key_reduction"] = 1.0 - after / before if before else None
    figures["keys_ratio"] = before / after if after else None
    return figures


def _distance_summary(distance: np.ndarray, frames: np.ndarray, threshold: float) -> dict:
    finite = distance[np.isfinite(distance)]
    worst = int(np.nanargmax(distance)) if finite.size else None
    return {
        "mean": float(finite.mean()) if finite.size else None,
        "median": float(np.median(finite)) if finite.size else None,
        "p95": float(np.percentile(finite, 95)) if finite.size else None,
        "max": float(finite.max()) if finite.size else None,
        "max_frame": float(frames[worst]) if worst is not None else None,
        "fraction_over_threshold": float(np.mean(finite > threshold)) if finite.size else None,
        "distance": [round(float(d), 4) if np.isfinite(d) else None for d in distance],
    }


def edited_naturalness(model, weights, edited_weights, frames, threshold: float) -> dict:
    """The naturalness of the curves as they are now (``edited_weights``, (F, K) on the same frames as the take's
    projected ``weights``), and how many frames differ from the capture (by more than the edit tolerance, in σ):
    the animator's edits and their propagation, and a curve fit's error too."""
    edited_weights = np.asarray(edited_weights, dtype=np.float64)
    if edited_weights.shape != np.shape(weights):
        raise ValueError(f"the edited weights are {edited_weights.shape}, the take's {np.shape(weights)}")
    summary = _distance_summary(weight_naturalness(model, edited_weights), frames, threshold)
    changed = changed_weights(model, np.nan_to_num(weights), np.nan_to_num(edited_weights), EDIT_TOLERANCE)
    summary["frames_changed"] = int(changed.any(axis=1).sum())
    return summary


def quality_figures(model, positions, labels: Sequence[str], rate: float, *, take_name: str = "",
                    frames=None, curve_fit: Mapping | None = None, train_fraction: float = TRAIN_FRACTION,
                    lags_seconds=LAGS_SECONDS, methods=METHODS, scale: float = 1.0, edited_weights=None) -> dict:
    """Every figure of the report, as a JSON-ready dict.

    ``model`` is the fitted :class:`~core.model.OrthoBlendshapeModel`; ``positions`` (F, M, 3) the take in
    the model's units, metres times ``scale`` (a Blender import scale; NaN in gaps), named by ``labels``;
    ``rate`` its frame rate (Hz); ``frames`` the take's frame numbers (default 0..F-1), for the naturalness
    curve; ``curve_fit`` the curve fit's figures (see
    :func:`curve_fit_figures`); ``edited_weights`` (F, K) the weights the curves hold now on those frames, so
    the naturalness shows what the edits did beside the take as captured.
    """
    positions = np.asarray(positions, dtype=np.float64)
    if positions.ndim != 3 or positions.shape[1:] != (len(labels), 3):
        raise ValueError(f"positions must be (frames, {len(labels)}, 3), got {positions.shape}")
    if not rate > 0:
        raise ValueError(f"rate must be positive, got {rate!r}")
    if not scale > 0:
        raise ValueError(f"scale must be positive, got {scale!r}")
    frames = np.arange(len(positions)) if frames is None else np.asarray(frames, dtype=np.float64)
    if len(frames) != len(positions):
        raise ValueError(f"{len(frames)} frame numbers for {len(positions)} frames")
    index = model.marker_indices(labels)
    weights = model.project(positions, labels)
    distance = weight_naturalness(model, weights)
    threshold, threshold_meaning = naturalness_threshold(model)
    held_out, trained, tests, train_runs = held_out_figures(model, positions, labels, train_fraction, scale)
    nodes = [node for node in model.hierarchy.order if node not in model.regions]
    nodes = nodes[1:] + nodes[:1]                     # the halves first, the whole face (the root) last
    naturalness = {"threshold": threshold, "threshold_meaning": threshold_meaning,
                   "expected": float(np.sqrt(model.n_components)),
                   **_distance_summary(distance, frames, threshold), "frames": frames.tolist()}
    if edited_weights is not None:
        naturalness["edited"] = edited_naturalness(model, weights, edited_weights, frames, threshold)
    figures = {
        "format": REPORT_FORMAT,
        "take": {"name": take_name, "frames": int(len(positions)), "rate": float(rate),
                 "gap_frames": int((~_valid_frames(positions[:, index])).sum()),
                 "first_frame": float(frames[0]) if len(frames) else None},
        "model": {"components": int(model.n_components), "markers": len(model.model_labels),
                  "regions": {r: len(model.regions[r]) for r in model.region_names},
                  "fit_frames": int(model.n_frames_fit), "default_method": DEFAULT_METHOD,
                  "statistics_note": model.statistics_note},
        "variance": {
            "regions": {r: float(model.variance_retained[r]) for r in model.region_names},
            "nodes": {n: float(model.variance_retained[n]) for n in nodes},
            "components": {n: int(model.components[n]) for n in (*model.region_names, *nodes)},
        },
        "held_out": held_out,
        "propagation": propagation_figures(trained, tests, rate, lags_seconds, methods, scale,
                                           train_runs=train_runs),
        "naturalness": naturalness,
        "curve_fit": curve_fit_figures(curve_fit),
    }
    return json_ready(figures)


def json_ready(value):
    """``value`` with numpy scalars as Python numbers and non-finite floats as None (strict JSON)."""
    if isinstance(value, Mapping):
        return {str(k): json_ready(v) for k, v in value.items()}
    if isinstance(value, list | tuple | np.ndarray):
        return [json_ready(v) for v in value]
    if isinstance(value, bool | np.bool_):
        return bool(value)
    if isinstance(value, int | np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        return float(value) if math.isfinite(value) else None
    return value


# ----------------------------------------------------------------------------------------------- output

PREVIEW_IMAGE = "preview.png"
PLOTS = {
    "variance": "variance.png",
    "held_out": "held_out.png",
    "propagation": "propagation.png",
    "naturalness": "naturalness.png",
}


def write_plots(figures: Mapping, directory) -> dict[str, Path]:
    """Draw the report's charts into ``directory``; returns chart name → path."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    paths = {}
    variance = figures["variance"]
    names = list(variance["regions"]) + list(variance["nodes"])
    values = [variance["regions"][n] for n in variance["regions"]] + [variance["nodes"][n] for n in variance["nodes"]]
    paths["variance"] = plot.bar_chart(
        directory / PLOTS["variance"], names, values, title="Variance kept per region and node",
        ylabel="fraction of variance", y_range=(0.0, 1.0), reference=0.9, reference_label="0.9 (the paper's aim)",
        value_format="{:.2f}", categories=["region"] * len(variance["regions"])
        + ["hierarchy node"] * len(variance["nodes"]))

    held = figures["held_out"]
    regions = list(held["per_region_mm"])
    values = [[held["per_region_mm"][r], held["whole_face_pca_per_region_mm"][r]] for r in regions]
    values.append([held["rmse_mm"], held["whole_face_pca_rmse_mm"]])
    paths["held_out"] = plot.bar_chart(
        directory / PLOTS["held_out"], regions + ["all"], values,
        title=f"Held-out reconstruction error (last {1 - held['train_fraction']:.0%})",
        ylabel="RMSE (mm)", value_format="{:.2f}",
        series=[f"{figures['model']['components']} region weights",
                f"whole-face PCA, {held['whole_face_pca_components']} components"])

    lags = [key for key, lag in figures["propagation"].items() if "rmse_mm" in lag]
    if lags:
        methods = list(figures["propagation"][lags[0]]["rmse_mm"])
        values = [[figures["propagation"][lag]["rmse_mm"][m] for m in methods] for lag in lags]
        paths["propagation"] = plot.bar_chart(
            directory / PLOTS["propagation"], [f"lag {figures['propagation'][lag]['lag_seconds']:g} s" for lag in lags],
            values, series=methods, title="Propagation error on held-out frames", ylabel="RMSE (mm)",
            value_format="{:.2f}")

    nat = figures["naturalness"]
    rate = figures["take"]["rate"]
    frames = np.asarray(nat["frames"], dtype=np.float64)
    seconds = (frames - frames[0]) / rate if frames.size else frames
    def distances(summary):
        return np.array([np.nan if d is None else d for d in summary["distance"]], dtype=np.float64)

    edited = nat.get("edited")
    changed = f"the curves now ({edited['frames_changed']} frames changed by edits or the curve fit)" if edited else ""
    series = ({"the take as captured": distances(nat), changed: distances(edited)} if edited
              else {"distance": distances(nat)})
    if seconds.size:
        paths["naturalness"] = plot.line_chart(
            directory / PLOTS["naturalness"], seconds, series,
            title="Naturalness over the take" + (": as captured and as edited" if edited else ""),
            xlabel="time (s)", ylabel="Mahalanobis distance", height=600,
            hlines={f"threshold ({nat['threshold']:.1f}): {nat['threshold_meaning']}": nat["threshold"],
                    f"typical (sqrt K = {nat['expected']:.1f})": nat["expected"]})
    return paths


def _number(value) -> str:
    return "–" if value is None else f"{value:.3f}"


def _percent(value) -> str:
    return "–" if value is None else f"{100 * value:.1f}%"


def render_markdown(figures: Mapping, plots: Mapping[str, str] | None = None) -> str:
    """The report as Markdown; ``plots`` maps chart name → (relative) image path to embed (``"preview"``: the
    face comparison, shown first)."""
    plots = plots or {}
    take, model = figures["take"], figures["model"]
    lines = [f"# OrthoFace quality report{': ' + take['name'] if take['name'] else ''}", ""]
    if "preview" in plots:
        lines += [f"![Preview: original capture | edit only | edit + propagation, at the frame of largest motion]"
                  f"({plots['preview']})", ""]
    lines += [f"Take: {take['frames']} frames at {take['rate']:g} Hz ({take['frames'] / take['rate']:.1f} s), "
              f"{take['gap_frames']} with gaps. Model: {model['components']} blendshapes over {model['markers']} "
              f"markers in {len(model['regions'])} regions, fitted on {model['fit_frames']} frames. "
              f"Distances in millimetres.", ""]
    if model.get("statistics_note"):
        lines += [f"**Note:** {model['statistics_note'][0].upper()}{model['statistics_note'][1:]}.", ""]

    variance = figures["variance"]
    lines += ["## Variance kept", "",
              "The fraction of each region's (and each hierarchy node's) marker variance its components keep.", "",
              "| node | components | variance kept |", "|---|---|---|"]
    for group in ("regions", "nodes"):
        for name, value in variance[group].items():
            lines.append(f"| {name} | {variance['components'][name]} | {value:.3f} |")
    lines += _image(plots, "variance")

    held = figures["held_out"]
    lines += ["## Held-out reconstruction", "",
              f"The model's settings refitted on the first {held['train_fraction']:.0%} of the take "
              f"({held['train_frames']} frames); the other {held['test_frames']} frames reconstructed from their "
              f"{model['components']} weights. Overall RMSE **{held['rmse_mm']:.3f} mm**; a whole-face PCA with "
              f"{held['whole_face_pca_components']} components: {held['whole_face_pca_rmse_mm']:.3f} mm (the price "
              f"of local, orthogonal controls; edits keep each frame's residual, so this error never reaches an "
              f"unedited frame).", "", "| region | RMSE (mm) | whole-face PCA (mm) |", "|---|---|---|"]
    lines += [f"| {region} | {value:.3f} | {held['whole_face_pca_per_region_mm'][region]:.3f} |"
              for region, value in held["per_region_mm"].items()]
    lines += _image(plots, "held_out")

    lines += ["## Propagation quality", "",
              "`core.evaluate.propagation_quality` on the held-out frames with the refitted model: from frame s, "
              "one region is set to its pose at s + lag and propagated; the error is over every other modelled "
              "marker against the true frame s + lag, averaged over each region as the edited one. Fidelity is the "
              "share of the requested edit kept; drift the largest motion of a locked region. Two baselines see no "
              "edit: *none* and *forecast* (each weight pulled toward the mean pose as the training frames do over "
              "the lag); a method is propagating, not forecasting, when it beats both.", ""]
    for lag in figures["propagation"].values():
        if "skipped" in lag:
            lines += [f"Lag {lag['lag_seconds']:g} s: skipped ({lag['skipped']}).", ""]
            continue
        lines += [f"**Lag {lag['lag_seconds']:g} s** ({lag['lag_frames']} frames; {lag['frame_pairs']} held-out "
                  f"frame pairs)", "",
                  "| method | RMSE (mm) | vs none | fidelity | drift (mm) |", "|---|---|---|---|---|",
                  f"| none (no edit, the face stays) | {_number(lag['rmse_mm']['none'])} | | | |"]
        if "forecast" in lag["rmse_mm"]:
            reduction = 1.0 - lag["rmse_mm"]["forecast"] / lag["rmse_mm"]["none"] if lag["rmse_mm"]["none"] else None
            lines.append(f"| forecast (no edit, the face drifts back toward its mean) | "
                         f"{_number(lag['rmse_mm']['forecast'])} | {_signed_percent(reduction)} | | |")
        for method in lag["reduction"]:
            default = " (default)" if method == model["default_method"] else ""
            lines.append(f"| {method}{default} | {_number(lag['rmse_mm'][method])} | "
                         f"{_signed_percent(lag['reduction'][method])} | {lag['fidelity'][method]:.3f} | "
                         f"{_number(lag['drift_mm'][method])} |")
        lines.append("")
    lines += _image(plots, "propagation")

    nat = figures["naturalness"]
    lines += ["## Naturalness", "",
              f"The Mahalanobis distance of each frame's weights under the model's Gaussian (typical value "
              f"sqrt K = {nat['expected']:.2f}). Threshold {nat['threshold']:.2f}: {nat['threshold_meaning']}.", "",
              "| curves | mean | median | 95th percentile | max (frame) | over threshold |",
              "|---|---|---|---|---|---|"]
    rows = [("the take as captured", nat)]
    if nat.get("edited"):
        rows.append((f"the curves now ({nat['edited']['frames_changed']} frames changed by edits or the curve fit)",
                     nat["edited"]))
    for name, summary in rows:
        lines.append(f"| {name} | {_number(summary['mean'])} | {_number(summary['median'])} | "
                     f"{_number(summary['p95'])} | {_number(summary['max'])} ({summary['max_frame']:g}) | "
                     f"{_percent(summary['fraction_over_threshold'])} |"
                     if summary["max"] is not None else f"| {name} | – | – | – | – | – |")
    lines += _image(plots, "naturalness")

    curves = figures.get("curve_fit")
    lines += ["## Curve fit", ""]
    if curves is None:
        lines += ["No curve fit in this run.", ""]
    else:
        known = {"keys_before", "keys_after", "key_reduction", "keys_ratio", "tolerance_mm", "regions_fitted"}
        ratio = f" ({curves['keys_ratio']:.1f}x fewer)" if curves["keys_ratio"] else ""
        within = (f", no marker moved more than {curves['tolerance_mm']:g} mm on any frame"
                  if curves.get("tolerance_mm") is not None else "")
        regions = f" in {curves['regions_fitted']} regions" if curves.get("regions_fitted") is not None else ""
        lines += [f"Catmull-Rom control keys{regions}: {curves['keys_before']:,} keys → {curves['keys_after']:,} "
                  f"keys, **{_percent(curves['key_reduction'])} fewer**{ratio}{within}.", ""]
        extra = {k: v for k, v in curves.items() if k not in known}
        if extra:
            lines += ["| figure | value |", "|---|---|"] + [f"| {k} | {_value(v)} |" for k, v in extra.items()]
            lines.append("")
    return "\n".join(lines).rstrip() + "\n"


def _signed_percent(value) -> str:
    return "–" if value is None else f"{-100 * value:+.1f}%"


def _value(value) -> str:
    return f"{value:.4g}" if isinstance(value, float) else str(value)


def _image(plots: Mapping[str, str], name: str) -> list[str]:
    return ["", f"![{name}]({plots[name]})", ""] if name in plots else []


def write_report(figures: Mapping, directory, stem: str = "report") -> dict[str, Path]:
    """Write ``<stem>.json``, ``<stem>.md`` and the charts into ``directory``; returns what → path."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    paths = dict(write_plots(figures, directory))
    paths["json"] = directory / f"{stem}.json"
    paths["json"].write_text(json.dumps(figures, indent=1, allow_nan=False) + "\n", encoding="utf-8")
    paths["markdown"] = directory / f"{stem}.md"
    relative = {name: path.name for name, path in paths.items() if name in PLOTS}
    if (directory / PREVIEW_IMAGE).is_file():              # the face comparison `run` renders beside the report
        relative["preview"] = PREVIEW_IMAGE
    paths["markdown"].write_text(render_markdown(figures, relative), encoding="utf-8")
    return paths


__all__ = ["gaussian_threshold", "naturalness_threshold", "quality_figures", "render_markdown", "weight_naturalness",
           "write_plots", "write_report"]
