"""Catmull-Rom control curves: few keys per weight curve that Blender evaluates exactly as the spline.

**The spline.** Keys ``(x_i, y_i)`` at increasing frames. Each segment is the cubic Hermite in *time* from key i
to key i+1 with slopes ``m_i`` (value per frame) from the Catmull-Rom construction of Barry and Goldman over
knots spaced ``h^alpha`` (``h``: the segments' frame spans; ``alpha`` 0 uniform, 0.5 centripetal, 1 chordal).
At an interior key that tangent is a weighted mean of the two neighbouring secant slopes ``s``::

    m_i = (a s_{i-1} + b s_i) / (a + b),  a = k_i h_{i-1} / k_{i-1},  b = k_{i-1} h_i / k_i,  k = h^alpha

so uniform weights each secant by its own segment's span, centripetal takes the plain mean, chordal (knots =
time: the three-point parabola's slope) favours the shorter segment. End keys take their segment's secant
slope. Knots come from time alone, not from (time, value) distances, for two reasons: a distance between a
frame and a slider value has no meaning (the result would depend on the units), and with knots fixed by the
key times the spline is *linear in the key values*, so fitting them is linear least squares.

**In Blender.** A segment from frame x0 to x1 (span h) is exactly the Bézier with handles at ``x0 + h/3`` and
``x1 - h/3`` in time: x(t) is then linear in t, so Blender's solve for t is exact, and a handle never reaches
past the other key (h/3 < h), so Blender's handle correction (:func:`core.curves.corrected_handles`) never
changes them. A key's left handle (for the segment before it) and right handle (after it) lie on one line of
slope ``m_i`` through the key, at distances h_{i-1}/3 and h_i/3 in time: collinear, so the curve is C1 in time
and ALIGNED would keep them, but FREE is written so Blender never touches them (see :func:`bezier_handles`).

**Fitting** (:func:`fit_region`) works per face region, in the animator's terms: the tolerance is the largest
displacement, in mm, that the fit may cause at any marker of the region on any frame, measured through the
region's basis rows and σ (:func:`marker_metric`), and the most the fit may move each frame's naturalness (the
model's Mahalanobis distance) through the region, as pseudo-markers measured the same way
(:func:`naturalness_metric`; both from :func:`region_fit_metric`). The parameterisation default is measured in
``bench/bench_curves.py`` (see :data:`DEFAULT_PARAMETERISATION`).
"""

from __future__ import annotations

import bisect
import heapq
from dataclasses import dataclass

import numpy as np
from scipy.linalg import solveh_banded

PARAMETERISATIONS = {"uniform": 0.0, "centripetal": 0.5, "chordal": 1.0}
# Measured on the AnimFace takes (bench/bench_curves.py): see the module docstring and README.
DEFAULT_PARAMETERISATION = "uniform"
# Least squares lowers the greedy fit's largest error by about a quarter: let the greedy go that far over first.
LEAST_SQUARES_OVERSHOOT = 1.3
# Coarse-to-fine frame steps of the greedy fit (long takes only), see fit_region.
COARSE_STEPS = (48, 12, 3)
MIN_FRAMES_PER_STEP = 256
# Keys on every third frame: their handles then sit on whole frames (see fit_region).
KEY_STEP = 3.0
# The most the fit may change a frame's naturalness (Mahalanobis distance) through one region's curves (see
# naturalness_metric; measured in bench/bench_curves.py: at 1.0 no more fitted frames than dense ones go over the
# threshold, on the AnimFace takes and on the demo face).
NATURALNESS_DISTANCE = 1.0


# ----------------------------------------------------------------------------------------------------------
# Evaluation

def _alpha(parameterisation: str) -> float:
    try:
        return PARAMETERISATIONS[parameterisation]
    except KeyError:
        raise ValueError(f"unknown Catmull-Rom parameterisation {parameterisation!r}: "
                         f"choose one of {', '.join(PARAMETERISATIONS)}") from None


def _check_keys(key_frames, key_values) -> tuple[np.ndarray, np.ndarray]:
    x = np.asarray(key_frames, dtype=np.float64)
    y = np.asarray(key_values, dtype=np.float64)
    if x.ndim != 1 or x.size == 0:
        raise ValueError(f"key frames must be a non-empty 1-D array, got shape {x.shape}")
    if y.shape[:1] != x.shape:
        raise ValueError(f"{x.size} key frames but key values of shape {y.shape}")
    if not (np.isfinite(x).all() and np.isfinite(y).all()):
        raise ValueError("key frames and values must be finite")
    if np.any(np.diff(x) <= 0):
        raise ValueError("key frames must be strictly increasing")
    return x, y


def slope_weights(key_frames, parameterisation: str = DEFAULT_PARAMETERISATION) -> tuple[np.ndarray, np.ndarray]:
    """Per key, the weights (w_prev, w_next) of its two secant slopes in its tangent (they sum to 1).

    The first key takes its next secant only, the last key its previous one.
    """
    x = np.asarray(key_frames, dtype=np.float64)
    alpha = _alpha(parameterisation)
    w_prev, w_next = np.zeros(x.size), np.zeros(x.size)
    if x.size < 2:
        return w_prev, w_next
    h = np.diff(x)
    k = h ** alpha
    a = k[1:] * h[:-1] / k[:-1]
    b = k[:-1] * h[1:] / k[1:]
    w_prev[1:-1], w_next[1:-1] = a / (a + b), b / (a + b)
    w_next[0], w_prev[-1] = 1.0, 1.0
    return w_prev, w_next


def slopes(key_frames, key_values, parameterisation: str = DEFAULT_PARAMETERISATION) -> np.ndarray:
    """Catmull-Rom tangent slope (value per frame) at each key; ``key_values`` (K,) or (K, C)."""
    x, y = _check_keys(key_frames, key_values)
    return _slopes(x, y, parameterisation)


def _slopes(x, y, parameterisation):
    if x.size < 2:
        return np.zeros_like(y)
    w_prev, w_next = slope_weights(x, parameterisation)
    shape = (-1,) + (1,) * (y.ndim - 1)
    secant = np.diff(y, axis=0) / np.diff(x).reshape(shape)
    m = np.empty_like(y)
    m[0], m[-1] = secant[0], secant[-1]
    m[1:-1] = w_prev[1:-1].reshape(shape) * secant[:-1] + w_next[1:-1].reshape(shape) * secant[1:]
    return m


