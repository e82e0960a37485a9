"""Alignment: the similarity transform that puts a marker cloud on a face mesh, and the test that accepts it.

Four ways, all pure:

- from correspondences (:func:`align_correspondences`, Umeyama): marker → vertex pairs;
- :func:`align_auto`, for a mesh placed roughly over the markers: first the mesh *as placed*, fitted rigidly
  (ICP of the markers to the surface without scale), then the scale refined within :data:`SCALE_RANGE` of where it
  started, so it can never collapse; then the same from PCA-axis starts (a mesh turned up to ~45°, or in other
  units). The candidate with the smallest residual relative to its scale wins;
- :func:`align_as_placed`: no fit at all; the distances of the markers from the surface as they are;
- :func:`place_on_template`: a mesh whose marker places are known (the sample face, the default head), by the
  labels it knows, else by region centroids, else centred and scaled; each then refined like ``align_auto``.

:func:`check_alignment` is the acceptance test (the residual against the marker cloud's size); its refusal says
what was measured: the residual, the scale reached, and how far the mesh was.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from .surface import SurfaceIndex, check_points

# The scale refinement stays within this factor of the scale it starts from (never a collapse to a point).
SCALE_RANGE = 1.25
# Mesh and marker sizes further apart than this factor: the mesh is taken to be in other units.
AUTO_UNIT_RATIO = 3.0
# An alignment is accepted when its RMS residual is below this fraction of the aligned marker cloud's RMS radius.
MAX_RESIDUAL = 0.1
# A mesh is placed over the markers when, as placed, they are within this fraction of their cloud's RMS radius
# from its surface (a sphere of their size around them: about 27%).
PLACED_REACH = 0.5
PLACED_TURN = 30.0
MIN_CORRESPONDENCES = 3
# ICP along a smooth face converges slowly once close: a template fit (the default bind) may take this many steps
# per phase (about 1 s for 36 markers on the sample face).
TEMPLATE_ITERATIONS = 100



@dataclass
class Similarity:
    """``x ↦ scale · rotation @ x + translation``."""

    scale: float = 1.0
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    translation: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def apply(self, points) -> np.ndarray:
        return self.scale * np.asarray(points, dtype=np.float64) @ self.rotation.T + self.translation

    def matrix(self) -> np.ndarray:
        """4×4 homogeneous matrix."""
        out = np.eye(4)
        out[:3, :3] = self.scale * self.rotation
        out[:3, 3] = self.translation
        return out

    def compose(self, first: Similarity) -> Similarity:
        """``self ∘ first`` (apply ``first``, then ``self``)."""
        return Similarity(self.scale * first.scale, self.rotation @ first.rotation,
                          self.scale * self.rotation @ first.translation + self.translation)


@dataclass
class Alignment:
    """A fitted :class:`Similarity` with its residual: RMS and max distance (mesh units) of the transformed
    markers from their targets (the corresponding vertices, or the nearest surface points for ICP); ``placed``
    (automatic alignment) the markers' distances from the surface before any fit."""

    transform: Similarity
    rms: float
    max: float
    method: str
    iterations: int = 0
    placed: Alignment | None = None

    def summary(self, unit_scale: float = 1.0, unit: str = "") -> str:
        return (f"{self.method}: scale {self.transform.scale:.4g}, residual RMS {self.rms * unit_scale:.3g}"
                f"{unit} (max {self.max * unit_scale:.3g}{unit})")


