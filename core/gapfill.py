"""Fill marker gaps (NaN runs) from the rest of the face. No bpy.

``fill_gaps(positions, labels)`` fills every run of frames where a marker is missing and says what it did
(:class:`GapFillResult`). Three methods:

``"conditional"`` (default) — each frame's missing coordinates are the Gaussian conditional expectation given the
    visible ones, ``x_P = μ_P + Σ_PV Σ_VV⁻¹ (x_V − μ_V)``. Σ is learned from frame-to-frame *changes* at several
    lags (1, 4, 16, 64 frames at 60 Hz), each normalised, then averaged and ridged: how markers move together,
    not which poses the take happened to hold. μ is the take's own per-marker mean. The prediction's error is
    known on the frames around the gap (up to 30 either side, and wherever a hidden marker is seen inside a
    group of overlapping gaps); a Gaussian process (Matérn 3/2 in time) carries that error across the gap, so
    the fill meets the true trajectory at both edges.
``"pattern"`` — the reference fill of mocap tools: copy the motion of the best-correlated marker visible
    throughout the gap, with the offset between the two interpolated linearly from one edge to the other.
``"spline"`` — the reference fill: a cubic spline through the marker's samples on either side of the gap (a
    straight line when one side has a single sample; the last sample held at the take's edges).

Gaps overlapping in time are filled together: while a marker is missing anywhere in the group, it is hidden
from the conditional for the whole group, so the prediction does not jump inside it.

Head motion: every method works in a head frame, the rigid (Kabsch) fit of the visible reference markers of
each frame (:func:`core.stabilize.remove_rigid_motion`, as the stabiliser does), and the fills are moved back
with that frame's motion. Reference markers default to the stabiliser's (:func:`core.regions.guess_reference_markers`)
plus the forehead markers (:func:`default_reference`); with fewer than 3 (or ``reference=()``) the methods work in
world coordinates.

Gaps touching the first or last frame are extrapolated from their one edge and flagged (``Gap.edge``). A
marker missing on every frame cannot be filled from anything and is refused (``ValueError`` naming it). Frames
with no head frame (fewer than 3 reference markers visible) or too few visible markers to condition on are left
unfilled, and the result says where and why (``GapFillResult.unfilled``).

Training (where Σ and the pattern fill's correlations come from): the take itself by default (each pair of
coordinates from the frames where both are seen: for a take without gaps elsewhere, its complete frames; a take
longer than 12,000 frames at 60 Hz learns from evenly spaced 10 s blocks adding up to that, so the cost stays
flat), or other takes of the same markers, or a fitted :class:`~core.model.OrthoBlendshapeModel` (its
weight-change covariance (over 0.1 s, noise removed) mapped back to markers; markers outside its regions are then filled
from the gap's edges alone), or a :class:`FillStatistics` made once with :func:`fill_statistics` and reused.

Cost: the ridged covariance is inverted once; each group of overlapping gaps then solves a system the size of
the coordinates it hides (conditioning through the precision matrix) and one Gaussian-process system per
hidden marker (about 60 frames of carried error), all with Cholesky factorisations.

Frame counts (lags, context, the Gaussian process's length scale) are given at 60 Hz and scale with ``rate``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from . import regions as _regions
from . import stabilize as _stabilize
from .labels import label_list as _label_list
from .labels import unique_labels

METHODS = ("conditional", "pattern", "spline")
DEFAULT_METHOD = "conditional"
#: Seconds: the spline is for gaps up to this long. The benchmark (README, 60 Hz) has it ahead of pattern at
#: 10 frames (0.17 s) and behind it from 30 frames (0.5 s), and 2-4x the default's error from 2 s.
SPLINE_GAP_LIMIT_S = 0.25
# The settings below were chosen on a validation split of the AnimFace takes (train on the first 50%, gaps in
# 50-70%), never on the test protocol (gaps in the last 30%). There: ridge 0.1-1.0 within 3% of each other, 0.02
# 10-15% worse; Matérn 3/2 a little ahead of 5/2 (and, in an earlier configuration, far ahead of a squared
# exponential); length scale 12 frames (6: similar, 24: worse near the edges); a linear instead of a constant mean
# and other lag sets within 1-5%.

#: Lags (frames at 60 Hz) of the change statistics: lag 1 alone is mostly marker jitter; longer lags see motion.
LAGS = (1, 4, 16, 64)
#: Ridge added to the normalised change covariance (mean variance 1): keeps the solve well posed and shrinks
#: toward the take's mean where the data says little.
RIDGE = 0.3
#: Frames (at 60 Hz) either side of a gap where the prediction's error is measured.
CONTEXT_FRAMES = 30
#: Length scale (frames at 60 Hz) of the Gaussian process that carries the prediction error across a gap.
LENGTH_SCALE_FRAMES = 12.0
#: Noise of that process relative to its variance: small, so the fill meets the samples at the gap's edges.
GP_NOISE = 1e-3
#: Frames (evenly spaced) whose head-frame mean is the take's mean pose when training comes from elsewhere.
MEAN_POSE_FRAMES = 256
#: Frames (at 60 Hz) a take learns from itself at most, in evenly spaced blocks of OWN_TRAINING_BLOCK frames.
OWN_TRAINING_FRAMES = 12_000
OWN_TRAINING_BLOCK = 600
#: Rate (Hz) the frame counts above are given at.
BASE_RATE = 60.0


@dataclass(frozen=True)
class Gap:
    """One run of frames ``start`` .. ``stop - 1`` where a marker is missing."""

    label: str
    marker: int
    start: int
    stop: int
    edge: str        # "" between two seen stretches; "start" / "end": at the take's edge, extrapolated
    filled: int      # how many of its frames were filled

    @property
    def length(self) -> int:
        return self.stop - self.start


@dataclass(frozen=True)
class Unfilled:
    """Frames ``start`` .. ``stop - 1`` of marker ``label`` left missing, and why."""

    label: str
    marker: int
    start: int
    stop: int
    reason: str


@dataclass
class GapFillResult:
    positions: np.ndarray      # (F, M, 3) the input with the filled samples written in (NaN where still missing)
    filled: np.ndarray         # (F, M) bool: samples this fill wrote
    labels: list[str]
    method: str
    gaps: list[Gap]            # every missing run of the input, in marker then frame order
    unfilled: list[Unfilled]   # what stayed missing, and why
    head_frame: list[str]      # reference markers of the head frame ([] when working in world coordinates)

    @property
    def n_filled(self) -> int:
        return int(self.filled.sum())

    @property
    def filled_counts(self) -> dict[str, int]:
        """Filled frames per marker, for every marker that had a gap."""
        counts = self.filled.sum(axis=0)
        return {self.labels[m]: int(counts[m]) for m in sorted({g.marker for g in self.gaps})}

    @property
    def longest_gap(self) -> dict[str, int]:
        """Longest missing run (frames) per marker that had a gap."""
        out: dict[str, int] = {}
        for gap in self.gaps:
            out[gap.label] = max(out.get(gap.label, 0), gap.length)
        return out

    def long_spline_gaps(self, rate: float) -> list[Gap]:
        """The gaps a spline fill filled that are longer than :data:`SPLINE_GAP_LIMIT_S` at ``rate`` Hz
        (where another method is more accurate); [] for the other methods."""
        if self.method != "spline":
            return []
        return [gap for gap in self.gaps if gap.filled and gap.length > SPLINE_GAP_LIMIT_S * rate]

    @property
    def extrapolated(self) -> list[Gap]:
        """Gaps at the take's first or last frame, filled from one edge only."""
        return [gap for gap in self.gaps if gap.edge and gap.filled]

    @property
    def unfilled_mask(self) -> np.ndarray:
        mask = np.zeros(self.filled.shape, bool)
        for span in self.unfilled:
            mask[span.start:span.stop, span.marker] = True
        return mask

    def summary(self) -> list[str]:
        """One line per marker with a gap: frames filled, longest gap, edges, what stayed missing."""
        lines = []
        longest = self.longest_gap
        for label, count in self.filled_counts.items():
            line = f"{label}: {count} frames filled, longest gap {longest[label]}"
            edges = [gap.edge for gap in self.extrapolated if gap.label == label]
            if edges:
                line += f", extrapolated at the {' and '.join(edges)}"
            left = sum(span.stop - span.start for span in self.unfilled if span.label == label)
            if left:
                line += f", {left} left missing"
            lines.append(line)
        return lines


