"""Binding a face mesh to markers: one precomputed linear map from marker motion to vertex motion.

Binding (:func:`bind`) projects every marker onto the mesh surface (its *anchor*, a point inside a triangle) and
builds one matrix ``weights`` (n_vertices × n_markers) such that, for any marker displacement ``D`` (M, 3)::

    vertex displacement = weights @ D

so a model blendshape (a marker displacement) maps to exactly one mesh shape-key delta.

Two methods, both linear in the marker motion:

- ``"biharmonic"`` (default): the smoothest displacement field on the mesh (cotangent bi-Laplacian energy) that
  follows the anchors (soft constraints, weight 10⁴ relative to the energy) and is zero beyond the falloff
  radius. It lives on the mesh's own connectivity, so a mouth slit separates the lips exactly, and it decays
  smoothly to the still region (no crease). On the ICT face with 41 AnimFace-style virtual markers it halves
  the jaw-open error of the geodesic RBF (tests/core/test_bind.py, bench/bench_preview.py).
- ``"rbf"``: scipy's ``RBFInterpolator`` (thin-plate spline plus an affine term). With ``metric="geodesic"``
  it runs in a landmark-MDS embedding of the edge-graph geodesic distances (:func:`geodesic_embedding`), so
  it also sees the slit; ``metric="euclidean"`` is the textbook baseline, which drags the lips together.

Falloff: the geodesic (Dijkstra) distance from the nearest anchor takes the motion to zero beyond
``FALLOFF_OUTER`` marker spacings: the back of the head and the ears stay still, and parts the markers cannot
reach along the surface (eyeballs, a mouth cavity: other connected components) never move.

Putting the markers on the mesh first (the similarity transform) is ``core.align``; the nearest surface points are
``core.surface``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from .surface import SurfaceIndex, check_mesh, check_points

METHODS = ("biharmonic", "rbf")
KERNELS = ("thin_plate", "linear", "cubic")
METRICS = ("geodesic", "euclidean")
# Falloff radii, in multiples of the median distance between an anchor and its nearest other anchor: full
# motion within FALLOFF_INNER of a marker, none beyond FALLOFF_OUTER (smoothstep in between).
FALLOFF_INNER = 1.5
FALLOFF_OUTER = 4.0
# Anchor-to-anchor distances below this fraction of the marker spacing make the kernel system near singular:
# such markers are refused as duplicates.
MIN_ANCHOR_SEPARATION = 1e-3
# Dimensions of the geodesic embedding the RBF runs in.
EMBEDDING_DIMENSIONS = 3
# Weight of the biharmonic method's marker constraints relative to the mean diagonal of the energy: large enough
# that anchors follow their markers to ~1e-4 of the motion, small enough to keep the factorisation well posed.
CONSTRAINT_WEIGHT = 1e4
# Smallest cotangent weight kept: obtuse triangles give negative cotangents, which can make the energy indefinite.
MIN_COTANGENT = 1e-6


# ==========================================================================================================
# Geodesic distances on the edge graph

def edge_graph(vertices, triangles):
    """Symmetric sparse (N, N) graph of the mesh's edges weighted by their length."""
    import scipy.sparse as sparse

    vertices, triangles = check_mesh(vertices, triangles)
    edges = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    edges = np.unique(np.sort(edges, axis=1), axis=0)
    length = np.linalg.norm(vertices[edges[:, 0]] - vertices[edges[:, 1]], axis=1)
    n = vertices.shape[0]
    graph = sparse.coo_matrix((length, (edges[:, 0], edges[:, 1])), shape=(n, n))
    return (graph + graph.T).tocsr()


