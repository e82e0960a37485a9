"""How well propagation predicts real motion: the protocol the benchmark and the tests share.

From a held-out frame s, set one region's weights to those of frame t = s + lag (as if the animator had posed
that region), propagate, and compare every other modelled marker with the true frame t. Averaged over each
region in turn as the edited one. Use it to pick a method for your own takes.

Beside the methods, two baselines that see no edit: ``"none"`` (the rest of the face stays as it is at s) and
``"forecast"`` (the rest of the face at t predicted from frame s alone, by a linear forecast learnt on training
takes). At a long lag the face drifts back toward its mean pose whatever the animator does; a method that only
beats ``"none"`` by doing the same is forecasting, not propagating, and ``"forecast"`` shows it.

Capture noise: with ``noise`` (or a ``clean_takes`` pair) the edit and the propagation see the noisy take, as they
would on a real capture, and every error is measured against the clean one: the edit poses the region as the
clean take holds it at t, and each method's change (computed from the noisy frames) moves the clean frame s
(:func:`propagation_quality`). Train the model on noisy takes too (:func:`add_marker_noise`), or the protocol
measures a model that never saw noise.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .propagate import METHODS


def add_marker_noise(takes: Sequence[np.ndarray], noise: float, seed: int = 0) -> list[np.ndarray]:
    """Copies of ``takes`` with independent Gaussian noise of σ ``noise`` (the takes' units) on every coordinate,
    seeded: the jitter of a marker capture."""
    if not noise >= 0:
        raise ValueError(f"marker noise must be a σ >= 0, got {noise!r}")
    rng = np.random.default_rng(seed)
    return [np.asarray(take, dtype=np.float64) + rng.normal(0.0, noise, np.shape(take)) for take in takes]


def lag_forecast(model, takes: Sequence[np.ndarray], labels: Sequence[str], lag: int) -> np.ndarray:
    """(K,) factor per weight forecasting it ``lag`` frames ahead from the current frame: w(t + lag) ≈ a·w(t),
    least squares over every pair of frames ``lag`` apart within each of ``takes`` (training takes).

    Weights are centred on the training mean pose, so a < 1 is the pull back toward that pose. One factor per
    weight, not a full (K, K) regression: on takes of a few thousand frames the full one overfits and forecasts
    held-out frames worse than no forecast at all (+53% at 0.5 s on AnimFace)."""
    index = model.marker_indices(labels)
    cross, power = np.zeros(model.n_components), np.zeros(model.n_components)
    for take in takes:
        if len(take) > lag:
            weights = model.project(np.asarray(take)[:, index], model.model_labels)
            now, later = weights[:len(weights) - lag], weights[lag:]
            cross += np.sum(now * later, axis=0)
            power += np.sum(now * now, axis=0)
    if not power.any():
        raise ValueError(f"no training take is longer than the lag of {lag} frames")
    return np.divide(cross, power, out=np.ones_like(cross), where=power > 0)


def propagation_quality(model, takes: Sequence[np.ndarray], labels: Sequence[str], lag: int,
                        methods: Sequence[str] = METHODS, forecast_takes: Sequence[np.ndarray] | None = None,
                        noise: float | None = None, clean_takes: Sequence[np.ndarray] | None = None,
                        seed: int = 0, keep_frame_noise: bool = False) -> dict:
    """Figures for held-out ``takes`` (each (F, M, 3) in ``labels`` order), lag in frames.

    ``noise`` (σ, the takes' units): propagate on ``takes`` plus seeded noise (:func:`add_marker_noise`) and score
    against ``takes``. ``clean_takes``: ``takes`` are noisy already and these (same shapes) are the truth. The
    face each method (and ``"none"``) moves is then the clean frame s, moved by what the method computed from
    the noisy one: the noise already in frame s is the same before and after any edit, no propagation can
    remove it, and left in it caps every method's gain whatever its statistics (a model fit to the clean take
    keeps only 68% of its gain on the Jaw take at 0.5 s with 0.5 mm). ``keep_frame_noise`` leaves it in.

    Returns ``rmse`` (metres; key ``"none"`` is no propagation, and ``"forecast"``, when ``forecast_takes``
    (training takes) are given, the no-edit forecast of :func:`lag_forecast`), ``fidelity`` (mean fraction of
    the requested edit the edited region keeps) and ``drift`` (largest motion, metres, of a locked region's
    markers while another is edited: jaw locked, or forehead when the jaw is the edited one), per method.
    """
    if noise is not None and clean_takes is not None:
        raise ValueError("give the marker noise or the clean takes, not both")
    if noise is not None:
        takes, clean_takes = add_marker_noise(takes, noise, seed), takes
    elif clean_takes is None:
        clean_takes = takes
    if len(clean_takes) != len(takes) or any(np.shape(c) != np.shape(t)
                                             for c, t in zip(clean_takes, takes, strict=True)):
        raise ValueError("each clean take must have the shape of its noisy take")
    index = model.marker_indices(labels)
    baselines = ("none",) if forecast_takes is None else ("none", "forecast")
    forecast = None if forecast_takes is None else lag_forecast(model, forecast_takes, labels, lag)
    squared = {name: [] for name in (*baselines, *methods)}
    fidelity = {name: [] for name in methods}
    drift = dict.fromkeys(methods, 0.0)
    for take, clean_take in zip(takes, clean_takes, strict=True):
        x, truth = np.asarray(take)[:, index], np.asarray(clean_take)[:, index]
        if len(x) <= lag:
            continue
        weights = model.project(x, model.model_labels)
        true_weights = weights if clean_take is take else model.project(truth, model.model_labels)
        base = x if keep_frame_noise else truth
        start, target = np.arange(len(x) - lag), np.arange(lag, len(x))
        if forecast is not None:
            predicted = weights[start] * forecast
            forecast_moved = model.apply_edit(base[start], weights[start], predicted, labels=model.model_labels)
        for region in model.region_names:
            rows = model.region_components[region]
            own = model.region_columns[region][::3] // 3
            others = np.setdiff1d(np.arange(len(model.model_labels)), own)
            edited = weights[start].copy()
            edited[:, rows] = true_weights[target][:, rows]
            requested = edited[:, rows] - weights[start][:, rows]
            squared["none"].append(np.sum((base[start] - truth[target])[:, others] ** 2, axis=-1).ravel())
            if forecast is not None:
                squared["forecast"].append(np.sum((forecast_moved - truth[target])[:, others] ** 2, axis=-1).ravel())
            locked = "forehead" if region == "jaw" else "jaw"
            locked_markers = model.region_columns[locked][::3] // 3 if locked in model.regions else None
            for method in methods:
                result = model.propagate(weights[start], edited, method=method)
                moved = model.apply_edit(base[start], weights[start], result, labels=model.model_labels)
                squared[method].append(np.sum((moved - truth[target])[:, others] ** 2, axis=-1).ravel())
                achieved = result[:, rows] - weights[start][:, rows]
                fidelity[method].append(np.sum(achieved * requested) / max(np.sum(requested ** 2), 1e-300))
                if locked_markers is not None:
                    held = model.propagate(weights[start], edited, locked=[locked], method=method)
                    held_moved = model.apply_edit(x[start], weights[start], held, labels=model.model_labels)
                    motion = np.abs(held_moved[:, locked_markers] - x[start][:, locked_markers]).max()
                    drift[method] = max(drift[method], float(motion))
    if not squared["none"]:
        raise ValueError(f"no held-out take is longer than the lag of {lag} frames")
    return {
        "rmse": {name: float(np.sqrt(np.mean(np.concatenate(v)))) for name, v in squared.items()},
        "fidelity": {name: float(np.mean(v)) for name, v in fidelity.items()},
        "drift": drift,
    }