@dataclass(frozen=True)
class FillStatistics:
    """What the conditional and pattern fills learn from training frames: the normalised change covariance."""

    labels: tuple[str, ...]
    covariance: np.ndarray     # (3M, 3M) marker-major xyz; mean variance 1 over the covered coordinates
    covered: np.ndarray        # (M,) bool: markers the statistics know (others fill from the gap's edges)
    n_changes: int             # frame-to-frame changes (over all lags) they were learned from
    source: str
    _precisions: dict = field(default_factory=dict, compare=False, repr=False)

    def precision(self, ridge: float) -> np.ndarray:
        """Inverse of the ridged covariance (computed once per ridge: statistics reused across fills pay once)."""
        if ridge not in self._precisions:
            ridged = self.covariance + ridge * np.eye(self.covariance.shape[0])
            self._precisions[ridge] = _cho_solve(ridged, np.eye(self.covariance.shape[0]))
        return self._precisions[ridge]

    def correlation(self) -> np.ndarray:
        """(M, M) correlation of the markers' changes, averaged over x, y, z (the pattern fill's donor choice)."""
        n = len(self.labels)
        diagonal = np.einsum("mama->ma", self.covariance.reshape(n, 3, n, 3))          # (M, 3)
        cross = np.einsum("maka->mka", self.covariance.reshape(n, 3, n, 3))            # (M, M, 3)
        scale = np.sqrt(np.maximum(diagonal[:, None] * diagonal[None], 1e-300))
        return (cross / scale).mean(axis=2)


# ------------------------------------------------------------------------------------------------ statistics

def _scaled(frames_at_60: float, rate: float) -> float:
    return frames_at_60 * rate / BASE_RATE


def _lags_for(rate: float, lags: Sequence[int]) -> list[int]:
    return sorted({max(1, int(round(_scaled(lag, rate)))) for lag in lags})


def fill_statistics(training, labels: Sequence[str], *, reference=None, lags: Sequence[int] = LAGS,
                    rate: float = BASE_RATE) -> FillStatistics:
    """Change statistics for :func:`fill_gaps` from ``training``, for markers ``labels``.

    ``training``: an (F, M, 3) array in ``labels`` order, a :class:`~core.mocap.Take` (markers matched by
    label; ones it lacks are not covered), a sequence of those (statistics pooled, never across two takes), or
    a fitted :class:`~core.model.OrthoBlendshapeModel`. Arrays and takes are put in their own head frame first
    (``reference`` as for :func:`fill_gaps`); changes do not depend on where the head is, only on how it turns.
    """
    labels = unique_labels(labels)
    if hasattr(training, "weight_change_covariance") and hasattr(training, "model_labels"):
        return _model_statistics(training, labels)
    items = [training] if _is_one_take(training) else list(training)
    if not items:
        raise ValueError("training holds no takes")
    arrays = [_training_array(item, labels, i) for i, item in enumerate(items)]
    ref = _reference_indices(labels, reference)
    arrays = [_head_frame(array, ref)[0] if ref.size else array for array in arrays]
    return _change_statistics(arrays, labels, _lags_for(rate, lags), source=f"{len(arrays)} training take(s)")


def _is_one_take(training) -> bool:
    return isinstance(training, np.ndarray) or hasattr(training, "positions") and hasattr(training, "labels")