def surface_point_distances(vertices, triangles, triangle_index, points) -> tuple[np.ndarray, np.ndarray]:
    """Geodesic (edge-graph) distances from surface points (each inside triangle ``triangle_index``) to every
    vertex (M, N) and to each other (M, M). Vertices the points cannot reach along the surface get ``inf``."""
    import scipy.sparse as sparse
    from scipy.sparse.csgraph import dijkstra

    vertices, triangles = check_mesh(vertices, triangles)
    n, m = vertices.shape[0], len(points)
    graph = edge_graph(vertices, triangles).tocoo()
    corners = triangles[np.asarray(triangle_index)]                                  # (M, 3)
    # Each point is an extra node joined to its triangle's corners (a tiny positive length keeps a point on a
    # vertex connected: csgraph treats explicit zeros as no edge).
    spoke = np.maximum(np.linalg.norm(vertices[corners] - np.asarray(points)[:, None], axis=2), 1e-12)
    rows = np.concatenate([graph.row, np.repeat(n + np.arange(m), 3)])
    cols = np.concatenate([graph.col, corners.ravel()])
    data = np.concatenate([graph.data, spoke.ravel()])
    augmented = sparse.coo_matrix((data, (rows, cols)), shape=(n + m, n + m)).tocsr()
    distances = dijkstra(augmented, directed=False, indices=n + np.arange(m))
    return distances[:, :n], distances[:, n:]


# ==========================================================================================================
# The radial-basis map

_SCIPY_KERNEL = {"thin_plate": "thin_plate_spline", "linear": "linear", "cubic": "cubic"}


def geodesic_embedding(between, to_vertices, dimensions: int = EMBEDDING_DIMENSIONS):
    """Coordinates in which straight-line distance approximates geodesic distance (landmark MDS, de Silva &
    Tenenbaum 2004): classical MDS of the anchors' geodesic distances ``between`` (M, M), then every vertex placed
    from its distances ``to_vertices`` (M, N) to the anchors. Returns (anchor coordinates (M, d), vertex
    coordinates (N, d)); anchors land exactly on their own MDS coordinates.

    An RBF over these coordinates is a genuine Euclidean RBF (well posed, unlike one fed raw geodesic
    distances, whose kernel matrix is not conditionally positive definite), yet it sees the mesh's cuts."""
    squared = np.asarray(between, dtype=np.float64) ** 2
    m = squared.shape[0]
    centring = np.eye(m) - 1.0 / m
    gram = -0.5 * centring @ squared @ centring
    values, vectors = np.linalg.eigh(gram)
    order = np.argsort(values)[::-1][:dimensions]
    values, vectors = values[order], vectors[:, order]
    keep = values > 1e-12 * max(values[0], 1e-300)
    values, vectors = values[keep], vectors[:, keep]
    anchor_coordinates = vectors * np.sqrt(values)
    mean_squared = squared.mean(axis=0)                                          # (M,)
    vertex_squared = np.where(np.isfinite(to_vertices), to_vertices, 0.0) ** 2     # (M, N)
    vertex_coordinates = 0.5 * ((mean_squared[:, None] - vertex_squared).T @ vectors) / np.sqrt(values)
    return anchor_coordinates, vertex_coordinates


def _smoothstep_falloff(distance: np.ndarray, inner: float, outer: float) -> np.ndarray:
    """1 within ``inner``, 0 beyond ``outer`` (and where unreachable), a C1 smoothstep in between."""
    t = np.clip((outer - np.where(np.isfinite(distance), distance, np.inf)) / max(outer - inner, 1e-300), 0, 1)
    return t * t * (3 - 2 * t)


def cotangent_laplacian(vertices, triangles):
    """(L, areas): the cotangent Laplacian (N, N), symmetric positive semi-definite, and each vertex's
    barycentric area (a third of its triangles' areas; tiny for vertices in no triangle)."""
    import scipy.sparse as sparse

    vertices, triangles = check_mesh(vertices, triangles)
    a, b, c = (vertices[triangles[:, i]] for i in range(3))

    def cotangent(p, q, r):                                   # of the angle at p
        u, w = q - p, r - p
        return (u * w).sum(axis=1) / np.maximum(np.linalg.norm(np.cross(u, w), axis=1), 1e-300)

    weight = 0.5 * np.concatenate([cotangent(a, b, c), cotangent(b, c, a), cotangent(c, a, b)])
    rows = np.concatenate([triangles[:, 1], triangles[:, 2], triangles[:, 0]])
    cols = np.concatenate([triangles[:, 2], triangles[:, 0], triangles[:, 1]])
    n = vertices.shape[0]
    adjacency = sparse.coo_matrix((np.maximum(weight, MIN_COTANGENT), (rows, cols)), shape=(n, n))
    adjacency = (adjacency + adjacency.T).tocsr()
    laplacian = sparse.diags(np.asarray(adjacency.sum(axis=1)).ravel()) - adjacency
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    areas = np.bincount(triangles.ravel(), np.repeat(area / 3.0, 3), minlength=n)
    return laplacian.tocsr(), np.maximum(areas, 1e-12 * max(areas.max(), 1e-300))


