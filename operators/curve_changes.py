"""Which curves and frames changed since live mode's last update, for :func:`operators.propagation.sync_model`'s
incremental path, without reading the curves through RNA.

Every update compares each of the model's curves with its cached keys straight from Blender's memory
(:mod:`operators.blend_data.key_memory`: about 2.5 ns a key, no copy, against 37 ns a key for ``foreach_get``),
so an edit made any way is found on the update it causes: the Graph Editor, a slider, or a script setting keys
through RNA with nothing selected. Measured on bpy 5.0.1, 30 curves of 100,000 keys: ``foreach_get`` of every
``co`` about 110 ms; this comparison about 8 ms. The depsgraph update says only which action changed, not which
F-curve, and key selection costs as much to read as the keys: neither narrows it further.

* A per-frame curve's changed keys are its changed rows; a key count or key frame that changed sends the update
  down the full path (:func:`operators.snapshot.build_state`).
* A control-key curve is compared whole, in place. When it changed, a fitted curve's moved keys first get their
  Catmull-Rom handles back (the moved key and its neighbours, :func:`core.catmull_rom.handles_to_fix_between`),
  then only the frames between the first and last key that differ (:func:`core.curves.rewritten_span`) are
  resampled.
"""

import numpy as np

from ..core import catmull_rom, live_edits
from ..core import curves as key_curves
from . import blend_data, snapshot
from .control_curves import PARAMETERISATION

key_memory = blend_data.key_memory


def _shape_differs(a, b) -> bool:
    return any(x.shape != y.shape or not np.array_equal(x, y) for x, y in zip(a, b, strict=True))


def read_changes(state: snapshot.LiveState, model, key, fitted_columns: np.ndarray) -> np.ndarray | None:
    """Incremental path: rows whose curve values changed since the last update (``state.current`` updated), or
    None when a curve changed in a way only the full path handles (a key count or key frame changed on a per-frame
    curve, a curve appeared or lost its keys, a key dragged past another). ``fitted_columns``: the curves of fitted
    regions, whose moved keys get Catmull-Rom handles (see the module docstring)."""
    fcurves = blend_data.fcurve_collection(key)
    if fcurves is None:
        return None
    changed = []
    for k, path in enumerate(snapshot.curve_paths(model)):
        fcurve = fcurves.find(path)
        if state.dense[k] is not None:
            if fcurve is None or 2 * len(fcurve.keyframe_points) != state.dense[k].size:
                return None
            keys = _changed_dense_keys(state, k, fcurve)
            if keys is None:
                return None
            if keys.size:
                state.current[keys, k] = state.dense[k][2 * keys + 1]
                changed.append(keys)
        elif state.sparse[k] is not None:
            if fcurve is None or not len(fcurve.keyframe_points):
                return None
            rows = _changed_sparse_rows(state, k, fcurve, bool(np.isin(k, fitted_columns)))
            if rows is None:
                return None
            changed.append(rows)
        elif fcurve is not None and len(fcurve.keyframe_points):
            return None                                      # a curve appeared
    return np.unique(np.concatenate(changed)) if changed else np.zeros(0, int)


def _changed_dense_keys(state: snapshot.LiveState, k: int, fcurve) -> np.ndarray | None:
    """Keys of per-frame curve ``k`` whose value changed (its cached ``co`` buffer updated), None if one moved in
    time."""
    view = key_memory.records(fcurve)
    if view is None:                                         # no memory view: read through RNA as before
        buffer = blend_data.read_co_into(fcurve, state.spare[k])
        keys = live_edits.changed_keys(state.dense[k], buffer)
        if keys is not None and keys.size:
            state.dense[k], state.spare[k] = buffer, state.dense[k]
        return keys
    keys = np.flatnonzero(view["co_bits"] != state.dense[k].view(np.uint64))
    if keys.size:
        co = view["co"][keys]
        cached = state.dense[k].reshape(-1, 2)
        if np.any(co[:, 0] != cached[keys, 0]):
            return None
        cached[keys, 1] = co[:, 1]
    return keys


def read_shape(fcurve) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    view = key_memory.records(fcurve)
    return blend_data.read_key_shape(fcurve) if view is None else key_memory.key_shape(view)


def _changed_sparse_rows(state: snapshot.LiveState, k: int, fcurve, fitted: bool) -> np.ndarray | None:
    """Rows where control-key curve ``k`` now plays differently (caches updated); for a fitted curve, moved keys
    get their Catmull-Rom handles first."""
    old, view = state.sparse[k], key_memory.records(fcurve)
    if view is not None:
        words, cached = key_memory.words(view), state.sparse_words.get(k)
        if cached is not None and cached.shape == words.shape and np.array_equal(cached, words):
            return np.zeros(0, int)                          # the same bytes as last time: nothing copied
        if key_memory.matches_shape(view, old):              # e.g. only a key's selection changed
            state.sparse_words[k] = words.copy()
            return np.zeros(0, int)
    shape = blend_data.read_key_shape(fcurve) if view is None else key_memory.key_shape(view)
    if not _shape_differs(shape, old):
        return np.zeros(0, int)
    if np.any(np.diff(shape[0][:, 0]) <= 0):
        blend_data.sort_keys(fcurve)                         # a key dragged past another: sort, start over
        return None
    if fitted:
        first, last = key_curves.differing_keys(old, shape)
        stale, left, right = catmull_rom.handles_to_fix_between(shape[0][:, 0], shape[0][:, 1], shape[2][:, 2:],
                                                                shape[2][:, :2], first, last,
                                                                PARAMETERISATION)
        stale = np.union1d(stale, _not_free(fcurve, shape, first, last))
        if stale.size:
            _, left, right = catmull_rom.handles_to_fix_between(shape[0][:, 0], shape[0][:, 1], shape[2][:, 2:],
                                                                shape[2][:, :2], first, last,
                                                                PARAMETERISATION, tolerance=-1.0)
            lo = max(first - 1, 0)
            key_memory.set_handles(fcurve, stale, left[stale - lo], right[stale - lo])
            shape = read_shape(fcurve)
    low, high = key_curves.rewritten_span(old, shape)
    window = np.arange(np.searchsorted(state.frames, low, side="left"),
                       np.searchsorted(state.frames, high, side="right"))
    values = key_memory.sample_shape(fcurve, shape, state.frames[window])
    rows = window[values != state.current[window, k]]
    state.current[rows, k] = values[values != state.current[window, k]]
    remember_shape(state, k, fcurve, shape)
    return rows


def remember_shape(state: snapshot.LiveState, k: int, fcurve, shape) -> None:
    """Cache ``shape`` as control-key curve ``k``'s keys, and the bytes of its key array for the next quick
    comparison (dropped when the memory view is off)."""
    state.sparse[k] = shape
    view = key_memory.records(fcurve)
    if view is None:
        state.sparse_words.pop(k, None)
    else:
        state.sparse_words[k] = key_memory.words(view).copy()


def _not_free(fcurve, shape, first: int, last: int) -> np.ndarray:
    """Keys ``first - 1``..``last + 1`` whose handles are not FREE (a key inserted by a slider drag: Blender would
    recalculate its handles)."""
    view = key_memory.records(fcurve)
    lo, hi = max(first - 1, 0), min(last + 1, len(shape[0]) - 1)
    free = blend_data.handle_type_code("FREE")
    if view is None:
        left, right = blend_data.read_fcurve_handle_types(fcurve)
    else:
        left, right = view["handle_left_type"], view["handle_right_type"]
    index = np.arange(lo, hi + 1)
    return index[(left[index] != free) | (right[index] != free)]
