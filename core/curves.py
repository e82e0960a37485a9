"""Animation curves in numpy: F-curve keys evaluated the way Blender evaluates them, and keys matched to frames.

Interpolation codes are Blender's ``Keyframe.interpolation`` enum values (:data:`CONSTANT`, :data:`LINEAR`,
:data:`BEZIER`; ``operators/blend_data/keys.py`` checks them against Blender's RNA at import).

Bézier segments: an F-curve segment from key (x0, y0) to key (x3, y3) with the first key's right handle (x1, y1) and
the second key's left handle (x2, y2) is a cubic Bézier in both x (time) and y (value). Blender first shortens a
handle that reaches past the neighbouring key in time, keeping its direction, so that x(t) never runs backwards; the
value at frame f is then y(t) where x(t) = f. Vectorised over any number of frames and segments; checked against
``FCurve.evaluate`` in the Blender tests.

Solving x(t) = f takes a bisection in general. Catmull-Rom control keys (:mod:`core.catmull_rom`) put both handles
a third of the segment in from its keys in time, which makes x(t) = x0 + t (x3 - x0) exactly: those segments
(handles at the thirds within :data:`THIRDS_TOLERANCE` of the span) take t = (f - x0) / (x3 - x0) directly.
"""

import numpy as np

# Bisection steps for x(t) = f: each halves the bracket, so 48 reach float64 resolution on [0, 1].
_BISECTION_STEPS = 48
# Newton steps for x(t) = f before bisection takes over (see _solve_time).
_NEWTON_STEPS = 6
# Handles this close to the thirds of their segment in time (a fraction of its span) count as exactly there: x(t)
# is then linear in t to within 0.44 x this fraction of the span (the largest of 3 s t (s d1 + t d2) for handle
# offsets d1, d2 with s = 1 - t), so t errs by under 5e-10: far below Blender's own float32 evaluation. The fitted
# keys' handles sit on whole frames (core.catmull_rom.KEY_STEP) and meet it exactly.
THIRDS_TOLERANCE = 1e-9


def corrected_handles(x0, x1, y1, x2, y2, x3, y0=None, y3=None):
    """Handles shortened so neither reaches past the other key in time, as Blender does: a handle whose time
    span exceeds the segment's is scaled toward its own key by segment / span. Returns (x1, y1, x2, y2).

    Each handle then lies within the segment in time, which keeps x(t) non-decreasing on [0, 1].
    """
    x0, x1, y1, x2, y2, x3 = (np.asarray(v, dtype=np.float64) for v in (x0, x1, y1, x2, y2, x3))
    y0 = np.zeros_like(x0) if y0 is None else np.asarray(y0, dtype=np.float64)
    y3 = np.zeros_like(x3) if y3 is None else np.asarray(y3, dtype=np.float64)
    segment = x3 - x0

    def scale(span):
        return np.where(span > segment, segment / np.where(span > 0, span, 1.0), 1.0)

    first, second = scale(np.abs(x1 - x0)), scale(np.abs(x3 - x2))
    return (x0 + first * (x1 - x0), y0 + first * (y1 - y0),
            x3 + second * (x2 - x3), y3 + second * (y2 - y3))


def _cubic(p0, p1, p2, p3, t):
    s = 1.0 - t
    return s * s * s * p0 + 3.0 * s * s * t * p1 + 3.0 * s * t * t * p2 + t * t * t * p3


def bezier_values(frames, x0, y0, x1, y1, x2, y2, x3, y3) -> np.ndarray:
    """Values at ``frames`` of Bézier segments given per frame (each argument broadcasts against ``frames``).
    Frames outside [x0, x3] clamp to the segment's ends."""
    frames = np.asarray(frames, dtype=np.float64)
    x1, y1, x2, y2 = corrected_handles(x0, x1, y1, x2, y2, x3, y0, y3)
    x0, y0, x1, y1, x2, y2, x3, y3 = (np.broadcast_to(np.asarray(v, dtype=np.float64), frames.shape)
                                      for v in (x0, y0, x1, y1, x2, y2, x3, y3))
    t = np.empty(frames.shape)
    thirds = thirds_handles(x0, x1, x2, x3)
    span = x3[thirds] - x0[thirds]
    t[thirds] = np.clip((frames[thirds] - x0[thirds]) / np.where(span > 0, span, 1.0), 0.0, 1.0)
    general = ~thirds
    if general.any():
        t[general] = _solve_time(frames[general], x0[general], x1[general], x2[general], x3[general])
    return _cubic(y0, y1, y2, y3, t)


