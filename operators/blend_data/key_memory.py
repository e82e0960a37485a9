"""Live propagation's key access: zero-copy reads of an F-curve's keys straight from Blender's key array (the
change checks), and the key-by-key splice of a refitted span (:func:`splice_control_keys`).

``keyframe_points.foreach_get("co")`` costs about 37 ns a key (3.7 ms for one curve of 100,000 keys, so about
110 ms to read the 30 weight curves of a 100k-frame take on every update), because RNA copies each key's
``co`` one by one. A curve's keys are one C array of ``BezTriple`` structs, and ``keyframe_points[0].as_pointer()``
is its address: a numpy view of that memory compares all of a curve's keys with a cached copy in about 2.5 ns
a key, without copying them. Measured on bpy 5.0.1 (one curve of 100,000 keys): ``foreach_get`` of ``co``
3.7 ms, of ``select_control_point`` 3.6 ms, of ``interpolation`` 0.38 ms (no values in it), this view's
(frame, value) comparison 0.27 ms.

The memory is only ever read: every change to keys goes through RNA (``insert``, ``remove``, per-key
properties), so Blender's undo, handle updates and depsgraph tags see it. A view is valid only until the curve
changes: callers copy what they keep and take a new view on every update.

**Safety.** The layout (``BEZT``: three handle/key points, interpolation, handle types, easing, the easing
parameters; 72 bytes) is the same in the Blender versions tested (4.2 and 5.0). It is checked, not trusted:
the first view of a session is compared field by field with ``foreach_get`` of the same curve, and every view
checks the stride between two keys' addresses; any mismatch turns the views off for the session (:func:`records`
returns None and the callers read through ``foreach_get``, as before).
"""

from __future__ import annotations

import ctypes

import numpy as np

from ...core import catmull_rom, curves

BEZT = np.dtype({
    "names": ["handle_left", "co", "handle_right", "interpolation", "handle_left_type", "handle_right_type",
              "easing", "back", "amplitude", "period", "co_bits"],
    "formats": [("<f4", 2), ("<f4", 2), ("<f4", 2), "u1", "u1", "u1", "u1", "<f4", "<f4", "<f4", "<u8"],
    # vec[0] (left handle), vec[1] (the key), vec[2] (right handle) are 3 floats each (x, y, z unused); then
    # tilt, weight, radius, ipo, h1, h2, f1-f3 (selection), hide, easing, back, amplitude, period.
    "offsets": [0, 12, 24, 48, 49, 50, 55, 56, 60, 64, 12],
    "itemsize": 72})

_verified: bool | None = None          # None: not checked yet this session


def records(fcurve) -> np.ndarray | None:
    """A read-only structured view (``BEZT``) of ``fcurve``'s keys in Blender's memory, or None when views are
    off (layout check failed). ``co_bits`` holds a key's (frame, value) as one uint64: the same bits as a
    ``foreach_get("co")`` float32 buffer viewed as uint64. Valid until the curve next changes."""
    global _verified
    if _verified is False:
        return None
    points = fcurve.keyframe_points
    count = len(points)
    if count == 0:
        return np.zeros(0, BEZT)
    if count > 1 and points[1].as_pointer() - points[0].as_pointer() != BEZT.itemsize:
        _verified = False
        return None
    memory = (ctypes.c_char * (count * BEZT.itemsize)).from_address(points[0].as_pointer())
    view = np.frombuffer(memory, BEZT)
    view.flags.writeable = False
    if _verified is None:
        _verified = _matches_rna(fcurve, view)
        if not _verified:
            return None
    return view


def _matches_rna(fcurve, view: np.ndarray) -> bool:
    """Whether ``view`` holds exactly what RNA reports for the same keys (the layout check, once a session)."""
    points = fcurve.keyframe_points
    count = len(points)
    for name, field, dtype, width in (("co", "co", np.float32, 2), ("handle_left", "handle_left", np.float32, 2),
                                      ("handle_right", "handle_right", np.float32, 2),
                                      ("interpolation", "interpolation", np.uint8, 1),
                                      ("handle_left_type", "handle_left_type", np.uint8, 1),
                                      ("handle_right_type", "handle_right_type", np.uint8, 1),
                                      ("easing", "easing", np.uint8, 1)):
        buffer = np.empty(count * width, dtype)
        points.foreach_get(name, buffer)
        if not np.array_equal(buffer, np.ascontiguousarray(view[field]).ravel()):
            return False
    co = np.empty(2 * count, np.float32)
    points.foreach_get("co", co)
    return bool(np.array_equal(co.view(np.uint64), view["co_bits"]))