def _training_array(item, labels: list[str], index: int) -> np.ndarray:
    if hasattr(item, "positions") and hasattr(item, "labels"):        # a Take: match markers by label
        position = {str(label): i for i, label in enumerate(item.labels)}
        source = np.asarray(item.positions, dtype=np.float64)
        out = np.full((source.shape[0], len(labels), 3), np.nan)
        shared = [(i, position[label]) for i, label in enumerate(labels) if label in position]
        if not shared:
            raise ValueError(f"training take {index} shares no marker labels with the take being filled")
        ours, theirs = map(list, zip(*shared, strict=True))
        out[:, ours] = source[:, theirs]
        return out
    array = np.asarray(item, dtype=np.float64)
    if array.ndim != 3 or array.shape[1:] != (len(labels), 3):
        raise ValueError(f"training take {index} must be (frames, {len(labels)}, 3) like the positions, "
                         f"got shape {array.shape}")
    return array


def _change_statistics(arrays: list[np.ndarray], labels: list[str], lags: list[int], source: str):
    """Multi-lag change covariance, pairwise over the samples both coordinates have, each lag normalised to
    mean variance 1, then averaged (and made positive semi-definite if gaps made it indefinite)."""
    n_dims = 3 * len(labels)
    normalised, n_changes, had_gaps = [], 0, False
    for lag in lags:
        products = np.zeros((n_dims, n_dims))
        counts = np.zeros((n_dims, n_dims))
        for array in arrays:
            if array.shape[0] <= lag:
                continue
            flat = array.reshape(array.shape[0], -1)
            for start in range(0, flat.shape[0] - lag, 32768):
                stop = min(start + 32768, flat.shape[0] - lag)
                changes = flat[start + lag:stop + lag] - flat[start:stop]
                seen = ~np.isnan(changes)
                complete = seen.all(axis=1)
                whole = changes[complete]
                products += whole.T @ whole
                counts += complete.sum()
                if not complete.all():
                    had_gaps = True
                    part, part_seen = np.where(seen[~complete], changes[~complete], 0.0), seen[~complete]
                    products += part.T @ part
                    counts += part_seen.T.astype(np.float64) @ part_seen
                n_changes += int(seen.any(axis=1).sum())
        known = np.diag(counts) > 0
        if not known.any():
            continue
        covariance = np.where(counts > 0, products / np.maximum(counts, 1.0), 0.0)
        scale = covariance[known, known].mean()
        if scale > 0:
            normalised.append(covariance / scale)
    if not normalised:
        raise ValueError("training has no two consecutive frames of any marker to learn from")
    covariance = np.mean(normalised, axis=0)
    covariance = (covariance + covariance.T) / 2
    if had_gaps:   # pairwise estimates need not be positive semi-definite
        values, vectors = np.linalg.eigh(covariance)
        covariance = (vectors * np.clip(values, 0.0, None)) @ vectors.T
    covered = (np.diag(covariance).reshape(-1, 3) > 0).all(axis=1)
    return _normalised_statistics(labels, covariance, covered, n_changes, source)


def _normalised_statistics(labels, covariance, covered, n_changes, source) -> FillStatistics:
    diagonal = np.diag(covariance).reshape(-1, 3)
    scale = diagonal[covered].mean() if covered.any() else 1.0
    return FillStatistics(tuple(labels), covariance / scale, covered, int(n_changes), source)


def _model_statistics(model, labels: list[str]) -> FillStatistics:
    """A fitted model's weight-change covariance, mapped back onto its markers. Not the statistics the take itself
    gives (those are marker changes at several lags, pairwise over gaps): the model's are weight changes over
    :data:`core.model.CHANGE_SPAN_S`, the capture noise removed, as propagation uses them."""
    if getattr(model, "names", None) is None:
        raise ValueError("the model used as training is not fitted")
    position = {label: i for i, label in enumerate(labels)}
    shared = [(i, position[label]) for i, label in enumerate(model.model_labels) if label in position]
    if not shared:
        raise ValueError("the model shares no marker labels with the take being filled")
    model_markers, take_markers = map(np.array, zip(*shared, strict=True))
    marker_covariance = model.basis.T @ model.weight_change_covariance @ model.basis
    columns = (model_markers[:, None] * 3 + np.arange(3)).ravel()
    into = (take_markers[:, None] * 3 + np.arange(3)).ravel()
    covariance = np.zeros((3 * len(labels),) * 2)
    covariance[np.ix_(into, into)] = marker_covariance[np.ix_(columns, columns)]
    covered = np.zeros(len(labels), bool)
    covered[take_markers] = True
    return _normalised_statistics(labels, covariance, covered, int(model.n_frames_fit) - 1,
                                  f"model ({len(model.names)} blendshapes)")


def _statistics_for(training, labels, ref, rate) -> FillStatistics:
    if isinstance(training, FillStatistics):
        if list(training.labels) != labels:
            raise ValueError("the fill statistics were made for other marker labels: "
                             f"{_label_list(sorted(set(training.labels) ^ set(labels)))}")
        return training
    return fill_statistics(training, labels, reference=ref, rate=rate)


