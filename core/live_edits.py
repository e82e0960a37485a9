"""Live propagation in O(edited frames): find what the animator changed since the snapshot, propagate only those
frames, and say exactly which values to write back.

Everything here works in shape-key slider values (weight / σ, :meth:`OrthoBlendshapeModel.weights_to_values`),
as the curves hold them, so a tolerance of 1e-6 is 1e-6 σ. ``snapshot`` is the (F, K) array of values as last
written to the curves; ``current`` is the same frames as the curves read now.

A locked region's edit is *refused*: it is left as the animator made it (never written), kept out of the
snapshot (so it stays visible as refused until the region is unlocked or reverted), and does not stop the other
regions' edits from propagating.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .edits import EDIT_TOLERANCE, changed_values, flagged_regions
from .propagate import DEFAULT_METHOD

__all__ = ["changed_values", "changed_keys", "candidate_rows", "falloff_weights", "falloff_edit", "LiveEdit",
           "propagate_edits", "dragged_sliders", "locked_columns", "pending_refusals", "with_drag",
           "naturalness_warning", "revert_edit"]


def candidate_rows(snapshot: np.ndarray, current: np.ndarray) -> np.ndarray:
    """Rows where anything differs at all: the cheap exact first pass over the whole take (any dtype, no copy
    beyond one bool array). Gap rows (NaN on both sides) are dropped afterwards, on the few rows found."""
    rows = np.flatnonzero((snapshot != current).any(axis=1))
    if rows.size:
        a, b = snapshot[rows], current[rows]
        rows = rows[((a != b) & ~(np.isnan(a) & np.isnan(b))).any(axis=1)]
    return rows


def changed_keys(cached_co: np.ndarray, read_co: np.ndarray) -> np.ndarray | None:
    """Indices of the keys whose value changed between two flat ``co`` buffers of one F-curve (as
    ``foreach_get("co")`` fills them: frame, value, frame, value, ...), or None when the key count or a key's
    frame changed (keys inserted, deleted or moved in time: the caller resamples the whole curve)."""
    if cached_co.shape != read_co.shape:
        return None
    if cached_co.dtype == np.float32 and cached_co.flags.c_contiguous and read_co.flags.c_contiguous:
        # One 64-bit word per key (frame and value bits together): a single pass, no temporary per column.
        keys = np.flatnonzero(cached_co.view(np.int64) != read_co.view(np.int64))
    else:
        keys = np.flatnonzero((cached_co.reshape(-1, 2) != read_co.reshape(-1, 2)).any(axis=1))
    cached, read = cached_co.reshape(-1, 2), read_co.reshape(-1, 2)
    if keys.size and np.any(cached[keys, 0] != read[keys, 0]):
        return None
    return keys


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def falloff_weights(distance: np.ndarray, radius: float) -> np.ndarray:
    """Share of an edit a frame ``distance`` frames away receives: 1 on the edited frame, easing (smoothstep,
    zero slope at both ends) to 0 at ``radius + 1`` frames, so the curve leaves and rejoins itself smoothly."""
    return _smoothstep(1.0 - np.abs(np.asarray(distance, np.float64)) / (float(radius) + 1.0))


def falloff_edit(snapshot: np.ndarray, current: np.ndarray, frames: np.ndarray, radius: float,
                 columns: np.ndarray | None = None, tolerance: float = EDIT_TOLERANCE) -> np.ndarray:
    """``current`` with each edit blended into the unedited frames within ``radius`` frames of it.

    Per column, an unedited frame receives its nearest edited neighbours' changes on each side, each weighted by
    :func:`falloff_weights` of its distance (in frame numbers, ``frames``, ascending); where both sides reach it
    the shares are normalised to at most 1, so it interpolates between two nearby edits and never overshoots
    either. Edited frames keep the animator's values exactly. Only ``columns`` (default: all) are blended.
    Returns a new array; ``radius`` 0 returns a copy.
    """
    snapshot, current = np.asarray(snapshot, np.float64), np.asarray(current, np.float64)
    frames = np.asarray(frames, np.float64)
    if radius < 0:
        raise ValueError(f"edit falloff must be >= 0 frames, got {radius!r}")
    if snapshot.shape != current.shape or snapshot.shape[0] != frames.size:
        raise ValueError(f"falloff needs one frame number per row: snapshot {snapshot.shape}, current "
                         f"{current.shape}, {frames.size} frames")
    out = current.copy()
    if radius == 0 or frames.size == 0:
        return out
    columns = np.arange(current.shape[1]) if columns is None else np.asarray(columns, int)
    changed = changed_values(snapshot, current, tolerance)
    for column in columns:
        edited = np.flatnonzero(changed[:, column])
        if edited.size == 0:
            continue
        delta = np.nan_to_num(current[edited, column] - snapshot[edited, column])
        edited_frames = frames[edited]
        # Only the rows within reach of some edit are touched: O(edits × radius), not O(take).
        lo = np.searchsorted(frames, edited_frames - radius, side="left")
        hi = np.searchsorted(frames, edited_frames + radius, side="right")
        reach = np.unique(np.concatenate([np.arange(a, b) for a, b in zip(lo, hi, strict=True)]))
        reach = reach[~changed[reach, column]]
        if reach.size == 0:
            continue
        at = frames[reach]
        right = np.searchsorted(edited_frames, at)                 # first edit after each frame
        left = right - 1
        has_left, has_right = left >= 0, right < edited.size
        left_c, right_c = np.clip(left, 0, edited.size - 1), np.clip(right, 0, edited.size - 1)
        w_left = np.where(has_left, falloff_weights(at - edited_frames[left_c], radius), 0.0)
        w_right = np.where(has_right, falloff_weights(edited_frames[right_c] - at, radius), 0.0)
        total = w_left + w_right
        norm = np.maximum(total, 1.0)
        blended = (w_left * delta[left_c] + w_right * delta[right_c]) / norm
        valid = ~np.isnan(out[reach, column])
        out[reach[valid], column] += blended[valid]
    return out


@dataclass
class LiveEdit:
    """What one live update changes. ``rows`` index the take's frames; ``values`` (len(rows), K) are the slider
    values the curves must hold there, and ``written`` (same shape, bool) marks the ones that differ from the
    curves now (the only keys to write); ``snapshot`` (len(rows), K) is what the snapshot holds on those rows
    afterwards."""

    rows: np.ndarray
    values: np.ndarray
    written: np.ndarray
    snapshot: np.ndarray
    edited_regions: list = field(default_factory=list)
    moved_regions: list = field(default_factory=list)
    refused_regions: list = field(default_factory=list)
    n_edited_frames: int = 0

    @property
    def columns(self) -> np.ndarray:
        """Weight columns with at least one key to write."""
        return np.flatnonzero(self.written.any(axis=0))


def _window(frames: np.ndarray, rows: np.ndarray, radius: float) -> np.ndarray:
    """Rows whose frame lies within ``radius`` frames of one of ``rows``' frames."""
    lo = np.searchsorted(frames, frames[rows] - radius, side="left")
    hi = np.searchsorted(frames, frames[rows] + radius, side="right")
    return np.unique(np.concatenate([np.arange(a, b) for a, b in zip(lo, hi, strict=True)]))