def words(view: np.ndarray) -> np.ndarray:
    """A :func:`records` view as its raw 64-bit words (9 a key, selection flags included): two curves whose words
    are equal play the same (the converse does not hold: selecting a key changes its words)."""
    return view.view(np.uint64) if len(view) else np.zeros(0, np.uint64)


def key_shape(view: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(co (N, 2) float64, interpolation codes (N,), handles (N, 4) float64: right xy, left xy)`` copied out of
    a :func:`records` view: the same as ``blend_data.read_key_shape`` gives, everything a curve's values depend
    on (easing segments aside, which Blender evaluates itself)."""
    co = view["co"].astype(np.float64)
    handles = np.hstack([view["handle_right"].astype(np.float64), view["handle_left"].astype(np.float64)])
    return co, view["interpolation"].copy(), handles


def matches_shape(view: np.ndarray, shape) -> bool:
    """Whether a :func:`records` view holds exactly the keys of ``shape`` (:func:`key_shape`), compared in place."""
    co, codes, handles = shape
    return (len(view) == len(co) and np.array_equal(view["co"], co) and np.array_equal(view["interpolation"], codes)
            and np.array_equal(view["handle_right"], handles[:, :2])
            and np.array_equal(view["handle_left"], handles[:, 2:]))


def sample_shape(fcurve, shape, frames) -> np.ndarray:
    """Values at ``frames`` of ``fcurve`` whose keys are ``shape`` (as :func:`key_shape` gives it, read this
    update): :func:`core.curves.evaluate_keys`, with Blender evaluating the frames of easing segments."""
    frames = np.asarray(frames, dtype=np.float64).ravel()
    co, codes, handles = shape
    if co.shape[0] == 0:
        return np.full(frames.shape, np.nan)
    if frames.size and co.shape[0] > 4:
        # Only the keys around the frames asked (keys are sorted): O(frames), not O(keys).
        first = max(int(np.searchsorted(co[:, 0], frames.min(), side="right")) - 2, 0)
        last = min(int(np.searchsorted(co[:, 0], frames.max(), side="left")) + 2, co.shape[0])
        co, codes, handles = co[first:last], codes[first:last], handles[first:last]
    out, blender_only = curves.evaluate_keys(frames, co[:, 0], co[:, 1], codes,
                                             handles=lambda: (handles[:, :2], handles[:, 2:]))
    for i in np.flatnonzero(blender_only):
        out[i] = fcurve.evaluate(float(frames[i]))
    return out


_FREE, _BEZIER = "FREE", "BEZIER"


def splice_control_keys(fcurve, old_shape, key_frames, key_values, parameterisation: str) -> tuple[float, float]:
    """Make ``fcurve`` (whose keys are ``old_shape``, :func:`key_shape`) hold the Catmull-Rom keys ``(key_frames,
    key_values)``, writing only what differs, through RNA, key by key: keys on frames no longer keyed are removed,
    new ones inserted (BEZIER, FREE handles, unselected), and a kept key whose handles change (the keys next to a
    rewritten span) gets the new handles with FREE types. Every other key keeps all it had: its interpolation (a
    CONSTANT hold stays CONSTANT), handle types, handles, easing, selection. Only the keys from the first to the
    last that differ are looked at (and their handles computed), so the work follows the span, not the curve.

    Returns the frames ``(low, high)`` outside which the curve plays exactly as before (``(0, 0)``: nothing
    changed; infinite on a side whose end key changed)."""
    old_co = np.asarray(old_shape[0], np.float64).astype(np.float32)
    new_co = np.column_stack([key_frames, key_values]).astype(np.float32)
    n_old, n_new = len(old_co), len(new_co)
    n = min(n_old, n_new)
    head = (old_co[:n, 0] == new_co[:n, 0]) & (old_co[:n, 1] == new_co[:n, 1])
    first = int(np.argmin(head)) if not head.all() else n
    tail = (old_co[n_old - n:, 0] == new_co[n_new - n:, 0]) & (old_co[n_old - n:, 1] == new_co[n_new - n:, 1])
    same_tail = min(int(np.argmin(tail[::-1])) if not tail.all() else n, n - first)
    if first == n_old == n_new:
        return 0.0, 0.0
    old_end, new_end = n_old - same_tail, n_new - same_tail        # the middles: [first, old_end), [first, new_end)
    old_middle, new_middle = old_co[first:old_end], new_co[first:new_end]
    in_new = _members(old_middle[:, 0], new_middle[:, 0])
    is_old = _members(new_middle[:, 0], old_middle[:, 0])
    points = fcurve.keyframe_points
    for index in (first + np.flatnonzero(~in_new))[::-1].tolist():
        points.remove(points[index], fast=True)
    for frame, value in new_middle[~is_old].tolist():
        points.insert(frame, value, options={'FAST'})
    if len(points) != n_new:
        raise ValueError(f"splice_control_keys: the curve holds {len(points)} keys, expected {n_new}")
    # Keys whose handles can change: the middle and one key either side; their handles need two more keys around.
    low, high = max(first - 1, 0), min(new_end, n_new - 1)
    lo, hi = max(low - 1, 0), min(high + 1, n_new - 1)
    left, right = catmull_rom.bezier_handles(new_co[lo:hi + 1, 0].astype(np.float64),
                                             new_co[lo:hi + 1, 1].astype(np.float64), parameterisation)
    left, right = left[low - lo:high - lo + 1].astype(np.float32), right[low - lo:high - lo + 1].astype(np.float32)
    # The old index of each key in [low, high] (-1: inserted).
    window = np.arange(low, high + 1)
    old_index = np.where(window < first, window, window - n_new + n_old)
    in_middle = (window >= first) & (window < new_end)
    middle_old = first + np.flatnonzero(in_new)                   # old indices of the kept middle keys, in order
    middle_rank = np.cumsum(is_old) - 1                           # per new middle key: its rank among kept ones
    position = window[in_middle] - first
    if middle_old.size:
        kept_rank = np.clip(middle_rank[position], 0, middle_old.size - 1)
        old_index[in_middle] = np.where(is_old[position], middle_old[kept_rank], -1)
    else:
        old_index[in_middle] = -1
    source = np.clip(old_index, 0, None)
    rewritten = (old_index < 0) | (old_co[source, 1] != new_co[window, 1])
    old_right, old_left = old_shape[2][source, :2].astype(np.float32), old_shape[2][source, 2:].astype(np.float32)
    differs = rewritten | (old_left != left).any(axis=1) | (old_right != right).any(axis=1)
    for i in np.flatnonzero(differs).tolist():
        j = int(window[i])
        point = points[j]
        if rewritten[i]:
            point.co = (float(new_co[j, 0]), float(new_co[j, 1]))
            point.interpolation = _BEZIER
            point.select_control_point = point.select_left_handle = point.select_right_handle = False
        point.handle_left_type = point.handle_right_type = _FREE
        point.handle_left = (float(left[i, 0]), float(left[i, 1]))
        point.handle_right = (float(right[i, 0]), float(right[i, 1]))
    # A segment depends on its two keys: the curve changed from the key before the first written one to the key
    # after the last (written keys at an end change the constant extrapolation beyond it too).
    low_frame = -np.inf if low == 0 else float(new_co[low - 1, 0])
    high_frame = np.inf if high == n_new - 1 else float(new_co[high + 1, 0])
    return low_frame, high_frame


def _members(values: np.ndarray, sorted_set: np.ndarray) -> np.ndarray:
    """``np.isin`` for a sorted ``sorted_set``, by binary search (no sort of either)."""
    if sorted_set.size == 0:
        return np.zeros(values.shape, bool)
    at = np.minimum(np.searchsorted(sorted_set, values), sorted_set.size - 1)
    return sorted_set[at] == values


def set_handles(fcurve, indices, handle_left, handle_right) -> None:
    """Give keys ``indices`` of ``fcurve`` FREE handles at ``handle_left`` / ``handle_right`` ((n, 2) each),
    key by key through RNA (for the few keys a move affects)."""
    points = fcurve.keyframe_points
    for index, left, right in zip(np.asarray(indices).tolist(), np.asarray(handle_left, np.float64).tolist(),
                                  np.asarray(handle_right, np.float64).tolist(), strict=True):
        point = points[index]
        point.handle_left_type = point.handle_right_type = _FREE
        point.handle_left = left
        point.handle_right = right