def evaluate(key_frames, key_values, frames, parameterisation: str = DEFAULT_PARAMETERISATION) -> np.ndarray:
    """Values of the spline at ``frames``; constant before the first and after the last key (as Blender's
    default extrapolation). ``key_values`` (K,) gives (F,), (K, C) gives (F, C)."""
    x, y = _check_keys(key_frames, key_values)
    return _evaluate(x, y, np.asarray(frames, dtype=np.float64), parameterisation)


def _evaluate(x, y, frames, parameterisation):
    """:func:`evaluate` on keys already checked (the fit's inner loop)."""
    if x.size == 1:
        return np.broadcast_to(y[0], frames.shape + y.shape[1:]).copy()
    m = _slopes(x, y, parameterisation)
    # Each segment's Hermite cubic in t = (frame - x0) / h, as polynomial coefficients (Horner per frame).
    shape = (-1,) + (1,) * (y.ndim - 1)
    h = np.diff(x).reshape(shape)
    rise, m0, m1 = np.diff(y, axis=0), h * m[:-1], h * m[1:]
    c1, c2, c3 = m0, 3 * rise - 2 * m0 - m1, m0 + m1 - 2 * rise
    seg = np.clip(np.searchsorted(x, frames, side="right") - 1, 0, x.size - 2)
    t = np.clip((frames - x[seg]) / (x[seg + 1] - x[seg]), 0.0, 1.0).reshape(frames.shape + (1,) * (y.ndim - 1))
    out = y[seg] + t * (c1[seg] + t * (c2[seg] + t * c3[seg]))
    # From the last key on, its value exactly (Horner at t = 1 would round): constant extrapolation.
    out[frames >= x[-1]] = y[-1]
    return out


def frame_coefficients(key_frames, frames, parameterisation: str = DEFAULT_PARAMETERISATION):
    """The spline as a linear map of the key values: ``value(frames[f]) = sum_p coef[f, p] * y[cols[f, p]]``.

    Each frame depends on at most 4 keys (those around its segment). Returns ``(cols, coef)``, both (F, 4);
    out-of-range neighbours are clipped onto a valid column with coefficient 0.
    """
    x = np.asarray(key_frames, dtype=np.float64)
    frames = np.asarray(frames, dtype=np.float64).ravel()
    n = x.size
    if n == 1:
        return np.zeros((frames.size, 4), dtype=np.int64), np.tile([1.0, 0.0, 0.0, 0.0], (frames.size, 1))
    w_prev, w_next = slope_weights(x, parameterisation)
    h = np.diff(x)
    h_ext = np.concatenate([[1.0], h, [1.0]])           # h_ext[j + 1] = h_j; the phantom spans carry weight 0
    j = np.clip(np.searchsorted(x, frames, side="right") - 1, 0, n - 2)
    hj = h[j]
    t = np.clip((frames - x[j]) / hj, 0.0, 1.0)
    t2, t3 = t * t, t * t * t
    h00, h01 = 2 * t3 - 3 * t2 + 1, 3 * t2 - 2 * t3
    p, q = hj * (t3 - 2 * t2 + t), hj * (t3 - t2)
    wa0, wb0, wa1, wb1 = w_prev[j], w_next[j], w_prev[j + 1], w_next[j + 1]
    h_before, h_after = h_ext[j], h_ext[j + 2]
    coef = np.empty((frames.size, 4))
    coef[:, 0] = -p * wa0 / h_before
    coef[:, 1] = h00 + p * (wa0 / h_before - wb0 / hj) - q * wa1 / hj
    coef[:, 2] = h01 + p * wb0 / hj + q * (wa1 / hj - wb1 / h_after)
    coef[:, 3] = q * wb1 / h_after
    cols = np.clip(j[:, None] + np.arange(-1, 3), 0, n - 1)
    return cols, coef


# ----------------------------------------------------------------------------------------------------------
# Blender's Bézier keys

def bezier_handles(key_frames, key_values, parameterisation: str = DEFAULT_PARAMETERISATION):
    """Left and right handles, each (K, 2) as (frame, value), that make Blender's Bézier F-curve through the keys
    evaluate as the spline (write them with handle type FREE and interpolation BEZIER).

    The handles sit a third of each adjacent segment away in time along the key's tangent; the first key's left
    and the last key's right handle (outside the curve) mirror the other one, so they stay collinear too.
    """
    x, y = _check_keys(key_frames, key_values)
    if y.ndim != 1:
        raise ValueError(f"bezier_handles takes one curve's values (K,), got shape {y.shape}")
    m = slopes(x, y, parameterisation)
    h = np.diff(x)
    before = np.concatenate([h[:1], h]) / 3.0 if x.size > 1 else np.full(1, 1.0 / 3.0)
    after = np.concatenate([h, h[-1:]]) / 3.0 if x.size > 1 else np.full(1, 1.0 / 3.0)
    left = np.column_stack([x - before, y - m * before])
    right = np.column_stack([x + after, y + m * after])
    return left, right


@dataclass
class LocalUpdate:
    """What moving one key changes: the keys whose handles change (``indices``) with their new handles, and the
    frame range ``[start, end]`` outside which the curve's values stay exactly as they were."""

    indices: np.ndarray
    handle_left: np.ndarray
    handle_right: np.ndarray
    start: float
    end: float


def moved_key_update(key_frames, key_values, index: int, parameterisation: str = DEFAULT_PARAMETERISATION, *,
                     old_frame: float | None = None) -> LocalUpdate:
    """Handles to rewrite after key ``index`` moved (``key_frames``/``key_values`` hold its new place; it must stay
    between its neighbours in time; ``old_frame``: where it was, if it moved in time).

    A key's tangent depends on itself and its two neighbours, so only the moved key and its neighbours get new
    handles. Their tangents shape the segments touching them, so the values change from key ``index - 2`` to
    key ``index + 2`` (the spline's local support); moving an end key also changes the constant extrapolation
    beyond it (the range is then open on that side).
    """
    x, y = _check_keys(key_frames, key_values)
    if not 0 <= index < x.size:
        raise ValueError(f"key index {index} out of range for {x.size} keys")
    lo, hi = max(index - 2, 0), min(index + 2, x.size - 1)
    # The handles of keys index-1..index+1 depend on keys index-2..index+2 only, and inside that window they are
    # interior keys (or the curve's own ends), so evaluating the window alone gives exactly the full curve's.
    left, right = bezier_handles(x[lo:hi + 1], y[lo:hi + 1], parameterisation)
    affected = np.arange(max(index - 1, 0), min(index + 1, x.size - 1) + 1)
    left, right = left[affected - lo], right[affected - lo]
    start = -np.inf if index == 0 else float(x[lo] if old_frame is None else min(x[lo], old_frame))
    end = np.inf if index == x.size - 1 else float(x[hi] if old_frame is None else max(x[hi], old_frame))
    return LocalUpdate(affected, left, right, start, end)