def thirds_handles(x0, x1, x2, x3) -> np.ndarray:
    """Mask of segments whose handles sit at the thirds of the segment in time (within :data:`THIRDS_TOLERANCE`
    of its span), where x(t) is linear: ``x0 + t (x3 - x0)``."""
    x0, x1, x2, x3 = (np.asarray(v, dtype=np.float64) for v in (x0, x1, x2, x3))
    span = x3 - x0
    limit = THIRDS_TOLERANCE * np.abs(span)
    return ((np.abs(3.0 * (x1 - x0) - span) <= 3.0 * limit) & (np.abs(3.0 * (x3 - x2) - span) <= 3.0 * limit)
            & (span > 0))


def _solve_time(frames, x0, x1, x2, x3) -> np.ndarray:
    """t in [0, 1] with x(t) = frame (with corrected handles x(t) is non-decreasing on [0, 1]): Newton's method
    from the linear guess, kept inside a shrinking bracket (a step that would leave it bisects instead), which
    converges in a few steps on Catmull-Rom and Graph Editor handles; frames it has not settled within
    ``_NEWTON_STEPS`` finish by plain bisection."""
    span = x3 - x0
    t = np.clip((frames - x0) / np.where(span > 0, span, 1.0), 0.0, 1.0)
    low, high = np.zeros(frames.shape), np.ones(frames.shape)
    settle = 1e-12 * np.maximum(np.abs(span), 1.0)
    for _ in range(_NEWTON_STEPS):
        error = _cubic(x0, x1, x2, x3, t) - frames
        low = np.where(error < 0, t, low)
        high = np.where(error > 0, t, high)
        s = 1.0 - t
        slope = 3.0 * (s * s * (x1 - x0) + 2.0 * s * t * (x2 - x1) + t * t * (x3 - x2))
        newton = t - error / np.where(slope > 0, slope, 1.0)
        inside = (slope > 0) & (newton > low) & (newton < high)
        t = np.where(np.abs(error) <= settle, t, np.where(inside, newton, 0.5 * (low + high)))
    unsettled = np.abs(_cubic(x0, x1, x2, x3, t) - frames) > settle
    if unsettled.any():
        low, high = low[unsettled], high[unsettled]
        at, a, b, c, d = frames[unsettled], x0[unsettled], x1[unsettled], x2[unsettled], x3[unsettled]
        for _ in range(_BISECTION_STEPS):
            middle = 0.5 * (low + high)
            below = _cubic(a, b, c, d, middle) < at
            low = np.where(below, middle, low)
            high = np.where(below, high, middle)
        t[unsettled] = 0.5 * (low + high)
    return t


# Blender's Keyframe.interpolation enum values of the interpolations evaluated here.
CONSTANT, LINEAR, BEZIER = 0, 1, 2


def sort_keys(key_frames, *arrays):
    """Keys in increasing frame order (stable), with per-key ``arrays`` reordered alike; returns
    ``(order or None, key_frames, *arrays)`` where ``order`` is None when the keys were already sorted."""
    key_frames = np.asarray(key_frames, dtype=np.float64)
    if key_frames.size < 2 or not np.any(np.diff(key_frames) < 0):
        return (None, key_frames, *arrays)
    order = np.argsort(key_frames, kind="stable")
    return (order, key_frames[order], *(np.asarray(a)[order] for a in arrays))


# New keys within this many decimals of a frame replace the old key there (Blender stores frames as float32).
MERGE_DECIMALS = 4


