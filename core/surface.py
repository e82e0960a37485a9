"""Triangle meshes: validation, and exact nearest points on the surface (for binding and alignment)."""

from __future__ import annotations

import numpy as np


def check_mesh(vertices, triangles) -> tuple[np.ndarray, np.ndarray]:
    vertices = np.asarray(vertices, dtype=np.float64)
    triangles = np.asarray(triangles)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or vertices.shape[0] < 3:
        raise ValueError(f"mesh vertices must be (N >= 3, 3), got shape {vertices.shape}")
    if not np.isfinite(vertices).all():
        raise ValueError("mesh vertices hold NaN or infinite coordinates")
    if triangles.ndim != 2 or triangles.shape[1] != 3 or triangles.shape[0] == 0:
        raise ValueError(f"mesh triangles must be (T >= 1, 3), got shape {triangles.shape}: a mesh with no faces "
                         f"cannot be bound")
    if not np.issubdtype(triangles.dtype, np.integer):
        raise ValueError(f"mesh triangles must be integer vertex indices, got {triangles.dtype}")
    if triangles.min() < 0 or triangles.max() >= vertices.shape[0]:
        raise ValueError(f"mesh triangles index vertices outside 0..{vertices.shape[0] - 1}")
    return vertices, triangles.astype(np.int64)


def check_points(points, what: str) -> np.ndarray:
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or points.shape[0] == 0:
        raise ValueError(f"{what} must be (M >= 1, 3), got shape {points.shape}")
    if not np.isfinite(points).all():
        bad = np.flatnonzero(~np.isfinite(points).all(axis=1))
        raise ValueError(f"{what} hold NaN or infinite coordinates (rows {bad[:10].tolist()})")
    return points


def closest_points_on_triangles(points, a, b, c) -> tuple[np.ndarray, np.ndarray]:
    """Closest point of triangle (a[i], b[i], c[i]) to points[i], for arrays of equal length (Ericson's
    region test, vectorised). Returns (closest (P, 3), barycentric (P, 3))."""
    p = np.asarray(points, dtype=np.float64)
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = (ab * ap).sum(1), (ac * ap).sum(1)
    bp = p - b
    d3, d4 = (ab * bp).sum(1), (ac * bp).sum(1)
    cp = p - c
    d5, d6 = (ab * cp).sum(1), (ac * cp).sum(1)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    bary = np.zeros((p.shape[0], 3))
    done = np.zeros(p.shape[0], dtype=bool)

    def take(mask, u, v, w):
        mask = mask & ~done
        bary[mask] = np.stack([u[mask], v[mask], w[mask]], axis=1)
        done[mask] = True

    zero, one = np.zeros_like(d1), np.ones_like(d1)
    with np.errstate(divide="ignore", invalid="ignore"):
        take((d1 <= 0) & (d2 <= 0), one, zero, zero)                                  # vertex a
        take((d3 >= 0) & (d4 <= d3), zero, one, zero)                                 # vertex b
        take((d6 >= 0) & (d5 <= d6), zero, zero, one)                                 # vertex c
        t = d1 / (d1 - d3)
        take((vc <= 0) & (d1 >= 0) & (d3 <= 0), 1 - t, t, zero)                       # edge ab
        t = d2 / (d2 - d6)
        take((vb <= 0) & (d2 >= 0) & (d6 <= 0), 1 - t, zero, t)                       # edge ac
        t = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        take((va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0), zero, 1 - t, t)        # edge bc
        denominator = va + vb + vc
        v, w = vb / denominator, vc / denominator
        take(np.ones_like(done), 1 - v - w, v, w)                                     # interior
    bary = np.nan_to_num(bary, nan=1.0 / 3.0)
    closest = bary[:, :1] * a + bary[:, 1:2] * b + bary[:, 2:] * c
    return closest, bary


class SurfaceIndex:
    """Exact nearest points on a triangle mesh, for a few query points at a time (markers, ICP).

    A query's nearest vertex bounds its distance to the surface from above, so only triangles whose centroid
    lies within that bound plus the largest centroid-to-corner radius can hold the nearest point."""

    def __init__(self, vertices, triangles):
        from scipy.spatial import cKDTree

        self.vertices, self.triangles = check_mesh(vertices, triangles)
        corners = self.vertices[self.triangles]                       # (T, 3, 3)
        self.centroids = corners.mean(axis=1)
        self.radius = float(np.linalg.norm(corners - self.centroids[:, None], axis=2).max())
        normals = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
        self.normals = normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-300)
        used = np.unique(self.triangles)
        self._used = used
        self._vertex_tree = cKDTree(self.vertices[used])
        self._centroid_tree = cKDTree(self.centroids)

    def nearest(self, points) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(closest points (P, 3), triangle index (P,), barycentric (P, 3), distance (P,))."""
        points = check_points(points, "query points")
        bound, _ = self._vertex_tree.query(points)
        candidates = self._centroid_tree.query_ball_point(points, bound + self.radius + 1e-12)
        counts = np.array([len(c) for c in candidates])
        owner = np.repeat(np.arange(points.shape[0]), counts)
        flat = np.concatenate([np.asarray(c, dtype=np.int64) for c in candidates])
        tri = self.triangles[flat]
        closest, bary = closest_points_on_triangles(points[owner], self.vertices[tri[:, 0]],
                                                    self.vertices[tri[:, 1]], self.vertices[tri[:, 2]])
        distance = np.linalg.norm(closest - points[owner], axis=1)
        # The best candidate per query point: sort by (owner, distance) and keep each owner's first.
        order = np.lexsort((distance, owner))
        first = order[np.r_[0, np.flatnonzero(np.diff(owner[order])) + 1]]
        return closest[first], flat[first], bary[first], distance[first]


def uv_sphere(centre, radius, n_lat=14, n_lon=24):
    """A UV sphere (vertices, triangles), poles on the Z axis so the front pole faces the viewer."""
    theta = np.linspace(0, np.pi, n_lat + 1)[1:-1]
    phi = np.linspace(0, 2 * np.pi, n_lon, endpoint=False)
    t, p = np.meshgrid(theta, phi, indexing="ij")
    ring = np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], axis=-1).reshape(-1, 3)
    unit = np.vstack([[0, 0, 1.0], ring, [0, 0, -1.0]])
    faces = [[0, 1 + (j + 1) % n_lon, 1 + j] for j in range(n_lon)]
    for i in range(n_lat - 2):
        for j in range(n_lon):
            a, b = 1 + i * n_lon + j, 1 + i * n_lon + (j + 1) % n_lon
            faces += [[a, b, b + n_lon], [a, b + n_lon, a + n_lon]]
    last, bottom = 1 + (n_lat - 2) * n_lon, len(unit) - 1
    faces += [[bottom, last + j, last + (j + 1) % n_lon] for j in range(n_lon)]
    return unit, np.asarray(faces, dtype=np.int64)[:, [0, 2, 1]], np.asarray(centre, dtype=np.float64), radius


def largest_component(vertices, triangles) -> np.ndarray:
    """Indices of the triangles of the mesh's largest connected part (by triangle count): the skin of a face whose
    eyeballs and mouth cavity are separate parts."""
    import scipy.sparse as sparse
    from scipy.sparse.csgraph import connected_components

    vertices, triangles = check_mesh(vertices, triangles)
    n = len(vertices)
    edges = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]]])
    graph = sparse.coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n))
    _, label = connected_components(graph, directed=False)
    owner = label[triangles[:, 0]]
    return np.flatnonzero(owner == np.bincount(owner).argmax())