def handles_to_fix(key_frames, key_values, handle_left, handle_right,
                   parameterisation: str = DEFAULT_PARAMETERISATION, tolerance: float = 1e-4):
    """Keys whose handles are not the spline's (e.g. keys an animator moved: Blender drags FREE handles along with
    their key, which leaves the key and its neighbours' tangents stale). Returns ``(indices, left, right)``: the
    keys to rewrite and all keys' correct handles. A handle counts as stale when it differs from the correct one,
    rounded to float32 as Blender stores it, by more than ``tolerance`` (frames or values): float32 holds frame
    100,000 only to 1/128 of a frame, so unrounded handles would all look stale on a long take.
    """
    left, right = bezier_handles(key_frames, key_values, parameterisation)

    def differs(given, correct):
        stored = np.asarray(correct, dtype=np.float32).astype(np.float64)
        return np.abs(np.asarray(given, dtype=np.float64) - stored).max(axis=1) > tolerance

    stale = differs(handle_left, left) | differs(handle_right, right)
    return np.flatnonzero(stale), left, right


# ----------------------------------------------------------------------------------------------------------
# The animator's tolerance: marker displacement in mm

def marker_metric(basis_rows, sigma, *, units_per_mm: float = 1e-3) -> np.ndarray:
    """(C, M, 3) marker displacement in mm per unit of each curve's value, for a region's C curves.

    ``basis_rows``: the region's (C, 3·M) rows of the model's basis restricted to its markers' columns (metres
    per unit weight); ``sigma``: the C weights' σ (curve value = weight / σ); ``units_per_mm``: model units in
    one mm (the model is in metres: 1e-3).
    """
    rows = np.asarray(basis_rows, dtype=np.float64)
    sigma = np.asarray(sigma, dtype=np.float64).ravel()
    if rows.ndim != 2 or rows.shape[1] % 3 or rows.shape[0] != sigma.size:
        raise ValueError(f"basis rows must be (C, 3*M) with C = {sigma.size} sigmas, got shape {rows.shape}")
    return (rows * (sigma[:, None] / units_per_mm)).reshape(rows.shape[0], -1, 3)