def merge_keys(old_frames, old_values, old_codes, frames, values, codes):
    """Keys ``(frames, values, codes)`` merged into existing keys ``(old_frames, old_values, old_codes)``: a new key
    on the frame of an old key (to :data:`MERGE_DECIMALS` decimals) replaces it, every other old key stays; the
    result is sorted by frame (stable: on equal frames the old key first). Returns ``(frames, values, codes)``."""
    old_frames = np.asarray(old_frames, np.float64)
    frames = np.asarray(frames, np.float64)
    keep = ~np.isin(np.round(old_frames, MERGE_DECIMALS), np.round(frames, MERGE_DECIMALS))
    merged_frames = np.concatenate([old_frames[keep], frames])
    merged_values = np.concatenate([np.asarray(old_values, np.float64)[keep], np.asarray(values, np.float64)])
    merged_codes = np.concatenate([np.asarray(old_codes)[keep], np.asarray(codes)]).astype(np.asarray(codes).dtype)
    order = np.argsort(merged_frames, kind="stable")
    return merged_frames[order], merged_values[order], merged_codes[order]


def evaluate_keys(frames, key_frames, key_values, codes, handles=None) -> tuple[np.ndarray, np.ndarray]:
    """Values of a piecewise F-curve at ``frames``, and a mask of the frames this cannot evaluate.

    ``key_frames``, ``key_values`` and ``codes`` (interpolation codes) are per key, in any order. CONSTANT,
    LINEAR and BEZIER segments are evaluated as Blender does, with constant extrapolation before the first and
    after the last key. ``handles`` is a callable returning ``(right, left)`` (N, 2) key handles in the given key
    order; it is called only when a Bézier segment is sampled (reading handles costs time). Frames inside a
    segment of another interpolation (easing: sine, bounce, ...) that are not on a key come back flagged in the
    mask (their value is the linear one): the caller evaluates those with Blender. No keys: all NaN.
    """
    frames = np.asarray(frames, dtype=np.float64).ravel()
    key_frames = np.asarray(key_frames, dtype=np.float64).ravel()
    key_values = np.asarray(key_values, dtype=np.float64).ravel()
    codes = np.asarray(codes).ravel()
    if key_frames.size == 0:
        return np.full(frames.shape, np.nan), np.zeros(frames.shape, dtype=bool)
    order, key_frames, key_values, codes = sort_keys(key_frames, key_values, codes)
    out = np.interp(frames, key_frames, key_values)
    # Segment of each sample: key k <= frame < key k+1 (clamped to the ends, which extrapolate as constant).
    seg = np.searchsorted(key_frames, frames, side="right") - 1
    inside = (seg >= 0) & (seg < key_frames.size - 1)
    seg_codes = np.where(inside, codes[np.clip(seg, 0, key_frames.size - 1)], LINEAR)
    constant = inside & (seg_codes == CONSTANT)
    out[constant] = key_values[seg[constant]]
    bezier = inside & (seg_codes == BEZIER)
    if np.any(bezier):
        right, left = (np.asarray(h, dtype=np.float64) for h in handles())
        if order is not None:
            right, left = right[order], left[order]
        k = seg[bezier]
        out[bezier] = bezier_values(frames[bezier], key_frames[k], key_values[k], right[k, 0], right[k, 1],
                                    left[k + 1, 0], left[k + 1, 1], key_frames[k + 1], key_values[k + 1])
    other = inside & ~(constant | bezier | (seg_codes == LINEAR))
    if other.any():                                  # easing segments: rare, so the key-frame search only then
        other &= ~np.isin(frames, key_frames)
    return out, other


