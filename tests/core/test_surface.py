"""core.surface: exact nearest points on a triangle mesh."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from core import surface, synth


@pytest.fixture(scope="module")
def head():
    return synth.default_head()


@given(st.integers(0, 10_000))
def test_closest_point_on_a_triangle_beats_dense_sampling(seed):
    rng = np.random.default_rng(seed)
    a, b, c = rng.normal(size=(3, 3))
    p = rng.normal(size=3) * 2
    closest, bary = surface.closest_points_on_triangles(p[None], a[None], b[None], c[None])
    assert np.all(bary >= -1e-9) and abs(bary.sum() - 1) < 1e-9            # on the triangle
    u, v = np.meshgrid(np.linspace(0, 1, 201), np.linspace(0, 1, 201))
    inside = u + v <= 1
    samples = a + u[inside, None] * (b - a) + v[inside, None] * (c - a)
    assert np.linalg.norm(closest[0] - p) <= np.linalg.norm(samples - p, axis=1).min() + 1e-12


def test_surface_index_is_exact_against_brute_force(head):
    rng = np.random.default_rng(1)
    points = head.vertices[rng.choice(len(head.vertices), 40)] + rng.normal(0, 0.01, (40, 3))
    _, triangle, _, distance = surface.SurfaceIndex(head.vertices, head.triangles).nearest(points)
    tri = head.triangles
    for i, p in enumerate(points):
        brute, _ = surface.closest_points_on_triangles(np.repeat(p[None], len(tri), 0), head.vertices[tri[:, 0]],
                                                      head.vertices[tri[:, 1]], head.vertices[tri[:, 2]])
        assert distance[i] <= np.linalg.norm(brute - p, axis=1).min() + 1e-12


def test_largest_component_is_the_skin(head):
    skin = surface.largest_component(head.vertices, head.triangles)
    assert np.array_equal(skin, np.flatnonzero(head.parts[head.triangles[:, 0]] == 0))
