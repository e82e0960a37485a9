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
    """t in [0, 1] with x(t) = frame, by bisection (with corrected handles x(t) is non-decreasing on [0, 1])."""
    low, high = np.zeros(frames.shape), np.ones(frames.shape)
    for _ in range(_BISECTION_STEPS):
        middle = 0.5 * (low + high)
        below = _cubic(x0, x1, x2, x3, middle) < frames
        low = np.where(below, middle, low)
        high = np.where(below, high, middle)
    return 0.5 * (low + high)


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