def values_on_frames(key_frames, key_values, frames, tolerance: float = 1e-3) -> np.ndarray:
    """Values of the keys sitting on ``frames`` (the nearest frame within ``tolerance``), NaN on frames without a
    key. This is how a take's gaps come back from its curves: a gap is a frame with no key."""
    frames = np.asarray(frames, dtype=np.float64).ravel()
    key_frames = np.asarray(key_frames, dtype=np.float64).ravel()
    key_values = np.asarray(key_values, dtype=np.float64).ravel()
    out = np.full(frames.shape, np.nan)
    if key_frames.size == 0 or frames.size == 0:
        return out
    if key_frames.size == frames.size and np.all(np.abs(key_frames - frames) <= tolerance):
        return key_values.copy()                # the common case: one key on every frame
    if frames.size > 1 and np.any(np.diff(frames) < 0):
        order = np.argsort(frames, kind="stable")
    else:
        order = np.arange(frames.size)
    sorted_frames = frames[order]
    pos = np.clip(np.searchsorted(sorted_frames, key_frames), 0, frames.size - 1)
    before = np.clip(pos - 1, 0, frames.size - 1)
    nearest = np.where(np.abs(sorted_frames[before] - key_frames) < np.abs(sorted_frames[pos] - key_frames),
                       before, pos)
    hit = np.abs(sorted_frames[nearest] - key_frames) <= tolerance
    out[order[nearest[hit]]] = key_values[hit]
    return out


def gap_codes(valid, code: int = LINEAR) -> np.ndarray:
    """Per-key interpolation codes (uint8) for the valid samples of one channel: ``code`` everywhere except on
    the last key before a gap, which is CONSTANT, so the curve holds that value across the gap instead of
    drawing a line through it."""
    valid = np.asarray(valid, dtype=bool)
    idx = np.flatnonzero(valid)
    codes = np.full(idx.size, code, dtype=np.uint8)
    if idx.size > 1:
        codes[:-1][np.diff(idx) > 1] = CONSTANT
    return codes


# ----------------------------------------------------------------------------------------------------------
# Comparing and merging key sets

def same_keys(old, new, in_old: slice, in_new: slice) -> np.ndarray:
    """Per key, whether two key shapes ``(co (N, 2), codes (N,), handles (N, 4))`` agree exactly on the keys
    ``in_old`` / ``in_new`` (slices of equal length): frame, value, interpolation and both handles."""
    return ((old[0][in_old] == new[0][in_new]).all(axis=1) & (old[1][in_old] == new[1][in_new])
            & (old[2][in_old] == new[2][in_new]).all(axis=1))


def differing_keys(old, new) -> tuple[int, int]:
    """``(first, last)``: the keys of key shape ``new`` from ``first`` to ``last`` differ from ``old`` (see
    :func:`same_keys`), those before and after are identical. Keys only removed between ``first - 1`` and
    ``first`` give ``last == first - 1``."""
    n_old, n_new = len(old[0]), len(new[0])
    n = min(n_old, n_new)
    head = same_keys(old, new, slice(0, n), slice(0, n))
    tail = same_keys(old, new, slice(n_old - n, None), slice(n_new - n, None))
    first = int(np.argmin(head)) if not head.all() else n
    same_tail = int(np.argmin(tail[::-1])) if not tail.all() else n
    return first, max(n_new - 1 - same_tail, first - 1)


def rewritten_span(old, new) -> tuple[float, float]:
    """Frames ``(low, high)`` outside which a curve rewritten from key shape ``old`` to ``new`` (see
    :func:`same_keys`; None: unknown) plays exactly as before: a segment depends only on its two keys (frame,
    value, interpolation, handles), so the keys identical from either end bound the change. ``(0, 0)``: nothing
    changed (an empty span); ``(-inf, inf)``: anything may have."""
    if old is None or len(old[0]) == 0 or len(new[0]) == 0:
        return -np.inf, np.inf
    n = min(len(old[0]), len(new[0]))
    head = same_keys(old, new, slice(0, n), slice(0, n))
    tail = same_keys(old, new, slice(len(old[0]) - n, None), slice(len(new[0]) - n, None))
    first = int(np.argmin(head)) if not head.all() else n        # keys [0, first) identical
    last = int(np.argmin(tail[::-1])) if not tail.all() else n   # the last ``last`` keys identical
    if first == n and last == n and len(old[0]) == len(new[0]):
        return 0.0, 0.0
    new_co = new[0]
    low = new_co[first - 1, 0] if first >= 1 else -np.inf
    high = new_co[len(new_co) - last, 0] if last >= 1 else np.inf
    return float(low), float(high)