def propagate_edits(model, snapshot: np.ndarray, current: np.ndarray, locked=(), method: str = DEFAULT_METHOD,
                    strength: float = 1.0, falloff: float = 0.0, frames: np.ndarray | None = None,
                    tolerance: float = EDIT_TOLERANCE, rows: np.ndarray | None = None,
                    falloff_columns: np.ndarray | None = None) -> LiveEdit:
    """Propagate the edits between ``snapshot`` and ``current`` (slider values, (F, K)) on the edited frames only.

    ``rows`` (optional) restricts the search to those frames (the caller already knows the rest is unchanged);
    by default a cheap exact pass finds them. Locked regions' edits are refused (see the module docstring).
    ``falloff`` (frames) blends a dense-key edit into its neighbours (:func:`falloff_edit`; needs ``frames``,
    ascending), on ``falloff_columns`` only (default: all; sparse control-key curves need none). Values to
    write come back rounded to float32, as the keys will hold them. Nothing is modified in place.
    """
    snapshot, current = np.asarray(snapshot), np.asarray(current)
    n_components = model.n_components
    if snapshot.shape != current.shape or snapshot.ndim != 2 or snapshot.shape[1] != n_components:
        raise ValueError(f"snapshot {snapshot.shape} and current {current.shape} must both be "
                         f"(frames, {n_components}) slider values")
    locked = {locked} if isinstance(locked, str) else set(locked)
    locked_names = [r for r in model.region_names if r in locked]
    is_locked = np.zeros(n_components, bool)
    for region in locked_names:
        is_locked[model.region_components[region]] = True

    rows = candidate_rows(snapshot, current) if rows is None else np.unique(np.asarray(rows, int))
    changed = changed_values(snapshot[rows], current[rows], tolerance)
    refused = flagged_regions(model, (changed & is_locked).any(axis=0))
    edited_columns = np.flatnonzero((changed & ~is_locked).any(axis=0))
    if falloff_columns is not None:
        edited_columns = np.intersect1d(edited_columns, np.asarray(falloff_columns, int))

    if falloff > 0 and edited_columns.size:
        if frames is None or len(frames) != len(current):
            raise ValueError("edit falloff needs the take's frame numbers, one per row")
        frames = np.asarray(frames, np.float64)
        edited_rows = rows[(changed & ~is_locked).any(axis=1)]
        rows = np.union1d(rows, _window(frames, edited_rows, falloff))
        target = falloff_edit(snapshot[rows], current[rows], frames[rows], falloff, edited_columns, tolerance)
        changed = changed_values(snapshot[rows], target, tolerance)
    else:
        target = current[rows].astype(np.float64)

    before_rows, target_rows = snapshot[rows].astype(np.float64), target
    current_rows = current[rows].astype(np.float64)
    edit = changed & ~is_locked
    is_edited = edit.any(axis=1)
    values = target_rows.copy()
    if is_edited.any():
        sigma = model.standard_deviations
        before = before_rows[is_edited] * sigma
        after = target_rows[is_edited] * sigma
        after[:, is_locked] = before[:, is_locked]                # refused: propagate as if not made
        result = model.propagate(before, after, locked=locked_names, method=method, strength=strength,
                                 tolerance=tolerance) / sigma
        result[:, is_locked] = target_rows[is_edited][:, is_locked]   # a refused value is left as made
        values[is_edited] = result
    # Keys hold float32: a key is only rewritten where the float32 it would hold differs from the one it holds.
    rounded = values.astype(np.float32)
    same_key = (rounded == current_rows.astype(np.float32)) | (np.isnan(values) & np.isnan(current_rows))
    values = np.where(same_key, current_rows, rounded.astype(np.float64))
    written = ~same_key & ~is_locked
    # Sub-tolerance residue stays in the curves as it is and the snapshot learns it (so the exact first pass
    # skips those rows next time); a refused locked value stays in the curves but never enters the snapshot.
    new_snapshot = np.where(changed & is_locked, before_rows, values)
    edited = flagged_regions(model, edit.any(axis=0))
    moved = [r for r in flagged_regions(model, written.any(axis=0)) if r not in edited]
    return LiveEdit(rows, values, written, new_snapshot, edited, moved, refused, int(is_edited.sum()))


