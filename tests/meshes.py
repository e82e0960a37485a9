"""Smooth stand-in meshes placed over a marker cloud (tests/core/test_align.py, tests/blender/test_bind_ops.py):
what an animator places over the markers before binding. Each returns (vertices, triangles) in the markers' space."""

import numpy as np
import pytest

from core import align, axes, surface
from testdata import SHARED_DATA


def sphere_over(markers):
    """A UV sphere around the markers' centroid, its radius their cloud's RMS radius."""
    unit, triangles, _, _ = surface.uv_sphere((0, 0, 0), 1.0, 24, 48)
    return markers.mean(0) + align.cloud_size(markers) * unit, triangles


def cylinder_over(markers):
    """An upright cylinder (Z axis) of the markers' size, its front through their mean depth (a head's stand-in)."""
    size = align.cloud_size(markers)
    theta, height = np.meshgrid(np.linspace(0, 2 * np.pi, 64, endpoint=False), np.linspace(-1.5, 1.5, 30))
    vertices = np.stack([size * np.cos(theta), size * np.sin(theta), size * height], -1).reshape(-1, 3)
    quads = [(i * 64 + j, i * 64 + (j + 1) % 64) for i in range(29) for j in range(64)]
    triangles = np.array([t for a, b in quads for t in ((a, b, b + 64), (a, b + 64, a + 64))])
    return vertices + markers.mean(0) + np.array([0.0, size, 0.0]), triangles


def mediapipe_over(markers):
    """The MediaPipe face (Y up, facing +Z, about cm) turned to face -Y and scaled to the markers' size."""
    path = SHARED_DATA / "mediapipe_face" / "canonical_face_model.obj"
    if not path.exists():
        pytest.skip(f"shared data not found: {path}")
    vertices, faces = [], []
    for line in path.read_text().splitlines():
        if line.startswith("v "):
            vertices.append([float(v) for v in line.split()[1:4]])
        elif line.startswith("f "):
            faces.append([int(v.split("/")[0]) - 1 for v in line.split()[1:4]])
    vertices = axes.to_blender(np.array(vertices))
    vertices = (vertices - vertices.mean(0)) * (align.cloud_size(markers) / align.cloud_size(vertices))
    # Its front over the markers' front: the same depth of the front-most points.
    shift = markers.mean(0) - vertices.mean(0)
    shift[1] = markers[:, 1].min() - vertices[:, 1].min()
    return vertices + shift, np.array(faces)