def _training_blocks(n_frames: int, rate: float) -> list[tuple[int, int]]:
    """(start, stop) of the frames a take learns from itself: all of it, or evenly spaced blocks of
    OWN_TRAINING_BLOCK frames adding up to OWN_TRAINING_FRAMES (both at 60 Hz)."""
    total = int(round(_scaled(OWN_TRAINING_FRAMES, rate)))
    if n_frames <= total:
        return [(0, n_frames)]
    block = int(round(_scaled(OWN_TRAINING_BLOCK, rate)))
    starts = np.linspace(0, n_frames - block, max(1, total // block)).round().astype(int)
    return [(int(a), int(a) + block) for a in starts]


# ------------------------------------------------------------------------------------------------ head frame

def default_reference(labels: Sequence[str]) -> list[str]:
    """The gap fill's head-frame markers: the stabiliser's skull-fixed markers plus the forehead's, in label order.

    Stabilisation leaves the forehead out so that the stabilised take keeps the forehead's own motion; a fill's
    head frame only has to be steady (the fills are moved back into world coordinates), and the midline skull
    markers alone lie nearly on a line, so rotation about it is poorly determined and its noise enters the
    fill. On the AnimFace protocol (every second seeded gap) the forehead markers bring the spline fill from
    0.20 / 0.87 / 3.08 / 5.31 mm to 0.12 / 0.53 / 2.13 / 3.56 mm at 10 / 30 / 120 / 240 frames, the pattern fill
    from 0.27 / 0.69 / 1.31 / 1.86 to 0.21 / 0.50 / 1.27 / 1.42, and the default from 0.12 / 0.38 / 0.87 / 0.95
    to 0.12 / 0.35 / 0.84 / 0.91 (a whole forehead missing does worse: 0.80 against 0.64 mm for the region case).
    """
    skull = set(_regions.guess_reference_markers(labels))
    return [label for label in labels if label in skull or _regions.name_hint(label)["family"] == "forehead"]


def _reference_indices(labels: list[str], reference) -> np.ndarray:
    if reference is None:
        reference = default_reference(labels)
    position = {label: i for i, label in enumerate(labels)}
    indices = []
    for item in reference:
        if isinstance(item, (int, np.integer)):
            if not -len(labels) <= item < len(labels):
                raise ValueError(f"reference marker index {item} is out of range for {len(labels)} markers")
            indices.append(int(item) % len(labels))
        elif str(item) in position:
            indices.append(position[str(item)])
        else:
            raise ValueError(f"reference marker {item!r} is not one of the take's labels")
    indices = np.unique(np.array(indices, dtype=int))
    return indices if indices.size >= 3 else np.zeros(0, int)


def _head_reference_frame(positions: np.ndarray, ref: np.ndarray) -> int:
    """The frame whose head pose defines the head frame: the first with the most reference markers seen."""
    return int(np.argmax((~np.isnan(positions[:, ref]).any(axis=2)).sum(axis=1)))


def _head_frame(positions: np.ndarray, ref: np.ndarray, pose: np.ndarray | None = None):
    """(head-frame positions, rotations, translations, frames without a head frame), the head frame being that
    of ``pose`` (M, 3), by default the frame with the most reference markers seen."""
    if pose is None:
        pose = positions[_head_reference_frame(positions, ref)]
    if (~np.isnan(pose[ref]).any(axis=1)).sum() < 3:
        nan = np.full(positions.shape, np.nan)
        return nan, None, None, np.ones(positions.shape[0], bool)
    rigid = _stabilize.remove_rigid_motion(np.concatenate([pose[None], positions]), ref, reference_frame=0,
                                           diagnostics=False)
    invalid = np.zeros(positions.shape[0] + 1, bool)
    invalid[rigid.invalid_frames] = True
    return rigid.positions[1:], rigid.rotations[1:], rigid.translations[1:], invalid[1:]


# ------------------------------------------------------------------------------------------------ filling

def fill_gaps(positions, labels: Sequence[str], training=None, method: str = DEFAULT_METHOD, *, reference=None,
              max_gap: int | None = None, min_visible: int | None = None, rate: float = BASE_RATE,
              context: float = CONTEXT_FRAMES, length_scale: float = LENGTH_SCALE_FRAMES,
              ridge: float = RIDGE) -> GapFillResult:
    """Fill the gaps (NaN runs) of ``positions`` (F, M, 3), markers named by ``labels``.

    ``method``: ``"conditional"`` (default), ``"pattern"`` or ``"spline"`` (see the module docstring).
    ``training``: None (the take itself), arrays / takes / a model / :class:`FillStatistics`
    (:func:`fill_statistics`). ``reference``: head-frame markers (labels or indices); None guesses them from
    the labels, ``()`` works in world coordinates. ``max_gap``: longer gaps (frames) stay missing.
    ``min_visible``: fewest visible markers a frame needs for the conditional (default max(3, M/4)).
    ``rate`` (Hz) scales the frame counts, which are given at 60 Hz: ``context`` (frames either side of a gap
    whose error the fill carries across it), ``length_scale`` (of that error's Gaussian process), and the lags.
    """
    labels = unique_labels(labels)
    positions = np.asarray(positions, dtype=np.float64)
    if positions.ndim != 3 or positions.shape[2] != 3:
        raise ValueError(f"positions must be (frames, markers, 3), got shape {positions.shape}")
    n_frames, n_markers, _ = positions.shape
    if n_markers != len(labels):
        raise ValueError(f"positions hold {n_markers} markers but {len(labels)} labels were given")
    if method not in METHODS:
        raise ValueError(f"unknown gap-fill method {method!r}; choose one of {', '.join(METHODS)}")
    if not np.isfinite(rate) or rate <= 0:
        raise ValueError(f"rate must be a positive number of Hz, got {rate!r}")
    if max_gap is not None and max_gap < 1:
        raise ValueError(f"max_gap must be at least 1 frame, got {max_gap!r}")
    if np.isinf(positions).any():
        raise ValueError("positions contain infinite values (gaps must be NaN)")

    missing = np.isnan(positions).any(axis=2)                                   # a marker is seen whole or not
    never = np.flatnonzero(missing.all(axis=0)) if n_frames else np.arange(n_markers)
    if never.size:
        raise ValueError(f"cannot fill markers missing on every frame: {_label_list([labels[m] for m in never])}")
    ref = _reference_indices(labels, reference)
    observed = np.where(missing[..., None], np.nan, positions)
    filler = _Filler(observed, labels, missing, ref, method, rate, context, length_scale, ridge,
                     max(3, -(-n_markers // 4)) if min_visible is None else int(min_visible), max_gap)
    if missing.any():
        filler.run(training)
    return filler.result()


class _Filler:
    """One fill: what may be filled, each group of overlapping gaps in its own head frame, the bookkeeping."""

    def __init__(self, observed, labels, missing, ref, method, rate, context, length_scale, ridge, min_visible,
                 max_gap):
        self.observed, self.labels, self.missing, self.ref, self.method = observed, labels, missing, ref, method
        self.rate = rate
        self.context = max(1, int(round(_scaled(context, rate))))
        self.length_scale = max(_scaled(length_scale, rate), 1e-6)
        self.ridge, self.min_visible, self.max_gap = ridge, min_visible, max_gap
        n_frames, n_markers = missing.shape
        self.fill = np.full(observed.shape, np.nan)           # world-space fills
        self.filled = np.zeros((n_frames, n_markers), bool)
        self.reasons: list[str] = []
        self.why = np.zeros((n_frames, n_markers), np.int16)  # 1-based index into reasons, 0 = filled / seen

    # ----------------------------------------------------------------------------------------- bookkeeping
    def refuse(self, frames, marker, reason: str):
        frames = np.asarray(frames, dtype=int)
        if frames.size == 0:
            return
        if reason not in self.reasons:
            self.reasons.append(reason)
        code = self.reasons.index(reason) + 1
        free = self.missing[frames, marker] & (self.why[frames, marker] == 0) & ~self.filled[frames, marker]
        self.why[frames[free], marker] = code

    # ------------------------------------------------------------------------------------------------ run
    def run(self, training):
        n_frames, n_markers = self.missing.shape
        fillable = self.missing.copy()
        if self.method == "conditional":
            sparse = (~self.missing).sum(axis=1) < self.min_visible
            for m in range(n_markers):
                self.refuse(np.flatnonzero(fillable[:, m] & sparse), m,
                            f"too few markers visible to condition on (fewer than {self.min_visible})")
            fillable &= ~sparse[:, None]
        if self.max_gap is not None:
            for m in range(n_markers):
                for start, stop in _runs(self.missing[:, m]):
                    if stop - start > self.max_gap:
                        self.refuse(np.arange(start, stop), m, f"gap longer than max_gap ({self.max_gap} frames)")
                        fillable[start:stop, m] = False
        runs = [(m, start, stop) for m in range(n_markers) for start, stop in _runs(fillable[:, m])]
        if not runs:
            return
        groups = list(_overlapping(runs))
        # Learning from the take itself uses all of it up to OWN_TRAINING_FRAMES, else evenly spaced blocks:
        # the statistics are as good, and the cost stays flat in the take's length.
        blocks = _training_blocks(n_frames, self.rate) if training is None else []
        if self.ref.size:
            self.pose = self.observed[_head_reference_frame(self.observed, self.ref)]
            # One vectorised head frame for the training blocks and every window that hides no reference marker;
            # groups that do hide one get a frame fitted to the others.
            needed = self._shared_frames(groups)
            for a, b in blocks:
                needed[a:b] = True
            frames = np.flatnonzero(needed)
            head, rotations, translations, no_head = _head_frame(self.observed[frames], self.ref, self.pose)
            if rotations is None:
                names = _label_list([self.labels[m] for m in self.ref])
                for m, start, stop in runs:
                    self.refuse(np.arange(start, stop), m,
                                f"no head frame: never 3 reference markers ({names}) visible")
                return
            self.shared_row = np.full(n_frames, -1)
            self.shared_row[frames] = np.arange(frames.size)
            self.shared = head, rotations, translations, ~no_head
            own = [head[self.shared_row[a:b]] for a, b in blocks]
            if training is not None:
                # Only the take's mean pose is needed then, and evenly spaced frames give it (the fill's carried
                # error absorbs what is left of an offset).
                sample = slice(None, None, max(1, n_frames // MEAN_POSE_FRAMES))
                posed = _head_frame(self.observed[sample], self.ref, self.pose)[0]
        else:
            own = [self.observed[a:b] for a, b in blocks]
            posed = self.observed
        if training is None:
            statistics = _change_statistics(own, self.labels, _lags_for(self.rate, LAGS), source="the take itself")
            posed = np.concatenate(own)
        else:
            statistics = _statistics_for(training, self.labels, self.ref, self.rate)
        self.mean = np.nanmean(posed, axis=0)                     # the take's own mean pose, in its head frame
        # Conditioning through the precision matrix: each group then solves a system the size of what it hides.
        self.precision = statistics.precision(self.ridge) if self.method == "conditional" else None
        self.correlation = statistics.correlation() if self.method == "pattern" else None
        self.pending: list[_Carry] = []
        for start, stop, members in groups:
            self._group(start, stop, members)
        self._carry_pending()

    def _window(self, start, stop):
        return max(0, start - self.context), min(self.missing.shape[0], stop + self.context)

    def _shared_frames(self, groups) -> np.ndarray:
        needed = np.zeros(self.missing.shape[0], bool)
        for start, stop, _ in groups:
            if not self.missing[start:stop, self.ref].any():
                lo, hi = self._window(start, stop)
                needed[lo:hi] = True
        return needed

    def _group(self, start, stop, members):
        """Fill one group of overlapping gaps in a head frame fitted to the reference markers it does not hide,
        so the frame does not jump where a reference marker goes missing."""
        hidden = self.missing[start:stop].any(axis=0)
        lo, hi = self._window(start, stop)
        head, rotations, translations, valid = self._local_head_frame(lo, hi, hidden)
        targets = {}
        for m, a, b in members:
            span = np.arange(a, b)
            ok = valid[span - lo]
            if not ok.all():
                names = _label_list([self.labels[r] for r in self.ref])
                self.refuse(span[~ok], m, f"no head frame: fewer than 3 of the reference markers ({names}) visible")
            targets.setdefault(m, []).append(span[ok])
        targets = {m: np.concatenate(spans) for m, spans in targets.items()}
        targets = {m: frames for m, frames in targets.items() if frames.size}
        if not targets:
            return
        local = _Window(head, self.missing[lo:hi], valid, lo)
        if self.method == "conditional":
            fills = self._conditional(local, hidden, targets, members, rotations, translations)
        else:
            one_run = self._pattern if self.method == "pattern" else self._spline
            fills = {}
            for m, frames in targets.items():
                runs = np.split(frames, np.flatnonzero(np.diff(frames) != 1) + 1)
                pieces = [one_run(local, m, run) for run in runs]
                pieces = [piece for piece in pieces if piece is not None]
                if pieces:
                    fills[m] = tuple(np.concatenate(part) for part in zip(*pieces, strict=True))
        for m, (frames, values) in fills.items():
            self._put(m, frames, values, *_motion_rows(rotations, translations, frames - lo))

    def _put(self, m, frames, values, rotations, translations):
        """Write head-frame ``values`` of marker ``m`` on ``frames``, moved back with those frames' head motion."""
        if rotations is not None:
            values = np.einsum("fj,fij->fi", values, rotations) + translations
        self.fill[frames, m] = values
        self.filled[frames, m] = True

    def _local_head_frame(self, lo, hi, hidden):
        """(positions, rotations, translations, valid) of frames lo..hi-1 in the take's head frame, fitted to the
        reference markers the group does not hide (all of them, per frame, when fewer than 3 remain)."""
        window = self.observed[lo:hi]
        if not self.ref.size:
            return window, None, None, np.ones(hi - lo, bool)
        steady = self.ref[~hidden[self.ref]]
        rows = self.shared_row[lo:hi]
        if steady.size == self.ref.size and (rows >= 0).all():
            return tuple(part[rows] for part in self.shared)
        head, rotations, translations, invalid = _head_frame(window, steady if steady.size >= 3 else self.ref,
                                                             self.pose)
        return head, rotations, translations, ~invalid

    # ------------------------------------------------------------------------------------------ conditional
    def _conditional(self, local, hidden, targets, members, rotations, translations):
        """Predict the group's hidden markers on its window; their carried errors are solved for all groups at
        once afterwards (:meth:`_carry_pending`)."""
        if (~hidden).sum() < self.min_visible:
            for m, a, b in members:
                self.refuse(np.arange(a, b), m, "overlapping gaps leave too few markers visible "
                            f"(fewer than {self.min_visible})")
            return {}
        usable = np.flatnonzero(~local.missing[:, ~hidden].any(axis=1) & local.valid)   # rows of the window
        known, unknown = _columns(np.flatnonzero(~hidden)), _columns(np.flatnonzero(hidden))
        gain = -_spd_solve(self.precision[np.ix_(unknown, unknown)][None],
                           self.precision[np.ix_(unknown, known)][None])[0].T
        mean = self.mean.ravel()
        flat = local.positions.reshape(len(local.positions), -1)
        prediction = (mean[unknown] + (flat[np.ix_(usable, known)] - mean[known]) @ gain).reshape(len(usable), -1, 3)
        slot = {m: i for i, m in enumerate(np.flatnonzero(hidden))}
        row = np.full(len(local.positions), -1)
        row[usable] = np.arange(len(usable))
        for m, frames in targets.items():
            predicted = prediction[:, slot[m]]
            rows = frames - local.start
            # The error where the marker is seen, within the context of the frames to fill (a long group of
            # overlapping gaps may see it far from them).
            nearest = np.clip(np.searchsorted(rows, usable), 1, rows.size) - 1
            distance = np.minimum(np.abs(usable - rows[nearest]),
                                  np.abs(usable - rows[np.minimum(nearest + 1, rows.size - 1)]))
            seen = ~local.missing[usable, m] & (distance <= self.context)
            error = local.positions[usable[seen], m] - predicted[seen]
            self.pending.append(_Carry(m, frames, predicted[row[rows]], usable[seen].astype(np.float64), error,
                                       rows.astype(np.float64), *_motion_rows(rotations, translations, rows)))
        return {}

    def _carry_pending(self):
        """Carry every pending prediction error across its gap (batched solves), then write the fills."""
        for carry, carried in zip(self.pending, _carry_errors(self.pending, self.length_scale), strict=True):
            self._put(carry.marker, carry.frames, carry.prediction + carried, carry.rotations, carry.translations)
        self.pending = []

    # ---------------------------------------------------------------------------------------------- pattern
    def _pattern(self, local, m, frames):
        rows = frames - local.start
        n_rows = len(local.positions)
        edges = [r for r in (rows.min() - 1, rows.max() + 1)
                 if 0 <= r < n_rows and local.valid[r] and not local.missing[r, m]]
        if not edges:
            self.refuse(frames, m, "no sample next to the gap")
            return None
        donors = np.flatnonzero(~local.missing[np.r_[rows, edges]].any(axis=0))
        donors = donors[donors != m]
        if donors.size == 0:
            self.refuse(frames, m, "no marker visible throughout the gap and at its edges to copy from")
            return None
        donor = donors[np.argmax(self.correlation[m, donors])]
        head = local.positions
        offsets = head[edges, m] - head[edges, donor]          # (1 or 2, 3)
        if len(edges) == 2:
            t = (rows - edges[0]) / (edges[1] - edges[0])
            offset = offsets[0] + t[:, None] * (offsets[1] - offsets[0])
        else:
            offset = np.broadcast_to(offsets[0], (rows.size, 3))
        return frames, head[rows, donor] + offset

    # ----------------------------------------------------------------------------------------------- spline
    def _spline(self, local, m, frames):
        from scipy.interpolate import CubicSpline

        rows = frames - local.start
        near = np.flatnonzero(~local.missing[:, m] & local.valid)
        before, after = near[near < rows.min()], near[near > rows.max()]
        if near.size == 0:
            self.refuse(frames, m, "no sample next to the gap")
            return None
        head = local.positions
        if before.size >= 2 and after.size >= 2:
            return frames, CubicSpline(near, head[near, m], axis=0)(rows)
        if before.size and after.size:   # a lone sample on one side: a cubic through it swings far; go straight
            a, b = before[-1], after[0]
            t = ((rows - a) / (b - a))[:, None]
            return frames, (1 - t) * head[a, m] + t * head[b, m]
        edge = before[-1] if before.size else after[0]          # one edge: hold it (a cubic would run away)
        return frames, np.repeat(head[edge, m][None], rows.size, axis=0)

    # ----------------------------------------------------------------------------------------------- result
    def result(self) -> GapFillResult:
        n_frames, n_markers = self.missing.shape
        positions = self.observed.copy()
        positions[self.filled] = self.fill[self.filled]
        unexplained = self.missing & ~self.filled & (self.why == 0)
        if unexplained.any():   # every missing sample is either filled or has a reason; never silently
            for m in range(n_markers):
                self.refuse(np.flatnonzero(unexplained[:, m]), m, "the fill found nothing to use")
        gaps, unfilled = [], []
        for m in range(n_markers):
            for start, stop in _runs(self.missing[:, m]):
                edge = "start" if start == 0 else "end" if stop == n_frames else ""
                gaps.append(Gap(self.labels[m], m, start, stop, edge, int(self.filled[start:stop, m].sum())))
            codes = self.why[:, m]
            for start, stop in _runs(codes > 0):
                for a, b in _value_runs(codes[start:stop]):
                    unfilled.append(Unfilled(self.labels[m], m, start + a, start + b,
                                             self.reasons[codes[start + a] - 1]))
        head = [self.labels[i] for i in self.ref]
        return GapFillResult(positions, self.filled, list(self.labels), self.method, gaps, unfilled, head)


# ------------------------------------------------------------------------------------------------ quality

@dataclass
class FillQuality:
    """Errors of one method on one kind of seeded gap (``case``: "single 30", "region 60", "pair 60")."""

    case: str
    method: str
    rmse_mm: np.ndarray        # per seeded gap: RMSE over its frames and markers against the true take
    edge_mm: np.ndarray        # per seeded gap: mean error on its first and last frame (continuity)
    seconds: float             # time spent in fill_gaps
    take_frames: int           # frames of the takes passed to fill_gaps (frames/s = take_frames / seconds)

    @property
    def mean_mm(self) -> float:
        return float(self.rmse_mm.mean())

    @property
    def p95_mm(self) -> float:
        return float(np.percentile(self.rmse_mm, 95))


def seeded_gaps(takes, regions: dict | None = None, single_lengths: Sequence[int] = (10, 30, 120, 240),
                group_length: int = 60, train_fraction: float = 0.7, repeats: int = 1, seed: int = 0,
                margin: int = CONTEXT_FRAMES) -> list[tuple[int, str, list[int], int, int]]:
    """The gap protocol: (take index, case, markers, start, length) gaps inside the last ``1 - train_fraction`` of
    each take, at least ``margin`` frames before its end. Single markers at each length (every marker,
    ``repeats`` times); every region of ``regions`` (label lists) at ``group_length``; random pairs of markers
    (as many as there are markers) at ``group_length``. Deterministic in ``seed``."""
    rng = np.random.default_rng(seed)
    out = []
    for t, take in enumerate(takes):
        labels = list(take.labels)
        n_frames = take.n_frames
        first = int(round(train_fraction * n_frames))
        cases = [(f"single {length}", [[m] for m in range(len(labels))], length) for length in single_lengths]
        if regions:
            cases.append((f"region {group_length}", [[labels.index(label) for label in members]
                                                     for members in regions.values()], group_length))
        pairs = [sorted(rng.choice(len(labels), 2, replace=False).tolist()) for _ in labels]
        cases.append((f"pair {group_length}", pairs, group_length))
        for case, marker_sets, length in cases:
            last = n_frames - margin - length
            if last < first:
                continue
            for markers in marker_sets:
                for _ in range(repeats):
                    out.append((t, case, list(markers), int(rng.integers(first, last + 1)), int(length)))
    return out


def fill_quality(takes, gaps, methods: Sequence[str] = METHODS, train_fraction: float = 0.7,
                 **options) -> list[FillQuality]:
    """Punch each of ``gaps`` (:func:`seeded_gaps`) into its take, fill it with each method trained on the first
    ``train_fraction`` of that take, and measure the fill against the true take. ``options`` go to
    :func:`fill_gaps`. Returns one :class:`FillQuality` per (case, method), in order of first appearance."""
    import time

    statistics = {}
    for t, take in enumerate(takes):
        split = int(round(train_fraction * take.n_frames))
        statistics[t] = fill_statistics(take.positions[:split], take.labels, rate=take.rate,
                                        reference=options.get("reference"))
    results = {}
    for method in methods:
        for t, case, markers, start, length in gaps:
            take = takes[t]
            truth = take.positions
            punched = truth.copy()
            punched[start:start + length, markers] = np.nan
            began = time.perf_counter()
            filled = fill_gaps(punched, take.labels, statistics[t], method, rate=take.rate, **options).positions
            seconds = time.perf_counter() - began
            error = np.linalg.norm(filled[start:start + length, markers] - truth[start:start + length, markers],
                                   axis=2) * 1e3
            entry = results.setdefault((case, method), [[], [], 0.0, 0])
            entry[0].append(np.sqrt(np.mean(error ** 2)))
            entry[1].append((error[0].mean() + error[-1].mean()) / 2)
            entry[2] += seconds
            entry[3] += take.n_frames
    return [FillQuality(case, method, np.array(rmse), np.array(edge), seconds, frames)
            for (case, method), (rmse, edge, seconds, frames) in results.items()]


# ------------------------------------------------------------------------------------------------ helpers

@dataclass
class _Window:
    """Frames ``start`` .. ``start + len(positions) - 1`` of the take in a group's head frame."""

    positions: np.ndarray     # (W, M, 3)
    missing: np.ndarray       # (W, M)
    valid: np.ndarray         # (W,) frames with a head frame
    start: int


@dataclass
class _Carry:
    """A hidden marker's prediction on the frames to fill, and its error where it is seen nearby."""

    marker: int
    frames: np.ndarray         # frames to fill
    prediction: np.ndarray     # (n, 3) head-frame prediction there
    seen_at: np.ndarray        # (k,) window rows where the error is known
    error: np.ndarray          # (k, 3)
    at: np.ndarray             # (n,) window rows of ``frames``
    rotations: np.ndarray | None
    translations: np.ndarray | None


def _motion_rows(rotations, translations, rows):
    return (None, None) if rotations is None else (rotations[rows], translations[rows])


#: Gaussian-process systems are padded to a multiple of this many frames and solved in batches of one size.
GP_BATCH_STEP = 16


def _carry_errors(carries: list[_Carry], length_scale: float) -> list[np.ndarray]:
    """Gaussian-process posterior mean of each prediction error on the frames to fill, from its values where the
    marker is seen: Matérn 3/2 in time around the errors' mean, so the fill meets the samples at the gap's edges
    and relaxes to the mean error far from them. Systems of similar size are solved together (identity-padded)."""
    out: list[np.ndarray | None] = [None] * len(carries)
    batches: dict[int, list[int]] = {}
    for i, carry in enumerate(carries):
        if carry.seen_at.size == 0:
            out[i] = np.zeros((carry.at.size, 3))
        else:
            batches.setdefault(-(-carry.seen_at.size // GP_BATCH_STEP) * GP_BATCH_STEP, []).append(i)
    for size, members in batches.items():
        gram = np.tile(np.eye(size), (len(members), 1, 1))
        rhs = np.zeros((len(members), size, 3))
        levels = []
        for b, i in enumerate(members):
            seen_at, error = carries[i].seen_at, carries[i].error
            k = seen_at.size
            gram[b, :k, :k] = _matern32(seen_at[:, None] - seen_at[None], length_scale)
            gram[b, np.arange(k), np.arange(k)] += GP_NOISE
            levels.append(error.mean(axis=0))
            rhs[b, :k] = error - levels[-1]
        weights = _spd_solve(gram, rhs)
        for b, i in enumerate(members):
            carry = carries[i]
            cross = _matern32(carry.at[:, None] - carry.seen_at[None], length_scale)
            out[i] = levels[b] + np.einsum("tk,kr->tr", cross, weights[b, :carry.seen_at.size])
    return out


def _cho_solve(matrix, rhs) -> np.ndarray:
    """Solve with a symmetric positive-definite matrix (LAPACK Cholesky, for the one large system of a fill)."""
    from scipy.linalg import cho_factor, cho_solve

    return cho_solve(cho_factor(matrix, check_finite=False), rhs, check_finite=False)


def _spd_solve(matrices, rhs) -> np.ndarray:
    """Solve a batch of symmetric positive-definite systems (B, n, n) x = (B, n, r) by a Cholesky factorisation
    written in numpy.

    A fill solves hundreds of small systems (a gap's hidden coordinates; ~60 frames of carried error): one
    LAPACK call each costs more in thread start-up than in arithmetic (several times more on a busy machine),
    while these loops run once per batch.
    """
    n = matrices.shape[1]
    low = np.zeros_like(matrices)
    for j in range(n):
        column = matrices[:, j:, j] - np.einsum("bik,bk->bi", low[:, j:, :j], low[:, j, :j])
        low[:, j:, j] = column / np.sqrt(column[:, :1])
    y = np.empty_like(rhs)
    for i in range(n):
        y[:, i] = (rhs[:, i] - np.einsum("bk,bkr->br", low[:, i, :i], y[:, :i])) / low[:, i, i, None]
    x = np.empty_like(rhs)
    for i in range(n - 1, -1, -1):
        x[:, i] = (y[:, i] - np.einsum("bk,bkr->br", low[:, i + 1:, i], x[:, i + 1:])) / low[:, i, i, None]
    return x


def _matern32(lag, length_scale) -> np.ndarray:
    r = np.sqrt(3.0) * np.abs(lag) / length_scale
    return (1.0 + r) * np.exp(-r)


def _runs(mask) -> list[tuple[int, int]]:
    """(start, stop) of each run of True in a 1-D mask."""
    padded = np.concatenate([[False], np.asarray(mask, bool), [False]])
    edges = np.flatnonzero(padded[1:] != padded[:-1])
    return list(zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True))


def _value_runs(values) -> list[tuple[int, int]]:
    """(start, stop) of each run of equal values."""
    values = np.asarray(values)
    if values.size == 0:
        return []
    cuts = np.flatnonzero(values[1:] != values[:-1]) + 1
    bounds = np.concatenate([[0], cuts, [values.size]])
    return list(zip(bounds[:-1].tolist(), bounds[1:].tolist(), strict=True))


def _overlapping(runs):
    """Group (marker, start, stop) runs whose frames overlap: yields (start, stop, members)."""
    runs = sorted(runs, key=lambda run: (run[1], run[2]))
    group, group_start, group_stop = [], None, None
    for run in runs:
        if group and run[1] < group_stop:
            group.append(run)
            group_stop = max(group_stop, run[2])
            continue
        if group:
            yield group_start, group_stop, group
        group, group_start, group_stop = [run], run[1], run[2]
    if group:
        yield group_start, group_stop, group


def _columns(markers) -> np.ndarray:
    return (np.asarray(markers, dtype=int)[:, None] * 3 + np.arange(3)).ravel()


__all__ = ["METHODS", "DEFAULT_METHOD", "SPLINE_GAP_LIMIT_S",
           "default_reference", "Gap", "Unfilled", "GapFillResult", "FillStatistics",
           "FillQuality", "fill_statistics", "fill_gaps", "seeded_gaps", "fill_quality"]