@dataclass
class Binding:
    """A mesh bound to markers. ``deform(D)`` = ``weights @ D`` for marker displacements ``D`` (..., M, 3).

    ``anchors`` are the markers' nearest surface points (``projection_distance`` how far each marker was from
    the surface, in triangle ``anchor_triangles`` at ``anchor_barycentric``), ``falloff`` (N,) the smooth
    fraction of motion allowed per vertex (0 beyond the outer radius), ``spacing`` the median geodesic distance
    from an anchor to its nearest other anchor (the falloff's unit)."""

    weights: np.ndarray
    anchors: np.ndarray
    anchor_triangles: np.ndarray
    anchor_barycentric: np.ndarray
    projection_distance: np.ndarray
    falloff: np.ndarray
    spacing: float
    method: str
    vertex_distances: np.ndarray = field(repr=False, default=None)   # (M, N) anchor → vertex geodesic distances
    triangles: np.ndarray = field(repr=False, default=None)

    @property
    def n_vertices(self) -> int:
        return self.weights.shape[0]

    @property
    def n_markers(self) -> int:
        return self.weights.shape[1]

    @property
    def moving(self) -> np.ndarray:
        """(N,) bool: vertices any marker can move."""
        return np.abs(self.weights).max(axis=1) > 0

    def deform(self, displacements) -> np.ndarray:
        """Vertex displacements (..., N, 3) for marker displacements (..., M, 3)."""
        displacements = np.asarray(displacements, dtype=np.float64)
        if displacements.shape[-2:] != (self.n_markers, 3):
            raise ValueError(f"marker displacements must end in ({self.n_markers}, 3), got {displacements.shape}")
        return np.einsum("nm,...mj->...nj", self.weights, displacements)

    def anchor_error(self) -> float:
        """Largest deviation of an anchor's interpolated motion from its own marker's (and leak of the other
        markers'), per unit marker motion: 0 for exact interpolation."""
        corners = self.weights[self.triangles[self.anchor_triangles]]                  # (M, 3, M)
        at_anchors = np.einsum("mk,mkj->mj", self.anchor_barycentric, corners)
        return float(np.abs(at_anchors - np.eye(self.n_markers)).max())

    def nearest_anchor(self) -> np.ndarray:
        """(N,) index of each vertex's nearest anchor along the surface (-1 where none is reachable)."""
        nearest = self.vertex_distances.argmin(axis=0)
        return np.where(np.isfinite(self.vertex_distances.min(axis=0)), nearest, -1)


