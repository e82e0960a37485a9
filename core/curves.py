"""Animation curves in numpy: cubic Bézier segments evaluated the way Blender's F-curves evaluate them.

An F-curve segment from key (x0, y0) to key (x3, y3) with the first key's right handle (x1, y1) and the second
key's left handle (x2, y2) is a cubic Bézier in both x (time) and y (value). Blender first shortens a handle
that reaches past the neighbouring key in time, keeping its direction, so that x(t) never runs backwards; the
value at frame f is then y(t) where x(t) = f. Vectorised over any number of frames and segments; checked
against ``FCurve.evaluate`` in the Blender tests.
"""

from __future__ import annotations

import numpy as np

# Bisection steps for x(t) = f: each halves the bracket, so 48 reach float64 resolution on [0, 1].
_BISECTION_STEPS = 48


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
    x0, y0, x3, y3 = (np.broadcast_to(np.asarray(v, dtype=np.float64), frames.shape) for v in (x0, y0, x3, y3))
    low, high = np.zeros(frames.shape), np.ones(frames.shape)
    # With corrected handles x(t) is non-decreasing on [0, 1], so bisection finds t with x(t) = frame.
    for _ in range(_BISECTION_STEPS):
        middle = 0.5 * (low + high)
        below = _cubic(x0, x1, x2, x3, middle) < frames
        low = np.where(below, middle, low)
        high = np.where(below, high, middle)
    return _cubic(y0, y1, y2, y3, 0.5 * (low + high))