def umeyama(source, target, with_scale: bool = True) -> Similarity:
    """Least-squares similarity taking ``source`` (P, 3) onto ``target`` (P, 3) (Umeyama 1991)."""
    source = check_points(source, "source points")
    target = check_points(target, "target points")
    if source.shape != target.shape:
        raise ValueError(f"source {source.shape} and target {target.shape} must pair up point for point")
    if source.shape[0] < 3:
        raise ValueError(f"a similarity transform needs at least 3 point pairs, got {source.shape[0]}")
    mu_s, mu_t = source.mean(axis=0), target.mean(axis=0)
    xs, xt = source - mu_s, target - mu_t
    covariance = xt.T @ xs / source.shape[0]
    u, singular, vt = np.linalg.svd(covariance)
    sign = np.eye(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        sign[2, 2] = -1.0
    rotation = u @ sign @ vt
    variance = (xs ** 2).sum() / source.shape[0]
    if variance <= 0:
        raise ValueError("the source points coincide: no transform can be fitted")
    if np.linalg.matrix_rank(xs, tol=1e-9 * np.sqrt(variance)) < 2:
        raise ValueError("the source points are collinear: the rotation about their line is undetermined")
    scale = float(np.trace(np.diag(singular) @ sign) / variance) if with_scale else 1.0
    return Similarity(scale, rotation, mu_t - scale * rotation @ mu_s)


def _residual(moved, targets) -> tuple[float, float]:
    distance = np.linalg.norm(moved - targets, axis=1)
    return float(np.sqrt((distance ** 2).mean())), float(distance.max())


def align_correspondences(markers, vertices, vertex_indices) -> Alignment:
    """Similarity taking ``markers`` (M, 3) onto ``vertices[vertex_indices]`` (a label → vertex mapping)."""
    vertices = np.asarray(vertices, dtype=np.float64)
    vertex_indices = np.asarray(vertex_indices)
    if not np.issubdtype(vertex_indices.dtype, np.integer):
        raise ValueError("vertex indices must be integers")
    if vertex_indices.size and (vertex_indices.min() < 0 or vertex_indices.max() >= len(vertices)):
        raise ValueError(f"vertex indices must lie in 0..{len(vertices) - 1}")
    targets = vertices[vertex_indices]
    transform = umeyama(markers, targets)
    rms, worst = _residual(transform.apply(markers), targets)
    return Alignment(transform, rms, worst, "correspondences")



def cloud_size(points) -> float:
    """RMS distance of ``points`` (P, 3) from their centroid."""
    points = np.asarray(points, dtype=np.float64)
    return float(np.sqrt(((points - points.mean(0)) ** 2).sum(1).mean()))


def align_icp(markers, vertices, triangles, initial: Similarity | None = None, iterations: int = 60,
              tolerance: float = 1e-9, with_scale: bool = True, surface: SurfaceIndex | None = None,
              scale_range: float | None = SCALE_RANGE, with_rotation: bool = True) -> Alignment:
    """Iterative closest points of ``markers`` to the mesh surface (exact point-to-triangle nearest points),
    starting from ``initial`` (a rough placement).

    Each step solves the linearised point-to-plane problem (small rotation, scale and translation; it converges
    in a few steps where point-to-point ICP crawls along a smooth face), with a weak point-to-point term that
    keeps the tangential directions determined. ``with_rotation=False`` only translates (and scales);
    ``with_scale=False`` fits rigidly; otherwise the scale stays
    within ``scale_range`` of ``initial``'s (None: unbounded, which can shrink the markers onto one point of a
    smooth surface). Stops when an update moves no marker by more than ``tolerance`` times the cloud's size."""
    markers = check_points(markers, "markers")
    surface = surface or SurfaceIndex(vertices, triangles)
    transform = initial or Similarity()
    low, high = (transform.scale / scale_range, transform.scale * scale_range) if scale_range else (0.0, np.inf)
    size = cloud_size(markers)
    done = 0
    while done < iterations:
        done += 1
        moved = transform.apply(markers)
        targets, triangle, _, _ = surface.nearest(moved)
        step = _point_to_plane_step(moved, targets, surface.normals[triangle], with_scale, with_rotation)
        bounded = float(np.clip(transform.scale * step.scale, low, high)) / transform.scale
        if bounded != step.scale:                    # keep the step's rotation about the same centre
            centre = moved.mean(axis=0)
            shift = step.apply(centre[None])[0]
            step = Similarity(bounded, step.rotation, shift - bounded * step.rotation @ centre)
        transform = step.compose(transform)
        if np.linalg.norm(step.apply(moved) - moved, axis=1).max() < tolerance * size * transform.scale:
            break
    moved = transform.apply(markers)
    targets, _, _, _ = surface.nearest(moved)
    rms, worst = _residual(moved, targets)
    return Alignment(transform, rms, worst, "icp", done)


def refine(markers, surface: SurfaceIndex, start: Similarity, iterations: int = 60) -> Alignment:
    """A rigid ICP fit from ``start``, then the scale refined within :data:`SCALE_RANGE` of ``start``'s."""
    rigid = align_icp(markers, None, None, initial=start, iterations=iterations, with_scale=False, surface=surface)
    scaled = align_icp(markers, None, None, initial=rigid.transform, iterations=iterations, surface=surface)
    scaled.iterations += rigid.iterations
    return scaled


def align_as_placed(markers, vertices, triangles, surface: SurfaceIndex | None = None) -> Alignment:
    """No fit: the identity, with the markers' distances from the surface as they are."""
    markers = check_points(markers, "markers")
    surface = surface or SurfaceIndex(vertices, triangles)
    _, _, _, distance = surface.nearest(markers)
    return Alignment(Similarity(), float(np.sqrt((distance ** 2).mean())), float(distance.max()), "as placed")


# Weight of the point-to-point rows against the point-to-plane ones in an ICP step: just enough to pin what the
# planes leave free (a sphere's rotation); more drags the markers toward stale nearest points and stalls the fit
# (0.05 left 4.1 mm on the EyebrowsMoCap markers where 0.001 reaches 3.2 mm).
POINT_TO_POINT_WEIGHT = 0.001


def _point_to_plane_step(moved, targets, normals, with_scale: bool, with_rotation: bool = True) -> Similarity:
    """The small similarity (about the points' centroid) that best moves ``moved`` onto the tangent planes at
    ``targets``, linearised: x + ω×x + δ·x + τ."""
    centre = moved.mean(axis=0)
    x = moved - centre
    n_points = len(x)
    plane = np.zeros((n_points, 7))
    plane[:, 0:3] = np.cross(x, normals)                       # ω · (x × n)
    plane[:, 3] = (x * normals).sum(axis=1)                    # δ
    plane[:, 4:7] = normals                                    # τ
    plane_rhs = ((targets - moved) * normals).sum(axis=1)
    point = np.zeros((3 * n_points, 7))
    skew = np.zeros((n_points, 3, 3))                          # ω × x = -[x]× ω
    skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = x[:, 2], -x[:, 1], x[:, 0]
    skew[:, 1, 0], skew[:, 2, 0], skew[:, 2, 1] = -x[:, 2], x[:, 1], -x[:, 0]
    point[:, 0:3] = skew.reshape(-1, 3)
    point[:, 3] = x.ravel()
    point[:, 4:7] = np.tile(np.eye(3), (n_points, 1))
    system = np.vstack([plane, POINT_TO_POINT_WEIGHT * point])
    rhs = np.concatenate([plane_rhs, POINT_TO_POINT_WEIGHT * (targets - moved).ravel()])
    if not with_scale:
        system[:, 3] = 0.0
    if not with_rotation:
        system[:, 0:3] = 0.0
    solution, *_ = np.linalg.lstsq(system, rhs, rcond=None)
    omega, delta, tau = solution[0:3], solution[3], solution[4:7]
    from scipy.spatial.transform import Rotation

    rotation = Rotation.from_rotvec(omega).as_matrix()
    scale = float(1.0 + delta) if with_scale else 1.0
    # About the centroid: x ↦ s R (x - c) + c + τ
    return Similarity(scale, rotation, centre + tau - scale * rotation @ centre)


def _principal_axes(points) -> np.ndarray:
    centred = points - points.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    return vt                                                            # rows: axes, largest spread first



def align_auto(markers, vertices, triangles, iterations: int = 60, surface: SurfaceIndex | None = None
               ) -> Alignment:
    """Automatic alignment of a roughly placed mesh (see the module doc). The mesh as placed first (rigid, then
    bounded scale): kept if :func:`fits`. Otherwise rough PCA alignments too (the markers' principal axes turned
    onto those of the mesh vertices near them, each of the four proper sign choices), scaled to the mesh's size
    when it seems to be in other units; the one with the smallest residual relative to its scale wins if it fits,
    else the as-placed fit. ``placed`` of the result: the distances before any fit."""
    markers = check_points(markers, "markers")
    surface = surface or SurfaceIndex(vertices, triangles)
    placed = align_as_placed(markers, None, None, surface)
    shifted = align_icp(markers, None, None, iterations=iterations, with_scale=False, with_rotation=False,
                        surface=surface)
    result = refine(markers, surface, shifted.transform, iterations)
    if turn_degrees(result.transform) > PLACED_TURN:
        # A surface that does not pin the rotation (a sphere, a cylinder) lets ICP spin the markers: keep the
        # placement's orientation, and fit only the position and the scale.
        result = align_icp(markers, None, None, initial=shifted.transform, iterations=iterations, surface=surface,
                           with_rotation=False)
    result.method, result.placed = "auto (as placed: rigid + scale ICP)", placed
    if fits(result, markers):
        return result
    centre = markers.mean(axis=0)
    size = cloud_size(markers)
    # The mesh region the markers cover as placed: vertices within the marker cloud's reach.
    mesh_vertices = surface.vertices[np.unique(surface.triangles)]
    near = mesh_vertices[np.linalg.norm(mesh_vertices - centre, axis=1) < 2.0 * size]
    if len(near) < 4:
        near = mesh_vertices
    marker_axes, mesh_axes = _principal_axes(markers), _principal_axes(near)
    # A mesh in other units (an OBJ in cm beside markers in m: sizes 100x apart) gets PCA candidates scaled to its
    # size too: the bounded scale refinement cannot grow or shrink the markers that far.
    ratio = cloud_size(near) / size if size > 0 else 1.0
    scales = (1.0, ratio) if not 1 / AUTO_UNIT_RATIO < ratio < AUTO_UNIT_RATIO else (1.0,)
    starts = []
    for scale in scales:
        if scale != 1.0:               # other units but turned as placed: an OBJ in cm beside markers in m
            starts.append(Similarity(scale, np.eye(3), near.mean(axis=0) - scale * centre))
        for signs in ((1, 1, 1), (1, -1, -1), (-1, 1, -1), (-1, -1, 1)):
            rotation = mesh_axes.T @ np.diag(signs) @ marker_axes
            if np.linalg.det(rotation) < 0:
                rotation = mesh_axes.T @ np.diag(signs) @ np.diag([1, 1, -1]) @ marker_axes
            starts.append(Similarity(scale, rotation, near.mean(axis=0) - scale * rotation @ centre))
    best = None
    for start in starts:
        candidate = refine(markers, surface, start, iterations)
        if best is None or candidate.rms / candidate.transform.scale < best.rms / best.transform.scale - 1e-12:
            best = candidate
    if fits(best, markers) or not placed_over(result, markers):
        best = align_icp(markers, None, None, initial=best.transform, iterations=iterations, surface=surface)
        best.method, best.placed = "auto (scaled and PCA-turned starts: rigid + scale ICP)", placed
        return best
    return result


def fits(result: Alignment, markers, max_residual: float = MAX_RESIDUAL) -> bool:
    """Whether the residual is under ``max_residual`` of the aligned marker cloud's RMS radius."""
    return bool(result.rms < max_residual * cloud_size(result.transform.apply(markers)))


def placed_over(result: Alignment, markers) -> bool:
    """Whether the mesh was placed over the markers: as placed they were within :data:`PLACED_REACH` of the
    cloud's size from its surface, and the fit kept that placement (it moved their centroid by less than the size and
    turned them by less than :data:`PLACED_TURN` degrees)."""
    placed = result.placed
    if placed is None or not result.method.startswith("auto (as placed"):
        return False
    size = cloud_size(markers)
    shift = np.linalg.norm(result.transform.apply(markers.mean(axis=0)[None])[0] - markers.mean(axis=0))
    return bool(placed.rms < PLACED_REACH * size and shift < size
                and turn_degrees(result.transform) <= PLACED_TURN)


def turn_degrees(transform: Similarity) -> float:
    """The angle of ``transform``'s rotation, in degrees."""
    return float(np.degrees(np.arccos(np.clip((np.trace(transform.rotation) - 1.0) / 2.0, -1.0, 1.0))))


def check_alignment(result: Alignment, markers, unit_mm: float = 1.0) -> str:
    """Accept ``result`` (an alignment of ``markers`` in mesh units; ``unit_mm``: capture mm per mesh unit once
    aligned): returns "" when it :func:`fits`, a warning when it does not but the mesh was placed over the markers
    (the user's placement is trusted), else raises ValueError saying what was measured: the residual against the
    cloud's size, the scale reached, and how far the markers were from the surface as placed."""
    spread = cloud_size(result.transform.apply(markers))
    measured = (f"{result.rms * unit_mm:.1f} mm RMS off the surface (max {result.max * unit_mm:.1f} mm), "
                f"{result.rms / max(spread, 1e-300):.0%} of the marker cloud's size")
    if fits(result, markers):
        return ""
    if placed_over(result, markers):
        return (f"the mesh's shape differs from the markers': kept as placed, with the markers {measured} (a good "
                f"fit is under {MAX_RESIDUAL:.0%})")
    placed = result.placed
    where = ""
    if placed is not None:
        placed_mm = unit_mm * result.transform.scale                   # mm per mesh unit before the fit
        where = (f"; as placed they were {placed.rms * placed_mm:.1f} mm RMS from the surface (the cloud's RMS "
                 f"radius is {cloud_size(markers) * placed_mm:.1f} mm)")
    raise ValueError(f"the best fit ({result.method}) leaves the markers {measured} (accepted: under "
                     f"{MAX_RESIDUAL:.0%}), at scale {result.transform.scale:.3g}{where}")


def capture_mm(mesh_scale: float, markers_scale: float, alignment_scale: float) -> float:
    """Millimetres of the capture per mesh unit once aligned. The markers are in metres in their object's space
    (world scale ``markers_scale``), the mesh in any unit (an OBJ in cm, a scaled object: world scale
    ``mesh_scale``); the alignment's scale relates the two."""
    return 1000.0 * mesh_scale / (markers_scale * alignment_scale)

def region_centroids(points, labels: Sequence[str], regions: Mapping[str, Sequence[str]]) -> dict[str, np.ndarray]:
    """Region name → the centroid (3,) of its markers' ``points`` (M, 3, in ``labels`` order); regions with no
    marker among the labels are left out."""
    points = check_points(points, "markers")
    index = {label: i for i, label in enumerate(labels)}
    out = {}
    for region, members in regions.items():
        rows = [index[label] for label in members if label in index]
        if rows:
            out[region] = points[rows].mean(axis=0)
    return out



def align_regions(markers, labels: Sequence[str], regions: Mapping[str, Sequence[str]],
                  target_centroids: Mapping[str, np.ndarray], vertices, triangles, iterations: int = 60,
                  surface: SurfaceIndex | None = None) -> Alignment:
    """Alignment of a marker layout to a mesh whose region places are known (``target_centroids``: region →
    centroid on the mesh): Umeyama from the markers' per-region centroids to those, then :func:`refine` on the
    surface (``vertices``, ``triangles``: pass the skin only).

    Needs at least 3 shared regions that are not collinear; it works for any marker layout whose regions are
    named like the target's, whatever its orientation, units or head position."""
    markers = check_points(markers, "markers")
    mine = region_centroids(markers, labels, regions)
    shared = [region for region in mine if region in target_centroids]
    if len(shared) < MIN_CORRESPONDENCES:
        raise ValueError(f"aligning by regions needs at least {MIN_CORRESPONDENCES} regions named like the "
                         f"mesh's, found {len(shared)} ({', '.join(shared) or 'none'})")
    start = umeyama(np.array([mine[r] for r in shared]),
                    np.array([np.asarray(target_centroids[r], dtype=np.float64) for r in shared]))
    result = refine(markers, surface or SurfaceIndex(vertices, triangles), start, iterations)
    result.method = f"{len(shared)} region centroids + ICP"
    return result


@dataclass(frozen=True)
class Template:
    """A face mesh whose marker places are known: ``vertices``, ``triangles`` (``skin``: the triangles markers
    may land on), ``landmarks`` (label → point on the skin) and ``region_places`` (region → centroid)."""

    name: str
    vertices: np.ndarray
    triangles: np.ndarray
    skin: np.ndarray
    landmarks: Mapping[str, np.ndarray]
    region_places: Mapping[str, np.ndarray]


def place_on_template(markers, labels: Sequence[str], regions: Mapping[str, Sequence[str]], template: Template
                      ) -> Alignment:
    """The alignment of ``markers`` (M, 3; ``labels``, their ``regions``) onto ``template``: by the labels it
    knows (at least 3: Umeyama), else by region centroids, else centred and scaled on it; then refined on the
    skin (rigid, then bounded scale). Raises ValueError naming the problem."""
    markers = check_points(markers, "markers")
    surface = SurfaceIndex(template.vertices, template.triangles[template.skin])
    common = [label for label in labels if label in template.landmarks]
    shared = [region for region in regions if region in template.region_places and any(
        label in labels for label in regions[region])]
    if len(common) >= MIN_CORRESPONDENCES:
        pairs = (markers[[list(labels).index(label) for label in common]],
                 np.array([template.landmarks[label] for label in common]))
        start = umeyama(*pairs)
        # Landmarks are another face's marker places: their scale can be 25% off (EyebrowsMoCap: 0.77 where the
        # surface fit settles at 1.01) and a fit from it slides. Markers in the template's units start rigid.
        if 1 / AUTO_UNIT_RATIO < start.scale < AUTO_UNIT_RATIO:
            start = umeyama(*pairs, with_scale=False)
        method = f"{template.name}, {len(common)} marker correspondences + ICP"
    elif len(shared) >= MIN_CORRESPONDENCES:
        result = align_regions(markers, labels, regions, template.region_places, None, None, TEMPLATE_ITERATIONS,
                               surface=surface)
        result.method = f"{template.name}, {result.method}"
        return result
    else:
        # No known labels or regions: centred and scaled on the landmarks (both face -Y, Z up), then refined.
        places = np.array(list(template.landmarks.values()))
        scale = cloud_size(places) / max(cloud_size(markers), 1e-300)
        start = Similarity(scale, np.eye(3), places.mean(0) - scale * markers.mean(0))
        method = f"{template.name}, centred + ICP"
    result = refine(markers, surface, start, TEMPLATE_ITERATIONS)
    result.method = method
    return result