# ----------------------------------------------------------------------------------------------------------
# Slider drags, refusals, the naturalness warning, reverting: the decisions live mode makes, without Blender

def dragged_sliders(values: np.ndarray, curve: np.ndarray, snapshot: np.ndarray, low: np.ndarray, high: np.ndarray,
                    locked_columns=(), tolerance: float = EDIT_TOLERANCE) -> tuple[np.ndarray, np.ndarray]:
    """Which sliders were dragged at a frame: ``values`` (K,) are the shape keys' values now, ``curve`` and
    ``snapshot`` (K,) what their curves play there and the snapshot's values, ``low``/``high`` (K,) the slider
    ranges. Returns ``(columns, locked)``: the dragged free columns (to key there) and the (K,) bool mask of locked
    sliders dragged (refused: never keyed).

    A value counts as dragged when it differs (beyond the tolerance) both from the curve and from the snapshot,
    each clamped to the slider range as Blender clamps the value: right after a curve edit the value may still
    be the old, not yet re-evaluated one, and that is no drag.
    """
    values = np.asarray(values, np.float64)
    dragged = (changed_values(np.clip(curve, low, high), values, tolerance)
               & changed_values(np.clip(snapshot, low, high), values, tolerance))
    locked = np.zeros_like(dragged)
    columns = np.asarray(locked_columns, int)
    locked[columns] = dragged[columns]
    dragged[columns] = False
    return np.flatnonzero(dragged), locked