def bind(vertices, triangles, markers, *, method: str = "biharmonic",
         falloff: tuple[float, float] = (FALLOFF_INNER, FALLOFF_OUTER), kernel: str = "thin_plate",
         metric: str = "geodesic", dimensions: int = EMBEDDING_DIMENSIONS, surface=None) -> Binding:
    """Bind mesh (``vertices`` (N, 3), ``triangles`` (T, 3)) to ``markers`` (M, 3), given in the mesh's space.

    ``method``: ``"biharmonic"`` or ``"rbf"`` (see the module doc). ``falloff``: (inner, outer) radii in marker
    spacings: the biharmonic field is held at zero beyond ``outer``; the RBF is multiplied by a smoothstep from 1
    at ``inner`` to 0 at ``outer``. RBF only: ``kernel`` (``"thin_plate"``, ``"linear"``, ``"cubic"``; with an
    affine term), ``metric`` (``"geodesic"``: in the geodesic embedding of ``dimensions``; ``"euclidean"``).
    ``surface``: indices of the triangles markers may be projected onto (e.g. the skin, so that a marker near an
    eye opening never anchors on the eyeball); all triangles when None. The whole mesh still deforms.
    Raises ValueError naming the problem (no faces, NaN, markers on disconnected parts, duplicated markers).
    """
    vertices, triangles = check_mesh(vertices, triangles)
    markers = check_points(markers, "markers")
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; choose one of {METHODS}")
    if kernel not in KERNELS:
        raise ValueError(f"unknown kernel {kernel!r}; choose one of {KERNELS}")
    if metric not in METRICS:
        raise ValueError(f"unknown metric {metric!r}; choose one of {METRICS}")
    inner, outer = falloff
    if not 0 <= inner < outer:
        raise ValueError(f"falloff must be (inner, outer) with 0 <= inner < outer, got {falloff!r}")
    m = markers.shape[0]
    if m < 4:
        raise ValueError(f"binding needs at least 4 markers, got {m}")

    if surface is None:
        anchors, anchor_triangles, barycentric, projection = SurfaceIndex(vertices, triangles).nearest(markers)
    else:
        surface = np.asarray(surface, dtype=np.int64)
        if surface.ndim != 1 or surface.size == 0 or surface.min() < 0 or surface.max() >= len(triangles):
            raise ValueError(f"surface must index triangles in 0..{len(triangles) - 1}")
        anchors, local, barycentric, projection = SurfaceIndex(vertices, triangles[surface]).nearest(markers)
        anchor_triangles = surface[local]
    to_vertices, between = surface_point_distances(vertices, triangles, anchor_triangles, anchors)
    between = 0.5 * (between + between.T)
    if not np.isfinite(between).all():
        apart = np.argwhere(~np.isfinite(between))[0]
        raise ValueError(f"markers {apart[0]} and {apart[1]} project onto disconnected parts of the mesh; bind "
                         f"to one connected skin (align the markers first)")
    off_diagonal = between + np.diag(np.full(m, np.inf))
    nearest_other = off_diagonal.min(axis=1)
    spacing = float(np.median(nearest_other))
    if not spacing > 0:
        raise ValueError("the markers' anchors coincide on the mesh; align the markers to the mesh first")
    straight = np.linalg.norm(anchors[:, None] - anchors[None], axis=2) + np.diag(np.full(m, np.inf))
    if straight.min() < MIN_ANCHOR_SEPARATION * spacing:
        i, j = np.unravel_index(int(np.argmin(straight)), straight.shape)
        raise ValueError(f"markers {i} and {j} project onto the same surface point; they cannot move apart")

    nearest_distance = to_vertices.min(axis=0)
    keep = _smoothstep_falloff(nearest_distance, inner * spacing, outer * spacing)
    if method == "biharmonic":
        weights = _biharmonic_weights(vertices, triangles, anchor_triangles, barycentric,
                                      free=nearest_distance < outer * spacing)
    else:
        weights = _rbf_weights(vertices, anchors, to_vertices, between, kernel, metric, dimensions) * keep[:, None]
    binding = Binding(weights=weights, anchors=anchors, anchor_triangles=anchor_triangles,
                      anchor_barycentric=barycentric, projection_distance=projection, falloff=keep,
                      spacing=spacing, method=method, vertex_distances=to_vertices, triangles=triangles)
    return binding


