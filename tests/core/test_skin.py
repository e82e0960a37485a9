"""The Delaunay skin over the markers' frontal projection."""

import numpy as np

from core.skin import frontal_triangles
from core.synth import demo_take


def test_demo_face_skin_faces_forward_and_spans_the_face():
    take = demo_take(seconds=0.5, rate=60.0)
    modelled = [take.labels.index(m) for members in take.regions.values() for m in members]
    points = take.positions[:, modelled].mean(axis=0)
    labels = [take.labels[i] for i in modelled]
    triangles = frontal_triangles(points, labels, up=(0, 1, 0), forward=(0, 0, 1))
    assert triangles.dtype == np.int32 and triangles.shape[1] == 3 and len(triangles) > len(points)
    a, b, c = (points[triangles[:, i]] for i in range(3))
    assert (np.cross(b - a, c - a)[:, 2] > 0).all()                      # wound toward the viewer (+Z)
    assert len(np.unique(triangles)) >= 0.95 * len(points)               # nearly every marker is skinned
    longest = np.max([np.linalg.norm(a - b, axis=1), np.linalg.norm(b - c, axis=1),
                      np.linalg.norm(c - a, axis=1)], axis=0)
    assert longest.max() <= 3.0 * np.median(longest) + 1e-12


def test_degenerate_input_gives_no_triangles():
    assert frontal_triangles(np.zeros((2, 3)), ["a", "b"]).shape == (0, 3)
    line = np.stack([np.linspace(0, 1, 5), np.zeros(5), np.zeros(5)], axis=1)
    assert frontal_triangles(line, list("abcde")).shape == (0, 3)