def locked_columns(model, locked) -> np.ndarray:
    """Weight columns of the ``locked`` regions the model has."""
    rows = [model.region_components[r] for r in locked if r in model.region_components]
    return np.concatenate(rows) if rows else np.zeros(0, int)


def pending_refusals(model, snapshot: np.ndarray, current: np.ndarray, locked, locked_drag=None,
                     tolerance: float = EDIT_TOLERANCE) -> list:
    """Locked regions, in the model's order, whose curves still differ from the snapshot somewhere (a refused
    edit left as made), or whose slider was dragged (``locked_drag``, (K,) bool)."""
    refused = set()
    for region in locked:
        columns = model.region_components.get(region)
        if columns is None:
            continue
        a, b = snapshot[:, columns], current[:, columns]
        rows = np.flatnonzero((a != b).any(axis=1))
        if rows.size and changed_values(a[rows], b[rows], tolerance).any():
            refused.add(region)
    if locked_drag is not None and np.any(locked_drag):
        refused.update(flagged_regions(model, np.asarray(locked_drag, bool)))
    return [r for r in model.region_names if r in refused]


def with_drag(edit: LiveEdit, row: int, columns: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(written, values)`` of ``edit`` with slider values ``values`` dragged on ``columns`` at ``row`` (one of
    ``edit.rows``) keyed too, as auto-keying would key them."""
    written, merged = edit.written.copy(), edit.values.copy()
    position = int(np.searchsorted(edit.rows, row))
    if position >= edit.rows.size or edit.rows[position] != row:
        raise ValueError(f"the dragged frame (row {row}) is not among the edit's rows")
    written[position, columns] = True
    merged[position, columns] = values
    return written, merged


def naturalness_warning(model, before: np.ndarray, after: np.ndarray, frames: np.ndarray):
    """``(frame, distance)`` of the worst frame that an edit and its propagation take past the model's
    naturalness threshold, or further past it (``before``/``after`` (n, K) slider values on ``frames``), else
    None (also without a threshold)."""
    threshold = model.naturalness_threshold
    if threshold is None or len(frames) == 0:
        return None
    sigma = model.standard_deviations
    was = model.naturalness(np.asarray(before, np.float64) * sigma)
    now = model.naturalness(np.asarray(after, np.float64) * sigma)
    worse = np.where((now > threshold) & (now > was), now, -np.inf)
    worst = int(np.argmax(worse))
    return (float(frames[worst]), float(now[worst])) if np.isfinite(worse[worst]) else None


def revert_edit(model, snapshot: np.ndarray, current: np.ndarray, region: str,
                tolerance: float = EDIT_TOLERANCE) -> LiveEdit | None:
    """The edit that puts ``region``'s curves back to the snapshot where they differ from it (a refused edit
    reverted), nothing else changed; None when they already agree."""
    columns = model.region_components[region]
    differs = changed_values(snapshot[:, columns], current[:, columns], tolerance)
    rows = np.flatnonzero(differs.any(axis=1))
    if not rows.size:
        return None
    written = np.zeros((rows.size, model.n_components), bool)
    written[:, columns] = differs[rows]
    values = np.array(current[rows], dtype=np.float64)
    values[:, columns] = snapshot[rows][:, columns]
    return LiveEdit(rows, values, written, np.array(snapshot[rows], dtype=np.float64))