def naturalness_metric(whitening_rows, tolerance: float, distance: float) -> np.ndarray:
    """(C, P, 3) pseudo-markers to append to a region's :func:`marker_metric` (axis 1) so that a fit within
    ``tolerance`` mm also moves the model's naturalness (Mahalanobis distance) of every frame by at most
    ``distance`` through this region's curves.

    ``whitening_rows``: the region's (C, r) rows of the model's whitening in slider units (σ_c · W[c]), so the
    region's curve errors δ (F, C) contribute ``|δ @ rows|`` to the distance of the frame's error. That norm is
    ``sqrt(δ G δᵀ)`` with G = rows rowsᵀ (C × C) = L Lᵀ; the columns of L, three per pseudo-marker, give each
    pseudo-marker a 3-vector as the fit measures markers. With C ≤ 3 one pseudo-marker is the norm exactly;
    with more, P = ⌈C/3⌉ of them scaled by √P, whose largest is then at least the norm (a bound, not less).

    **Why the fit needs it.** A tolerance in mm alone lets the fit err most along directions that move markers
    little, and the model's Gaussian can be tight exactly there: on the demo face the upper lip's and the jaw's
    first components correlate at 0.9999, so a 0.2 σ error in one region breaks a correlation the training
    motion never broke, and 467 of 2,400 fitted frames went over the naturalness threshold.
    """
    rows = np.asarray(whitening_rows, dtype=np.float64)
    if rows.ndim != 2:
        raise ValueError(f"whitening rows must be (C, r), got shape {rows.shape}")
    if not (float(tolerance) > 0 and float(distance) > 0):
        raise ValueError(f"tolerance ({tolerance}) and distance ({distance}) must be positive")
    eigenvalues, vectors = np.linalg.eigh(rows @ rows.T)
    factor = vectors * np.sqrt(np.clip(eigenvalues, 0.0, None))          # factor @ factor.T == rows @ rows.T
    n_curves = rows.shape[0]
    pseudo = -(-n_curves // 3)
    factor = np.pad(factor, ((0, 0), (0, 3 * pseudo - n_curves))) * np.sqrt(pseudo)
    return factor.reshape(n_curves, pseudo, 3) * (float(tolerance) / float(distance))


def region_fit_metric(model, region: str, tolerance: float,
                      naturalness_distance: float | None = NATURALNESS_DISTANCE) -> tuple[np.ndarray, np.ndarray]:
    """(component columns, (C, M + P, 3) metric) with which *Fit Curves* and the live refit fit ``region`` of
    ``model`` (an :class:`~core.model.OrthoBlendshapeModel`) at ``tolerance`` mm: the region's markers
    (:func:`marker_metric`) and, unless ``naturalness_distance`` is None, the pseudo-markers of
    :func:`naturalness_metric` that bound the fit's change of each frame's naturalness through this region."""
    comps, cols = model.region_components[region], model.region_columns[region]
    sigma = model.standard_deviations[comps]
    metric = marker_metric(model.basis[np.ix_(comps, cols)], sigma)
    if naturalness_distance is None:
        return comps, metric
    rows = sigma[:, None] * model.naturalness_whitening[comps]
    return comps, np.concatenate([metric, naturalness_metric(rows, tolerance, naturalness_distance)], axis=1)


def marker_error(delta_values, metric) -> np.ndarray:
    """Per frame, the largest marker displacement (mm) that curve-value errors ``delta_values`` (F, C) cause."""
    delta = np.asarray(delta_values, dtype=np.float64)
    metric = np.asarray(metric, dtype=np.float64)
    # |delta @ metric_m|^2 = delta^T G_m delta with G_m = metric_m metric_m^T: a (F, C(C+1)/2) @ (., M) product
    # instead of forming every marker's (F, 3) displacement.
    i, j = np.triu_indices(metric.shape[0])
    gram = np.einsum("imk,jmk->ijm", metric, metric)[i, j] * np.where(i == j, 1.0, 2.0)[:, None]
    squared = (delta[:, i] * delta[:, j]) @ gram
    return np.sqrt(np.maximum(squared.max(axis=1, initial=0.0), 0.0))


def _capped_error(delta, metric, tolerance) -> np.ndarray:
    """Per frame, the region error of ``delta`` where it may exceed ``tolerance``, else a bound at or below it.

    By the triangle inequality the error is at most sum_c |delta_c| x (curve c's worst-marker reach); frames
    whose bound is within the tolerance (most of them, once a fit is close) skip the exact computation. Only
    the comparison with ``tolerance`` is exact: use :func:`marker_error` for the figures.
    """
    reach = np.linalg.norm(metric, axis=2).max(axis=1)
    bound = np.abs(delta) @ reach
    over = np.flatnonzero(bound > tolerance)
    if over.size:
        bound[over] = marker_error(delta[over], metric)
    return bound


def handles_to_fix_between(key_frames, key_values, handle_left, handle_right, first: int, last: int,
                           parameterisation: str = DEFAULT_PARAMETERISATION, tolerance: float = 1e-4):
    """:func:`handles_to_fix` for keys ``first``..``last`` changed (moved, inserted: everything else as the
    spline left it), in O(changed keys): only keys ``first - 1``..``last + 1`` can have stale handles (a key's
    tangent depends on itself and its two neighbours), and their correct handles come from keys ``first - 2``..
    ``last + 2`` alone. Returns ``(indices, left, right)``: the stale keys and their correct handles."""
    x, y = _check_keys(key_frames, key_values)
    first, last = max(int(first), 0), min(int(last), x.size - 1)
    lo, hi = max(first - 2, 0), min(last + 2, x.size - 1)
    left, right = bezier_handles(x[lo:hi + 1], y[lo:hi + 1], parameterisation)
    affected = np.arange(max(first - 1, 0), min(last + 1, x.size - 1) + 1)
    left, right = left[affected - lo], right[affected - lo]

    def differs(given, correct):
        stored = np.asarray(correct, dtype=np.float32).astype(np.float64)
        return np.abs(np.asarray(given, dtype=np.float64)[affected] - stored).max(axis=1) > tolerance

    stale = differs(handle_left, left) | differs(handle_right, right)
    return affected[stale], left[stale], right[stale]


# ----------------------------------------------------------------------------------------------------------
# Fitting

@dataclass
class ControlCurve:
    """One fitted curve: control keys (frames, values) of the spline."""

    key_frames: np.ndarray
    key_values: np.ndarray


@dataclass
class RegionFit:
    curves: list
    max_error: float            # mm, the largest marker displacement over the region's frames
    rounds: int
    tolerance: float = 0.0      # mm asked for; max_error above it: float32 cannot hold the values finely enough

    @property
    def within_tolerance(self) -> bool:
        return self.max_error <= self.tolerance * (1 + 1e-9)     # the rounds compare in float64 too

    @property
    def n_keys(self) -> int:
        return sum(curve.key_frames.size for curve in self.curves)


def _least_squares_values(frames, data, key_index, parameterisation, weights=None):
    """Key values at ``frames[key_index]`` minimising sum_f w_f (spline(f) - data_f)^2 (banded normal equations)."""
    x = frames[key_index]
    n = x.size
    if n == 1:
        w = np.ones(frames.size) if weights is None else weights
        return np.array([np.sum(w * data) / np.sum(w)])
    cols, coef = frame_coefficients(x, frames, parameterisation)
    coef_w = coef if weights is None else coef * weights[:, None]
    band = np.zeros((4, n))
    for d in range(4):
        for p in range(4 - d):
            band[d] += np.bincount(cols[:, p], coef_w[:, p] * coef[:, p + d], minlength=n)
    rhs = np.zeros(n)
    for p in range(4):
        rhs += np.bincount(cols[:, p], coef_w[:, p] * data, minlength=n)
    # Rows of frames on keys are unit vectors (the spline passes through its keys), so the system is positive
    # definite; clipped phantom columns carry zero coefficients.
    return solveh_banded(band, rhs, lower=True)


def _region_values(frames, key_masks, key_values_list, parameterisation):
    out = np.empty((frames.size, len(key_masks)))
    for c, (mask, values) in enumerate(zip(key_masks, key_values_list, strict=True)):
        out[:, c] = evaluate(frames[mask], values, frames, parameterisation)
    return out


def _check_region_input(frames, values, metric, tolerance):
    frames = np.asarray(frames, dtype=np.float64).ravel()
    values = np.asarray(values, dtype=np.float64)
    metric = np.asarray(metric, dtype=np.float64)
    if values.ndim == 1:
        values = values[:, None]
    if values.ndim != 2 or values.shape[0] != frames.size:
        raise ValueError(f"values must be (F, C) with F = {frames.size} frames, got shape {values.shape}")
    if frames.size == 0:
        raise ValueError("no frames to fit")
    if np.any(np.diff(frames) <= 0) or not np.isfinite(frames).all():
        raise ValueError("frames must be finite and strictly increasing")
    if not np.isfinite(values).all():
        raise ValueError("values must be finite (fit the frames between gaps separately)")
    if metric.ndim != 3 or metric.shape[0] != values.shape[1] or metric.shape[2] != 3:
        raise ValueError(f"metric must be (C, M, 3) with C = {values.shape[1]} curves, got shape {metric.shape}")
    tolerance = float(tolerance)
    if not tolerance > 0 or not np.isfinite(tolerance):
        raise ValueError(f"tolerance must be a positive number of mm, got {tolerance}")
    return frames, values, metric, tolerance


def fit_region(frames, values, metric, tolerance: float, *, parameterisation: str = DEFAULT_PARAMETERISATION,
               refine: bool = True, overshoot: float = LEAST_SQUARES_OVERSHOOT, joint_keys: bool = False,
               prune: int = 1, key_step: float | None = KEY_STEP, float32: bool = True) -> RegionFit:
    """Control keys for a region's C curves ``values`` (F, C) sampled at ``frames``, such that the fitted curves
    displace no marker by more than ``tolerance`` mm on any frame (``metric`` from :func:`marker_metric`).

    1. **Greedy insertion** in rounds, keys interpolating the samples: find the frames over the tolerance (the
       error is the region's, its C curves together), and in every segment holding such frames insert one key,
       on the curve most responsible for the error there (its own |error| times its reach in mm), at the frame
       where that curve errs most (``joint_keys``: on all C curves at once; measured worse). Inserting a key
       changes the spline only from two keys before it to two after, so a round re-evaluates just those
       frames. Long takes place keys on coarse frame grids first (``COARSE_STEPS``), which is much faster.
    2. **Pruning** (``prune`` sweeps): every fifth key of a curve at once (their removals touch disjoint
       windows) is removed where the region stays within the tolerance without it.
    3. **Least squares** (``refine``): stages 1-2 run to ``overshoot`` x the tolerance; then one banded
       least-squares solve per curve refits the key values (the spline no longer has to pass through the
       samples, which lowers the largest error by about a quarter), and local repairs bring every frame back
       within the tolerance: a frame over it gets a key (as in stage 1), or, if its curve keys it already, that
       key goes back onto its sample.

    On the AnimFace takes at 0.5 mm this gives 24.9x fewer keys than one per frame in mm alone, against 12.4x
    for the naive greedy (:func:`fit_naive_greedy`); without least squares 22.3x; with the naturalness bound of
    :func:`region_fit_metric` (what Fit Curves uses) 19.0x against 9.9x (bench/bench_curves.py).

    ``key_step`` (3 frames): keys go on frames ``frames[0] + n * key_step`` where the samples allow, so every
    segment spans a multiple of 3 frames and its handles (a third of the span in) fall on whole frames, which
    Blender's float32 stores exactly: its Bézier evaluation then matches the spline to float32 rounding of the
    values (about 1e-7) instead of the rounding of the handles' frames (about 1e-4 frames at frame 2000). A
    segment that cannot be split on that grid any more takes a key off it. When the last sample is off the grid,
    the last key goes on the next grid frame (up to ``key_step`` past the end, holding the last value there).
    None: any sample frame.

    ``float32``: the tolerance is checked on key values rounded as Blender stores them. The result's
    ``max_error`` is the largest marker displacement (mm) of the returned keys over all frames.
    """
    frames, values, metric, tolerance = _check_region_input(frames, values, metric, tolerance)
    frames, values = _pad_to_grid(frames, values, key_step)
    n_curves = values.shape[1]
    greedy_tolerance = tolerance * (overshoot if refine else 1.0)
    keyed, rounds = np.zeros((n_curves, frames.size), dtype=bool), 0
    keyed[:, [0, -1]] = True
    # Coarse to fine: place most keys on every COARSE-th frame first (cheap rounds), then finish on all frames.
    for step in COARSE_STEPS:
        coarse = np.unique(np.r_[np.arange(0, frames.size, step), frames.size - 1])
        if coarse.size < 4 * MIN_FRAMES_PER_STEP:
            continue
        coarse_keyed, _, more, _, _ = _greedy_interpolating(frames[coarse], values[coarse], metric,
                                                         greedy_tolerance, keyed[:, coarse], parameterisation,
                                                         joint_keys, float32, key_step)
        keyed[:, coarse] |= coarse_keyed
        rounds += more
    keyed, error, more, _, _ = _greedy_interpolating(frames, values, metric, greedy_tolerance, keyed,
                                                  parameterisation, joint_keys, float32, key_step)
    rounds += more
    if prune and not joint_keys:
        keyed, error = _prune(frames, values, metric, greedy_tolerance, keyed, parameterisation, float32, prune)
    key_values = [_stored(values[keyed[c], c], float32) for c in range(n_curves)]
    if refine:
        # One least-squares solve per curve for the keys the greedy placed, then local repairs only.
        refined = values.copy()
        for c in range(n_curves):
            index = np.flatnonzero(keyed[c])
            refined[index, c] = _least_squares_values(frames, values[:, c], index, parameterisation)
        keyed, error, more, refined, _ = _greedy_interpolating(frames, values, metric, tolerance, keyed,
                                                            parameterisation, joint_keys, float32, key_step,
                                                            key_values=refined)
        key_values = [refined[keyed[c], c] for c in range(n_curves)]
        rounds += more
    curves = [ControlCurve(frames[keyed[c]].copy(), key_values[c]) for c in range(n_curves)]
    # The rounds compare with the tolerance only (see _capped_error): measure the result exactly.
    error = marker_error(_region_values(frames, keyed, key_values, parameterisation) - values, metric)
    return RegionFit(curves, float(error.max(initial=0.0)), rounds, tolerance)


def _pad_to_grid(frames, values, key_step):
    """Frames (and values) extended, holding the last value, to the next grid frame when the last sample is off
    the key grid: the last segment then spans whole grid steps too (its key sits at most ``key_step`` frames
    past the last sample, where no sample is read)."""
    if key_step is None or frames.size < 2:
        return frames, values
    steps = (frames[-1] - frames[0]) / key_step
    if abs(steps - round(steps)) < 1e-6:
        return frames, values
    end = frames[0] + np.ceil(steps) * key_step
    return np.r_[frames, end], np.vstack([values, values[-1:]])


def _stored(key_values, float32: bool) -> np.ndarray:
    """Key values as Blender stores them (float32) when asked."""
    return key_values.astype(np.float32).astype(np.float64) if float32 else np.asarray(key_values, np.float64)


def _responsible_keys(delta, error, keyed, metric, tolerance, joint_keys, grid=None, off_grid=True) -> list:
    """Per curve, the frame indices to key this round: in each of its segments holding frames over
    ``tolerance`` on which it is the curve most responsible (largest |error| × its reach in mm), the frame where
    that share is largest. Empty list when no frame is over."""
    n_curves = delta.shape[1]
    bad_frames = np.flatnonzero(error > tolerance)
    if bad_frames.size == 0:
        return []
    reach = np.linalg.norm(metric, axis=2).max(axis=1)                   # (C,) mm per unit value, worst marker
    share = np.abs(delta[bad_frames]) * reach
    responsible = np.ones_like(share, dtype=bool) if joint_keys else share == share.max(axis=1, keepdims=True)
    picks = []
    for c in range(n_curves):
        candidates = responsible[:, c] & ~keyed[c, bad_frames]
        at, score = bad_frames[candidates], share[candidates, c]
        if at.size == 0:
            picks.append(at)
            continue
        segment = np.cumsum(keyed[c])[at]                   # non-decreasing, since ``at`` is sorted
        starts = np.flatnonzero(np.r_[True, segment[1:] != segment[:-1]])
        group = np.repeat(np.arange(starts.size), np.diff(np.r_[starts, at.size]))
        best = score == np.maximum.reduceat(score, starts)[group]
        _, first = np.unique(group[best], return_index=True)
        picks.append(_snap_to_grid(at[best][first], keyed[c], grid, off_grid))
    return picks


def _key_grid(frames, key_step, origin=None):
    """(previous, next) grid frame index of every frame index, for keys on ``origin + n * key_step`` (default
    ``frames[0]``); None for no grid. -1 / len(frames) where there is none on that side."""
    if key_step is None:
        return None
    steps = (frames - (frames[0] if origin is None else origin)) / key_step
    on_grid = np.abs(steps - np.round(steps)) < 1e-6
    index = np.arange(frames.size)
    previous = np.maximum.accumulate(np.where(on_grid, index, -1))
    following = np.minimum.accumulate(np.where(on_grid, index, frames.size)[::-1])[::-1]
    return previous, following


def _snap_to_grid(picks, keyed_curve, grid, off_grid=True):
    """Each picked frame index moved to the nearer grid frame not yet keyed. Where both grid frames around it
    are keyed (a segment of one grid step), the nearest free grid frames in the neighbouring segments are keyed
    instead (they change the tangents at its ends); only where those are keyed too does the pick stay off the
    grid (or, without ``off_grid``, is dropped)."""
    if grid is None or picks.size == 0:
        return picks
    previous, following = grid
    n = keyed_curve.size

    def free(index):
        inside = (index >= 0) & (index < n)
        return inside & ~keyed_curve[np.clip(index, 0, n - 1)]

    low, high = previous[picks], following[picks]
    take_low = free(low) & (~free(high) | (picks - low <= high - picks))
    snapped = np.where(take_low, low, np.where(free(high), high, -1))
    stuck = snapped < 0
    if stuck.any():
        outer_low = np.where(low[stuck] > 0, previous[np.maximum(low[stuck] - 1, 0)], -1)
        outer_high = np.where(high[stuck] < n - 1, following[np.minimum(high[stuck] + 1, n - 1)], n)
        found = [outer_low[free(outer_low)], outer_high[free(outer_high)]]
        off = picks[stuck][~free(outer_low) & ~free(outer_high)] if off_grid else picks[:0]
        snapped = np.concatenate([snapped[~stuck], *found, off])
    return np.unique(snapped)


def _greedy_interpolating(frames, values, metric, tolerance, keyed, parameterisation, joint_keys, float32,
                          key_step=None, key_values=None, grid_origin=None):
    """Insert interpolating keys until no frame's region error exceeds ``tolerance``; returns
    (keyed, per-frame error, rounds, key values (F, C) per frame: the value a key on that frame has, the curves'
    values (F, C) on ``frames``).

    ``key_values`` (F, C): values of the keys already placed (e.g. least-squares ones); default the samples. A
    frame over the tolerance that its responsible curve already keys at a value off the sample gets the sample's
    value back (a local repair, like an insertion). Only the frames a change can affect are re-evaluated.
    """
    keyed = keyed.copy()
    grid = _key_grid(frames, key_step, grid_origin)
    n_frames, n_curves = values.shape
    key_values = values.copy() if key_values is None else np.array(key_values, dtype=np.float64)
    if float32:
        key_values = _stored(key_values, True)

    def evaluate_curve(c, at=None):
        index = np.flatnonzero(keyed[c])
        return _evaluate(frames[index], key_values[index, c], frames if at is None else frames[at],
                         parameterisation)

    approx = np.column_stack([evaluate_curve(c) for c in range(n_curves)])
    error = _capped_error(approx - values, metric, tolerance)
    rounds, off_grid = 0, grid is None
    # Every round keys a frame, puts a key back on its sample (once per key) or ends: a safety net only.
    max_rounds = 3 * n_frames * n_curves + 3
    while True:
        rounds += 1
        if rounds > max_rounds:
            keyed[:] = True                # every sample keyed: the curves are the samples, as float32 keeps them
            key_values = _stored(values, float32)
            approx = np.column_stack([evaluate_curve(c) for c in range(n_curves)])
            return keyed, _capped_error(approx - values, metric, tolerance), rounds, key_values, approx
        delta = approx - values
        picks = _responsible_keys(delta, error, keyed, metric, tolerance, joint_keys, grid, off_grid)
        if not picks:
            return keyed, error, rounds, key_values, approx
        # Keyed frames over the tolerance whose key is off its sample: put the key back on the sample.
        bad = np.flatnonzero(error > tolerance)
        dirty_any = np.zeros(n_frames + 1, dtype=np.int64)
        changed = False
        for c, new in enumerate(picks):
            off_sample = bad[keyed[c, bad] & (key_values[bad, c] != _stored(values[bad, c], float32))]
            moved = np.union1d(new, off_sample)
            if moved.size == 0:
                continue
            changed = True
            keyed[c, new] = True
            key_values[off_sample, c] = _stored(values[off_sample, c], float32)
            key_index = np.flatnonzero(keyed[c])
            place = np.searchsorted(key_index, moved)
            start = key_index[np.maximum(place - 2, 0)]
            end = key_index[np.minimum(place + 2, key_index.size - 1)]
            dirty = np.bincount(start, minlength=n_frames + 1) - np.bincount(end + 1, minlength=n_frames + 1)
            dirty_any += dirty
            at = np.flatnonzero(np.cumsum(dirty[:-1]) > 0)
            approx[at, c] = evaluate_curve(c, at)
        if not changed and not off_grid:
            off_grid = True                # the grid is exhausted where frames are still over: leave it there
            continue
        if not changed:
            # Interpolating keys on every frame over the tolerance (only float32 rounding can leave an error
            # there): key their neighbours on every curve too. Where they are keyed on their samples already,
            # nothing can bring the error down (float32 cannot hold the values finely enough): stop there, the
            # result's max_error above the tolerance reports it.
            around = np.clip(np.concatenate([bad - 1, bad, bad + 1]), 0, n_frames - 1)
            if keyed[:, around].all() and np.array_equal(key_values[around], _stored(values[around], float32)):
                return keyed, error, rounds, key_values, approx
            for c in range(n_curves):
                keyed[c, around] = True
                key_values[around, c] = _stored(values[around, c], float32)
                approx[:, c] = evaluate_curve(c)
            error = _capped_error(approx - values, metric, tolerance)
            continue
        at = np.flatnonzero(np.cumsum(dirty_any[:-1]) > 0)
        error[at] = _capped_error(approx[at] - values[at], metric, tolerance)


def _prune(frames, values, metric, tolerance, keyed, parameterisation, float32, sweeps):
    """Remove interpolating keys the region can do without: per curve, every fifth interior key at once (their
    removals change disjoint frame windows, from two keys before to two keys after, so each is checked on its
    own window), kept out where the region error stays within ``tolerance``. Returns (keyed, error)."""
    keyed = keyed.copy()
    n_frames, n_curves = values.shape
    approx = np.column_stack([evaluate(frames[keyed[c]], _stored(values[keyed[c], c], float32), frames,
                                       parameterisation) for c in range(n_curves)])
    error = _capped_error(approx - values, metric, tolerance)
    for _ in range(sweeps):
        removed_any = False
        for c in range(n_curves):
            for offset in range(5):
                key_index = np.flatnonzero(keyed[c])
                candidates = np.arange(1 + offset, key_index.size - 1, 5)
                if candidates.size == 0:
                    continue
                kept = np.ones(key_index.size, dtype=bool)
                kept[candidates] = False
                trial_keys = key_index[kept]
                start = key_index[np.maximum(candidates - 2, 0)]
                end = key_index[np.minimum(candidates + 2, key_index.size - 1)]
                length = end - start + 1
                window = np.repeat(np.arange(candidates.size), length)        # which candidate each frame tests
                at = start[window] + np.arange(window.size) - np.repeat(np.cumsum(length) - length, length)
                trial_values = _evaluate(frames[trial_keys], _stored(values[trial_keys, c], float32), frames[at],
                                         parameterisation)
                delta = approx[at] - values[at]
                delta[:, c] = trial_values - values[at, c]
                trial_error = _capped_error(delta, metric, tolerance)
                worst = np.maximum.reduceat(trial_error, np.cumsum(length) - length)
                accept = worst <= tolerance
                if not accept.any():
                    continue
                removed_any = True
                keyed[c, key_index[candidates[accept]]] = False
                take = accept[window]
                approx[at[take], c] = trial_values[take]
                error[at[take]] = trial_error[take]
        if not removed_any:
            break
    return keyed, error


def fit_naive_greedy(frames, values, metric, tolerance: float, *,
                     parameterisation: str = DEFAULT_PARAMETERISATION) -> RegionFit:
    """The baseline: each curve on its own, keys interpolating the samples, inserted one at a time at the frame
    of largest error until that curve alone displaces no marker by more than ``tolerance / C`` (so, by the
    triangle inequality, the C curves together stay within ``tolerance``)."""
    frames, values, metric, tolerance = _check_region_input(frames, values, metric, tolerance)
    n_curves = values.shape[1]
    reach = np.linalg.norm(metric, axis=2).max(axis=1)          # (C,) worst-marker mm per unit value
    curves = []
    for c in range(n_curves):
        budget = tolerance / n_curves / max(reach[c], 1e-300)
        index = _greedy_curve(frames, values[:, c], budget, parameterisation)
        curves.append(ControlCurve(frames[index], values[index, c].copy()))
    approx = np.column_stack([evaluate(cv.key_frames, cv.key_values, frames, parameterisation) for cv in curves])
    return RegionFit(curves, float(marker_error(approx - values, metric).max(initial=0.0)), 0, tolerance)


def _greedy_curve(frames, data, budget, parameterisation) -> np.ndarray:
    """Indices of interpolating keys, one inserted at a time at the worst frame (a heap of segments)."""
    keys = [0, frames.size - 1] if frames.size > 1 else [0]
    current = {}                                            # segment (start, end) -> its latest (error, frame)
    heap = []

    def push(i):
        """Queue the segment from keys[i] to keys[i+1] with its worst interior frame (tangents: keys i-1..i+2)."""
        a, b = keys[i], keys[i + 1]
        if b - a < 2:
            current.pop((a, b), None)
            return
        lo, hi = max(i - 1, 0), min(i + 2, len(keys) - 1)
        idx = keys[lo:hi + 1]
        inner = np.arange(a + 1, b)
        err = np.abs(evaluate(frames[idx], data[idx], frames[inner], parameterisation) - data[inner])
        k = int(np.argmax(err))
        current[(a, b)] = (float(err[k]), int(inner[k]))
        heapq.heappush(heap, (-float(err[k]), a, b, int(inner[k])))

    if len(keys) > 1:
        push(0)
    while heap:
        neg_err, a, b, at = heapq.heappop(heap)
        if current.get((a, b)) != (-neg_err, at):
            continue                                        # stale: that segment was split or re-evaluated
        if -neg_err <= budget:
            break
        i = bisect.bisect_left(keys, a)
        keys.insert(i + 1, at)
        del current[(a, b)]
        # The new key (position i+1) changes the tangents of keys i..i+2: segments i-1..i+2 change.
        for s in range(max(i - 1, 0), min(i + 3, len(keys) - 1)):
            push(s)
    return np.asarray(keys)


# ----------------------------------------------------------------------------------------------------------
# Rewriting fitted curves

# Kept keys on each side of a rewritten span that the local refit starts with (doubled while it reaches them).
REFIT_MARGIN = 4


def refit_span(frames, target, curves, start: float, end: float, metric, tolerance: float, *,
               parameterisation: str = DEFAULT_PARAMETERISATION, key_step: float | None = KEY_STEP,
               float32: bool = True, margin: int = REFIT_MARGIN) -> RegionFit:
    """Control keys for a fitted region whose values changed between frames ``start`` and ``end`` (e.g. written by
    propagation), in O(span): keys outside that span stay exactly as they are, keys inside it are dropped, and new
    keys are inserted (greedy, as :func:`fit_region`) until the region's curves are within ``tolerance`` mm of
    ``target`` (F, C) on every frame of ``frames`` the rewrite changes. Only ``target`` inside the span is read:
    outside it the target is the curves themselves (propagation did not change them there). Keys the animator
    moved off the sample frames are kept (as extra check frames). ``curves``: the region's current
    :class:`ControlCurve` list; the new curves are Catmull-Rom everywhere, so C1 at the joins.

    **Why a window suffices.** A Catmull-Rom segment depends on its two keys and their neighbours. Keys inserted
    in the span change the tangents of the kept keys next to it, so the curve changes from the second kept key
    before the span to the second after, and nowhere else. The refit therefore runs on a window of ``margin``
    kept keys either side (per curve; the region's window is their union). In the window, a curve's outermost
    kept key is an end key (its tangent the secant, not the true one), which changes only its outermost segment;
    there the target is the window spline's own initial values, and since a Hermite segment is linear in its end
    tangents, the error there equals the true error as long as no key is inserted in that segment. If one is,
    the margin doubles and the refit runs again (at worst on the whole take): the result is the same keys the
    whole-take refit would insert.
    """
    frames = np.asarray(frames, dtype=np.float64).ravel()
    target = np.asarray(target, dtype=np.float64)
    if target.ndim == 1:
        target = target[:, None]
    if target.ndim != 2 or target.shape[0] != frames.size:
        raise ValueError(f"values must be (F, C) with F = {frames.size} frames, got shape {target.shape}")
    if len(curves) != target.shape[1]:
        raise ValueError(f"{len(curves)} curves for a region of {target.shape[1]}")
    if frames.size == 0:
        raise ValueError("no frames to fit")
    side = max(int(margin), 2)
    while True:
        fit, complete = _refit_window(frames, target, curves, float(start), float(end), metric, tolerance,
                                      parameterisation, key_step, float32, side)
        if complete:
            return fit
        side *= 2


def _refit_window(frames, target, curves, start, end, metric, tolerance, parameterisation, key_step, float32,
                  side) -> tuple[RegionFit, bool]:
    """One try of :func:`refit_span` with ``side`` kept keys either side; returns (fit, whether it is valid: no
    key landed in a curve's outermost window segment, or the window reached the take's ends)."""
    n_curves = len(curves)
    low, high = frames[0], frames[-1]
    left_guard, right_guard = np.full(n_curves, -np.inf), np.full(n_curves, np.inf)
    for c, curve in enumerate(curves):
        x = np.asarray(curve.key_frames, np.float64)
        left, right = x[x < start], x[x > end]
        low = min(low, x[0]) if x.size else low
        high = max(high, x[-1]) if x.size else high
        if left.size > side:
            left_guard[c] = left[-side + 1]           # the outermost segment ends here: no key may go before it
        if right.size > side:
            right_guard[c] = right[side - 2]
    # The region's window: from the outermost kept key of the curve reaching furthest, else the take's ends.
    window_low = low if np.isneginf(left_guard).any() else min(
        float(np.asarray(c.key_frames)[np.asarray(c.key_frames) < start][-side]) for c in curves)
    window_high = high if np.isposinf(right_guard).any() else max(
        float(np.asarray(c.key_frames)[np.asarray(c.key_frames) > end][side - 1]) for c in curves)
    open_low, open_high = window_low <= low, window_high >= high
    first = int(np.searchsorted(frames, window_low, side="left"))
    last = int(np.searchsorted(frames, window_high, side="right"))
    sample_frames, sample_target = frames[first:last], target[first:last]
    kept = [(np.asarray(c.key_frames) < start) | (np.asarray(c.key_frames) > end) for c in curves]
    in_window = [(np.asarray(c.key_frames) >= window_low) & (np.asarray(c.key_frames) <= window_high)
                 for c in curves]
    extra = np.setdiff1d(np.concatenate([np.asarray(c.key_frames)[k & w]
                                         for c, k, w in zip(curves, kept, in_window, strict=True)]), sample_frames)
    grid = np.union1d(sample_frames, extra)
    if grid.size == 0:
        grid = np.array([float(start)])
    keyed = np.zeros((n_curves, grid.size), dtype=bool)
    key_values = np.zeros((grid.size, n_curves))
    values = np.empty((grid.size, n_curves))
    outside = (grid < start) | (grid > end)
    for c, (curve, k, w) in enumerate(zip(curves, kept, in_window, strict=True)):
        x, y = np.asarray(curve.key_frames, np.float64), np.asarray(curve.key_values, np.float64)
        mine = k & w
        index = np.searchsorted(grid, x[mine])
        keyed[c, index] = True
        key_values[index, c] = y[mine]
        # Outside the span the target is the window's own spline (see refit_span), inside it the values asked
        # (between samples, e.g. on a key the animator moved off them, interpolated).
        column = np.interp(grid, sample_frames, sample_target[:, c]) if sample_frames.size else np.zeros(grid.size)
        if w.any():
            # ... the curve as it is: the window's keys, those in the span too.
            column[outside] = _evaluate(x[w], y[w], grid[outside], parameterisation)
        values[:, c] = column
        # The span starts from its old key frames, keyed on the new values (a propagated change is smooth, so
        # few keys need adding; the greedy inserts them).
        span_keys = x[~k & w]
        index = np.searchsorted(grid, span_keys)
        index = index[(index < grid.size) & (grid[np.minimum(index, grid.size - 1)] == span_keys)]
        keyed[c, index] = True
        key_values[index, c] = values[index, c]
    if open_low:
        keyed[:, 0] = True
    if open_high:
        keyed[:, -1] = True
    checked_values = values.copy()
    _check_region_input(grid, values, metric, tolerance)
    keyed_before = keyed.copy()
    keyed, _, rounds, key_values, approx = _greedy_interpolating(
        grid, values, metric, float(tolerance), keyed, parameterisation, False, float32, key_step,
        key_values=np.where(keyed.T, key_values, values), grid_origin=frames[0])
    added = keyed & ~keyed_before
    valid = True
    for c in range(n_curves):
        new = grid[added[c]]
        if (not open_low and np.any(new < left_guard[c])) or (not open_high and np.any(new > right_guard[c])):
            valid = False
    fitted = []
    for c, curve in enumerate(curves):
        x, y = np.asarray(curve.key_frames, np.float64), np.asarray(curve.key_values, np.float64)
        before, after = x < window_low, x > window_high
        fitted.append(ControlCurve(np.concatenate([x[before], grid[keyed[c]], x[after]]),
                                   np.concatenate([y[before], key_values[keyed[c], c], y[after]])))
    # The greedy returns its curves on the grid (the refit's): no second evaluation.
    error = marker_error(approx - checked_values, metric)
    return RegionFit(fitted, float(error.max(initial=0.0)), rounds, float(tolerance)), valid or (open_low and
                                                                                                 open_high)


def baseline_after_rewrite(baseline, before, after) -> np.ndarray:
    """The comparison baseline (what propagation diffs the curves against) after we rewrote curves from ``before``
    to ``after`` ourselves (fit, bake): ``after`` exactly where the curves equalled the baseline, so the rewrite
    is no edit; where the animator had an edit not yet propagated, the baseline moves by the same change, so the
    edit stays pending instead of being swallowed."""
    baseline, before, after = (np.asarray(a, dtype=np.float64) for a in (baseline, before, after))
    return np.where(before == baseline, after, baseline + (after - before))