def _biharmonic_weights(vertices, triangles, anchor_triangles, barycentric, free) -> np.ndarray:
    """(N, M): minimise xᵀ L A⁻¹ L x + w‖B x − d‖² over the free vertices (the others held at 0), for each unit
    marker motion d; B samples the field at the anchors (barycentric rows)."""
    import scipy.sparse as sparse
    from scipy.sparse.linalg import splu

    n, m = vertices.shape[0], len(anchor_triangles)
    laplacian, areas = cotangent_laplacian(vertices, triangles)
    energy = (laplacian @ sparse.diags(1.0 / areas) @ laplacian).tocsr()
    sampling = sparse.coo_matrix((barycentric.ravel(), (np.repeat(np.arange(m), 3),
                                                        triangles[anchor_triangles].ravel())), shape=(m, n)).tocsr()
    free_index = np.flatnonzero(free)
    energy_free = energy[free_index][:, free_index]
    sampling_free = sampling[:, free_index]
    weight = CONSTRAINT_WEIGHT * float(np.abs(energy_free.diagonal()).mean())
    system = (energy_free + weight * (sampling_free.T @ sampling_free)).tocsc()
    try:
        factor = splu(system)
    except RuntimeError as error:
        raise ValueError(f"the mesh's deformation system is singular ({error}); check for degenerate triangles"
                         ) from error
    weights = np.zeros((n, m))
    weights[free_index] = factor.solve(weight * sampling_free.T.toarray())
    return weights


def _rbf_weights(vertices, anchors, to_vertices, between, kernel, metric, dimensions) -> np.ndarray:
    from scipy.interpolate import RBFInterpolator

    if metric == "geodesic":
        anchor_coordinates, vertex_coordinates = geodesic_embedding(between, to_vertices, dimensions)
    else:
        anchor_coordinates, vertex_coordinates = anchors, vertices
    m = anchors.shape[0]
    reachable = np.isfinite(to_vertices).all(axis=0)
    try:
        interpolator = RBFInterpolator(anchor_coordinates, np.eye(m), kernel=_SCIPY_KERNEL[kernel], degree=1)
    except (np.linalg.LinAlgError, ValueError) as error:
        raise ValueError(f"the marker layout makes the interpolation singular ({error}); markers may be "
                         f"duplicated, or coplanar") from error
    weights = np.zeros((vertices.shape[0], m))
    weights[reachable] = interpolator(vertex_coordinates[reachable])
    return weights


def shape_key_deltas(binding: Binding, basis, scales=None, rotation=None) -> np.ndarray:
    """(K, N, 3) vertex deltas of blendshapes ``basis`` (K, 3·M) (marker-major xyz, the model's layout), each
    times ``scales[k]`` (e.g. σ_k), in mesh space when the markers were mapped there by ``rotation`` (and a
    scale folded into ``scales``). Exactly ``binding.deform`` of each blendshape."""
    basis = np.asarray(basis, dtype=np.float64)
    k = basis.shape[0]
    displacements = basis.reshape(k, -1, 3)
    if scales is not None:
        displacements = displacements * np.asarray(scales, dtype=np.float64).reshape(k, 1, 1)
    if rotation is not None:
        displacements = displacements @ np.asarray(rotation, dtype=np.float64).T
    return binding.deform(displacements)


def region_leakage(binding: Binding, labels: Sequence[str], regions: Mapping[str, Sequence[str]],
                   source: str = "upper_lip", target: str = "lower_lip") -> float:
    """How much moving ``source``'s markers drags the vertices nearest (along the surface) to ``target``'s.

    Every ``source`` marker moves by one unit (the same vector), the other markers stay; returns the mean
    displacement of the vertices whose nearest anchor is a ``target`` marker. 0: no leakage; 1: they move as
    much as the source."""
    index = {label: i for i, label in enumerate(labels)}
    missing = [label for label in list(regions.get(source, ())) + list(regions.get(target, ()))
               if label not in index]
    if missing or not regions.get(source) or not regions.get(target):
        raise ValueError(f"regions {source!r} and {target!r} need markers among the labels (missing {missing})")
    displacement = np.zeros((binding.n_markers, 3))
    displacement[[index[label] for label in regions[source]], 1] = 1.0
    moved = np.linalg.norm(binding.deform(displacement), axis=1)
    owners = binding.nearest_anchor()
    target_markers = np.array([index[label] for label in regions[target]])
    territory = np.isin(owners, target_markers)
    return float(moved[territory].mean()) if territory.any() else 0.0
