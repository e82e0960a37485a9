"""Retargeting: a character's own shape keys from marker takes, and ARKit weights back into marker takes. No bpy.

**Names.** The 52 ARKit names (:data:`ARKIT_NAMES`, from ``core.sample_face``) and the rules that match a
character's shape-key names to them.

Three spellings of the same names are recognised, case-insensitively: ARKit's own (``jawOpen``,
``eyeBlinkLeft``), Live Link Face's (``JawOpen``, ``EyeBlinkLeft``) and the ICT-FaceKit style (``eyeBlink_L``);
Blender's ``.L`` / ``-L`` / `` L`` sides and ``_Left`` work too. A name is brought to its *key* by the rules
(measured on ICT-FaceKit's 53 expressions): lowercase, a trailing side ``_L``/``.L``/``Left`` becomes ``left``
(``R`` → ``right``), separators go. ARKit's two unsided shapes that many rigs split (``browInnerUp``,
``cheekPuff``) also take a sided key: ``browInnerUp_L`` and ``browInnerUp_R`` are both driven by ``browInnerUp``.

A user mapping (``{"character shape key": "ARKit name"}``, e.g. from a JSON file) overrides the rules for the
names it lists; a value of ``null`` (``None``) leaves that shape key out.

**Markers → weights** (:func:`solve_weights`): bounded least squares per frame with a ridge and a pull toward the
previous frame, at the character's bound points (:func:`bound_points`: the markers' nearest surface points, once
aligned). **Weights → markers** (:func:`virtual_markers`, :func:`weights_to_take`): the blendshape sum at chosen
vertices, e.g. :func:`sample_face_layout` (the 41 AnimFace marker places on the sample face), into a ``Take``
with dropped frames as gaps and the recording's head rotation kept beside the markers, never baked in.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .sample_face import ARKIT_NAMES, SPLIT_ARKIT_NAMES

#: Unsided ARKit shapes that rigs often split into a left and a right shape key (ICT does).
SPLIT_NAMES = SPLIT_ARKIT_NAMES

#: Shapes driven by the eyes (blink, gaze, squint, wide): markers around the eyes move too little and too
#: ambiguously to solve them (measured: eyeWide sat near 1 through a jaw take), so they are off by default.
EYE_NAMES = tuple(name for name in ARKIT_NAMES if name.startswith("eye"))

_SIDE = re.compile(r"(?:[_.\-\s](l|r|left|right)|(left|right))$", re.IGNORECASE)
_SEPARATORS = re.compile(r"[_.\-\s]+")


def name_key(name: str) -> str:
    """The matching key of a shape-key or column name: ``eyeBlink_L``, ``EyeBlinkLeft`` and ``eyeblink.l`` all
    give ``eyeblinkleft``."""
    text = str(name).strip()
    side = ""
    match = _SIDE.search(text)
    if match:
        word = (match.group(1) or match.group(2)).lower()
        side = "left" if word.startswith("l") else "right"
        text = text[:match.start()]
    return _SEPARATORS.sub("", text).lower() + side


_BY_KEY = {name_key(name): name for name in ARKIT_NAMES}
for _name in SPLIT_NAMES:
    _BY_KEY[name_key(_name) + "left"] = _name
    _BY_KEY[name_key(_name) + "right"] = _name


def arkit_name(name: str) -> str | None:
    """The ARKit name a shape-key or column name stands for by the rules, or None."""
    return _BY_KEY.get(name_key(name))


class MappingError(ValueError):
    """A user mapping that cannot be used (unreadable, not an object of names, unknown ARKit names)."""


def read_mapping(path) -> dict[str, str | None]:
    """A JSON mapping file ``{"character shape key": "ARKit name" | null}``, checked."""
    try:
        text = Path(path).read_text(encoding="utf-8-sig")
    except OSError as error:
        raise MappingError(f"{path}: cannot read the mapping file ({error.strerror or error})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as error:
        raise MappingError(f"{path}: not valid JSON (line {error.lineno}: {error.msg})") from None
    try:
        return check_mapping(data)
    except MappingError as error:
        raise MappingError(f"{path}: {error}") from None


def check_mapping(data) -> dict[str, str | None]:
    """A mapping object checked: string keys, values ARKit names (any recognised spelling) or None."""
    if not isinstance(data, Mapping):
        raise MappingError('a mapping must be a JSON object {"character shape key": "ARKit name"}')
    out, unknown = {}, []
    for key, value in data.items():
        if not isinstance(key, str) or not key.strip():
            raise MappingError(f"mapping keys must be shape-key names, got {key!r}")
        if value is None:
            out[key] = None
            continue
        name = arkit_name(value) if isinstance(value, str) else None
        if name is None:
            unknown.append(f"{key!r}: {value!r}")
        out[key] = name
    if unknown:
        raise MappingError(f"not ARKit names: {', '.join(unknown[:6])}{' ...' if len(unknown) > 6 else ''} "
                           f"(expected names such as jawOpen, eyeBlinkLeft, or null to leave a shape out)")
    return out


@dataclass
class ShapeMapping:
    """Which of a character's shape keys stand for which ARKit shape.

    ``shapes`` (character shape-key names, in the character's order) and ``arkit`` (the ARKit name of each);
    ``unmapped``: the character's shape keys that stand for none (left alone)."""

    shapes: list[str]
    arkit: list[str]
    unmapped: list[str]

    def __len__(self) -> int:
        return len(self.shapes)

    def indices_of(self, names: Iterable[str]) -> list[int]:
        """Positions in ``shapes`` of the shapes whose ARKit name is in ``names``."""
        wanted = set(names)
        return [i for i, name in enumerate(self.arkit) if name in wanted]

    def eye_indices(self) -> list[int]:
        return self.indices_of(EYE_NAMES)

    def arkit_weights(self, weights, names: Iterable[str] = ARKIT_NAMES):
        """Character weights (F, len(shapes)) → ARKit weights (F, len(names)): a split shape's weight is the mean
        of its sides; an ARKit shape the character lacks is 0."""
        weights = np.asarray(weights, dtype=np.float64)
        names = list(names)
        out = np.zeros((weights.shape[0], len(names)))
        for column, name in enumerate(names):
            rows = [i for i, arkit in enumerate(self.arkit) if arkit == name]
            if rows:
                out[:, column] = weights[:, rows].mean(axis=1)
        return out

    def character_weights(self, arkit_weights, names: Iterable[str] = ARKIT_NAMES):
        """ARKit weights (F, len(names)) → the character's (F, len(shapes)): each side of a split shape gets the
        ARKit weight."""
        arkit_weights = np.asarray(arkit_weights, dtype=np.float64)
        column = {name: i for i, name in enumerate(names)}
        missing = sorted({name for name in self.arkit if name not in column})
        if missing:
            raise ValueError(f"the ARKit weights lack {', '.join(missing)}")
        return arkit_weights[:, [column[name] for name in self.arkit]]


def map_shapes(shape_names: Iterable[str], mapping: Mapping[str, str | None] | None = None) -> ShapeMapping:
    """Match a character's shape-key names to ARKit names: ``mapping`` (checked with :func:`check_mapping`)
    first, the rules for the rest. Raises ``MappingError`` when nothing matches or a mapping key names no shape
    key of the character."""
    shape_names = [str(name) for name in shape_names]
    mapping = check_mapping(mapping or {})
    absent = [key for key in mapping if key not in shape_names]
    if absent:
        raise MappingError(f"the mapping names shape keys the character does not have: "
                           f"{', '.join(absent[:6])}{' ...' if len(absent) > 6 else ''}")
    shapes, arkit, unmapped = [], [], []
    for name in shape_names:
        target = mapping[name] if name in mapping else arkit_name(name)
        if target is None:
            unmapped.append(name)
        else:
            shapes.append(name)
            arkit.append(target)
    if not shapes:
        raise MappingError(f"none of the {len(shape_names)} shape keys is an ARKit shape (jawOpen, eyeBlinkLeft, "
                           f"eyeBlink_L, ...): give a JSON mapping {{\"shape key\": \"ARKit name\"}}")
    return ShapeMapping(shapes, arkit, unmapped)


# ==========================================================================================================
# Markers → weights: bounded least squares per frame, batched

#: Defaults measured on the shared Live Link recording driven through the ICT face at 41 AnimFace marker places
#: with 0.5 mm noise (``tests/core/test_retarget.py`` and ``bench/bench_retarget.py``), both relative to the mean
#: squared marker motion of a shape (the diagonal of AᵀA), so they hold in any units and marker count.
RIDGE = 0.01
TEMPORAL = 0.03


@dataclass
class WeightSolve:
    """``weights`` (F, K) (NaN on frames with no marker present), ``residual`` (F, M) distance of each marker from
    its fitted position (NaN where the marker is missing), ``fallbacks`` frames the pivoting gave to scipy,
    ``pivots`` exchanges in all, ``factorisations`` distinct free sets factorised."""

    weights: np.ndarray
    residual: np.ndarray
    fallbacks: int = 0
    pivots: int = 0
    factorisations: int = 0


class _BoxQP:
    """min ½ wᵀHw − cᵀw over lo ≤ w ≤ hi for one fixed H and many c (block principal pivoting, Júdice & Pires
    1994, with Murty's single pivot as the finite fallback). The Cholesky factor of H on each free set is cached: frames
    in a take often share a free set; a new one costs one small Cholesky factorisation."""

    def __init__(self, hessian, lower, upper, cache_size: int = 512):
        from scipy.linalg import lapack
        self._potrf, self._potrs = lapack.dpotrf, lapack.dpotrs
        self.hessian = hessian
        self.lower, self.upper = lower, upper
        self.cache: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}
        self.cache_size = cache_size
        self.factorisations = 0
        self.tolerance = 1e-10 * float(np.mean(np.diag(hessian)))

    def _factor(self, free: np.ndarray):
        key = free.tobytes()
        entry = self.cache.get(key)
        if entry is None:
            index = np.flatnonzero(free)
            # LAPACK's Cholesky directly: numpy's inv/solve cost 5-10x more at this size (K <= ~60).
            factor, info = self._potrf(self.hessian[np.ix_(index, index)], lower=1, clean=0)
            if info != 0:
                raise np.linalg.LinAlgError("the normal matrix is not positive definite")
            entry = (index, factor)
            if len(self.cache) >= self.cache_size:
                self.cache.pop(next(iter(self.cache)))
            self.cache[key] = entry
            self.factorisations += 1
        return entry

    def solve(self, c, at_lower, at_upper, max_pivots: int = 60):
        """The minimiser, warm-started from the bound sets ``at_lower``/``at_upper`` (bool, K) (updated in place);
        returns (w, pivots) or (None, pivots) when it did not converge."""
        lo, hi, hessian, tol = self.lower, self.upper, self.hessian, self.tolerance
        best, budget = at_lower.size + 1, 3
        for pivot in range(max_pivots):
            w = np.where(at_lower, lo, np.where(at_upper, hi, 0.0))
            index, factor = self._factor(~(at_lower | at_upper))
            if index.size:
                w[index] = self._potrs(factor, c[index] - hessian[index] @ w, lower=1)[0]
            gradient = hessian @ w - c
            free = ~(at_lower | at_upper)
            to_lower = free & (w < lo - 1e-12)
            to_upper = free & (w > hi + 1e-12)
            leave_lower = at_lower & (gradient < -tol)
            leave_upper = at_upper & (gradient > tol)
            wrong = to_lower | to_upper | leave_lower | leave_upper
            count = int(wrong.sum())
            if not count:
                return w, pivot
            if count < best:
                best, budget = count, 3
            elif budget > 0:
                budget -= 1
            else:                                   # Murty: exchange only the last wrong index (finite)
                last = np.flatnonzero(wrong)[-1]
                wrong = np.zeros_like(wrong)
                wrong[last] = True
                to_lower, to_upper, leave_lower, leave_upper = (m & wrong for m in
                                                                (to_lower, to_upper, leave_lower, leave_upper))
            at_lower |= to_lower
            at_upper |= to_upper
            at_lower &= ~leave_lower
            at_upper &= ~leave_upper
        return None, max_pivots


def _bounds(value, k: int, what: str) -> np.ndarray:
    out = np.broadcast_to(np.asarray(value, dtype=np.float64), (k,)).copy()
    if not np.isfinite(out).all():
        raise ValueError(f"{what} bounds must be finite")
    return out


def solve_weights(positions, targets, rest, *, lower=0.0, upper=1.0, exclude=(), ridge: float = RIDGE,
                  temporal: float = TEMPORAL, previous=None) -> WeightSolve:
    """Shape-key weights (F, K) that best reproduce marker ``positions`` (F, M, 3), NaN where missing.

    ``rest`` (M, 3): the markers' places on the character at rest (the bound points); ``targets`` (K, M, 3):
    where each shape key at full weight puts them. Per frame, over ``lower`` ≤ w ≤ ``upper`` (scalars or (K,)):

        ‖Σ wₖ (targetsₖ − rest) − (positions − rest)‖² + ridge·s‖w‖² + temporal·s‖w − w_previous‖²

    with s the mean squared marker motion of one shape (so both terms are unit-free). Shapes in ``exclude``
    (indices) stay 0, and a shape whose bounds are equal stays at them (its motion taken off the markers'). The
    first frame's pull is toward ``previous`` (K,) if given, else toward its own solve.

    Solved frame by frame (the pull makes each frame depend on the last) by block principal pivoting warm-started
    from the previous frame's active bounds, on an H that is the same for every frame with the same markers
    present, its Cholesky factors cached per free set. A frame that does not converge goes to scipy's ``lsq_linear``.
    """
    positions = np.asarray(positions, dtype=np.float64)
    targets = np.asarray(targets, dtype=np.float64)
    rest = np.asarray(rest, dtype=np.float64)
    if positions.ndim != 3 or positions.shape[2] != 3:
        raise ValueError(f"positions must be (frames, markers, 3), got {positions.shape}")
    n_frames, n_markers, _ = positions.shape
    if rest.shape != (n_markers, 3):
        raise ValueError(f"rest must be ({n_markers}, 3) like the positions' markers, got {rest.shape}")
    if targets.ndim != 3 or targets.shape[1:] != (n_markers, 3):
        raise ValueError(f"targets must be (shapes, {n_markers}, 3), got {targets.shape}")
    if not (np.isfinite(targets).all() and np.isfinite(rest).all()):
        raise ValueError("targets and rest must be finite")
    if ridge < 0 or temporal < 0 or not (np.isfinite(ridge) and np.isfinite(temporal)):
        raise ValueError("ridge and temporal must be finite and >= 0")
    n_shapes = targets.shape[0]
    lo, hi = _bounds(lower, n_shapes, "lower"), _bounds(upper, n_shapes, "upper")
    if (lo > hi).any():
        raise ValueError("each lower bound must be <= its upper bound")
    active = lo < hi                        # a shape whose bounds meet is held there, not solved
    active[list(exclude)] = False
    solve_index = np.flatnonzero(active)
    weights = np.full((n_frames, n_shapes), np.nan)
    residual = np.full((n_frames, n_markers), np.nan)
    if n_frames == 0:
        return WeightSolve(weights, residual)
    deltas = (targets[solve_index] - rest).reshape(solve_index.size, -1).T            # (3M, K')
    held = np.flatnonzero(~active & (lo == hi) & (lo != 0))
    held = np.setdiff1d(held, np.asarray(list(exclude), dtype=np.int64))
    motion = positions - rest - np.einsum("k,kmj->mj", lo[held], targets[held] - rest)
    present = np.isfinite(positions).all(axis=2)                                      # (F, M)
    lo_s, hi_s = lo[solve_index], hi[solve_index]
    scale = float(np.mean((deltas ** 2).sum(0))) if solve_index.size else 1.0
    scale = scale if scale > 0 else 1.0
    damping = (ridge + temporal) * scale
    pull = temporal * scale
    problems: dict[bytes, tuple[_BoxQP, np.ndarray, np.ndarray]] = {}
    at_lower = lo_s >= 0                                                               # start: at the lower bound
    at_upper = np.zeros_like(at_lower)
    prev = None if previous is None else np.asarray(previous, dtype=np.float64)[solve_index]
    fallbacks = pivots = 0
    masks, inverse = np.unique(present, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    for frame in range(n_frames):
        mask = masks[inverse[frame]]
        if not mask.any():
            continue
        key = mask.tobytes()
        if key not in problems:
            rows = np.repeat(mask, 3)
            a = deltas[rows]
            problems[key] = (_BoxQP(a.T @ a + damping * np.eye(solve_index.size), lo_s, hi_s), a, rows)
        qp, a, rows = problems[key]
        b = motion[frame].reshape(-1)[rows]
        data = a.T @ b
        passes = 2 if prev is None else 1                # the first frame, with no previous: pull toward itself
        for _ in range(passes):
            c = data + pull * (prev if prev is not None else np.zeros(solve_index.size))
            w, used = qp.solve(c, at_lower, at_upper)
            pivots += used
            if w is None:
                w = _scipy_frame(a, b, damping, pull, prev, lo_s, hi_s)
                fallbacks += 1
                at_lower[:] = w <= lo_s + 1e-12
                at_upper[:] = w >= hi_s - 1e-12
            prev = w
        weights[frame, solve_index] = w
        fitted = (a @ w - b).reshape(-1, 3)
        residual[frame, mask] = np.linalg.norm(fitted, axis=1)
    weights[:, ~active] = 0.0
    weights[:, held] = lo[held]
    weights[~present.any(axis=1)] = np.nan
    return WeightSolve(weights, residual, fallbacks, pivots, sum(p[0].factorisations for p in problems.values()))


def _stacked(a, damping: float):
    """[A; √damping·I]: the ridge and the pull as extra rows, for scipy's least squares."""
    return np.vstack([a, np.sqrt(damping) * np.eye(a.shape[1])]) if damping > 0 else a


def _stacked_rhs(b, damping: float, pull: float, prev) -> np.ndarray:
    if damping <= 0:
        return b
    return np.concatenate([b, pull / np.sqrt(damping) * prev])


def _scipy_frame(a, b, damping, pull, prev, lo, hi) -> np.ndarray:
    """One frame by scipy's ``lsq_linear`` on the stacked system (the fallback of :func:`solve_weights`)."""
    from scipy.optimize import lsq_linear
    prev = np.zeros(a.shape[1]) if prev is None else prev
    return lsq_linear(_stacked(a, damping), _stacked_rhs(b, damping, pull, prev), bounds=(lo, hi),
                      method="bvls").x


def solve_weights_scipy(positions, targets, rest, *, lower=0.0, upper=1.0, exclude=(), ridge: float = RIDGE,
                        temporal: float = TEMPORAL, method: str = "trf") -> np.ndarray:
    """The same objective as :func:`solve_weights`, frame by frame with scipy's ``lsq_linear`` (``method``), every
    marker present: the baseline of ``bench/bench_retarget.py`` and the tests' oracle."""
    from scipy.optimize import lsq_linear
    positions, targets, rest = (np.asarray(x, dtype=np.float64) for x in (positions, targets, rest))
    n_shapes = targets.shape[0]
    lo, hi = _bounds(lower, n_shapes, "lower"), _bounds(upper, n_shapes, "upper")
    active = np.ones(n_shapes, dtype=bool)
    active[list(exclude)] = False
    index = np.flatnonzero(active)
    a = (targets[index] - rest).reshape(index.size, -1).T
    scale = float(np.mean((a ** 2).sum(0)))
    damping, pull = (ridge + temporal) * scale, temporal * scale
    stacked = _stacked(a, damping)
    out = np.zeros((positions.shape[0], n_shapes))
    prev = None
    for frame, b in enumerate((positions - rest).reshape(positions.shape[0], -1)):
        for _ in range(2 if prev is None else 1):
            rhs = _stacked_rhs(b, damping, pull, np.zeros(index.size) if prev is None else prev)
            prev = lsq_linear(stacked, rhs, bounds=(lo[index], hi[index]), method=method).x
        out[frame, index] = prev
    return out


# ==========================================================================================================
# The character's side: bound points, virtual markers, takes from weights

@dataclass
class BoundPoints:
    """Markers bound to a character mesh: ``rest`` (M, 3) their nearest surface points, ``deltas`` (K, M, 3) what
    each shape key moves those points by, ``distance`` (M,) how far each marker was from the surface."""

    rest: np.ndarray
    deltas: np.ndarray
    distance: np.ndarray
    triangle: np.ndarray
    barycentric: np.ndarray

    def targets(self, rest=None) -> np.ndarray:
        """(K, M, 3) where each shape puts the markers: ``rest`` (default: the surface points) plus its delta.
        Pass the markers' own rest positions to solve displacements from the actor's neutral, not the mesh's."""
        return (self.rest if rest is None else np.asarray(rest, dtype=np.float64)) + self.deltas


def bound_points(vertices, triangles, deltas, markers, surface=None) -> BoundPoints:
    """Bind ``markers`` (M, 3, already aligned into the mesh's space) to their nearest points on the mesh
    (``vertices`` (N, 3), ``triangles`` (T, 3)); ``deltas`` (K, N, 3) the shape keys' offsets from the basis,
    interpolated barycentrically at those points. ``surface``: a prebuilt ``core.surface.SurfaceIndex``."""
    from .surface import SurfaceIndex
    deltas = np.asarray(deltas, dtype=np.float64)
    surface = surface or SurfaceIndex(vertices, triangles)
    closest, triangle, barycentric, distance = surface.nearest(markers)
    corners = surface.triangles[triangle]                                              # (M, 3)
    if deltas.ndim != 3 or deltas.shape[1:] != surface.vertices.shape:
        raise ValueError(f"deltas must be (shapes, {surface.vertices.shape[0]}, 3), got {deltas.shape}")
    at_points = np.einsum("mc,kmcj->kmj", barycentric, deltas[:, corners, :])
    return BoundPoints(closest, at_points, distance, triangle, barycentric)


def sample_face_layout() -> tuple[list[str], np.ndarray, dict[str, list[str]]]:
    """(labels, vertex indices, region → labels) of the 41 AnimFace markers on the sample face
    (``core.sample_face.animface_landmarks``), regions assigned as *Auto Regions* does: a take made from ARKit
    weights has the layout, names and regions of a real capture."""
    from .regions import auto_assign
    from .sample_face import animface_landmarks, load_sample_face
    landmarks = animface_landmarks(load_sample_face())
    labels = list(landmarks)
    return labels, np.array([landmarks[label] for label in labels]), auto_assign(labels).region_map()


def sample_face_reference(labels, regions) -> list[str]:
    """The head-stabilisation markers of that layout (skull-fixed names: the bridge and the nose)."""
    from .regions import guess_reference_markers
    return guess_reference_markers(labels, [label for members in regions.values() for label in members])


def virtual_markers(weights, vertices, deltas, vertex_indices) -> np.ndarray:
    """(F, M, 3): the blendshape sum ``vertices + Σ wₖ deltasₖ`` at ``vertex_indices`` only (NaN weight rows give
    NaN frames)."""
    weights = np.asarray(weights, dtype=np.float64)
    vertex_indices = np.asarray(vertex_indices)
    at = np.asarray(deltas, dtype=np.float64)[:, vertex_indices, :]                   # (K, M, 3)
    if weights.ndim != 2 or weights.shape[1] != at.shape[0]:
        raise ValueError(f"weights must be (frames, {at.shape[0]}), got {weights.shape}")
    return np.asarray(vertices, dtype=np.float64)[vertex_indices] + np.einsum("fk,kmj->fmj", weights, at)


def weights_to_take(weights, vertices, deltas, vertex_indices, labels, rate: float, *, samples=None, head=None,
                    first_frame: int = 1, source_path: str = ""):
    """A marker ``Take`` from per-row shape weights (R, K): virtual markers at ``vertex_indices`` (mesh units =
    the take's, metres for the sample face), one frame per sample. ``samples`` (R,) each row's sample index (default
    0..R-1): the samples no row fills (dropped frames) become gaps, every marker missing. ``head`` (R, 3)
    yaw/pitch/roll in radians is not applied to the markers: it goes into ``metadata["head_rotation"]`` (n, 3),
    NaN on dropped frames, for the take's head empty."""
    from .mocap import Take
    weights = np.asarray(weights, dtype=np.float64)
    rows = weights.shape[0]
    samples = np.arange(rows) if samples is None else np.asarray(samples, dtype=np.int64)
    if samples.shape != (rows,) or (rows and (samples[0] != 0 or (np.diff(samples) <= 0).any())):
        raise ValueError("samples must increase from 0, one per weight row")
    n = int(samples[-1]) + 1 if rows else 0
    positions = np.full((n, len(labels), 3), np.nan)
    positions[samples] = virtual_markers(weights, vertices, deltas, vertex_indices)
    metadata = {"dropped_frames": n - rows}
    if head is not None:
        head = np.asarray(head, dtype=np.float64)
        if head.shape != (rows, 3):
            raise ValueError(f"head rotation must be ({rows}, 3) yaw/pitch/roll, got {head.shape}")
        dense = np.full((n, 3), np.nan)
        dense[samples] = head
        metadata["head_rotation"] = dense
    return Take(labels=list(labels), positions=positions, rate=rate, first_frame=first_frame, source_units="m",
                source_path=source_path, metadata=metadata)


def marker_residuals(positions, targets, rest, weights) -> np.ndarray:
    """(F, M) distance of each marker from where ``weights`` (F, K) put it (``rest + Σ wₖ (targetsₖ − rest)``);
    NaN where the marker or a weight is missing."""
    fitted = np.asarray(rest) + np.einsum("fk,kmj->fmj", np.asarray(weights, dtype=np.float64),
                                          np.asarray(targets) - np.asarray(rest))
    return np.linalg.norm(np.asarray(positions) - fitted, axis=2)


def region_residuals(residual, labels, regions) -> dict[str, float]:
    """RMS of per-marker residuals (F, M) over each region's markers and all frames (NaN ignored); regions with no
    marker among ``labels`` are left out; ``"all"`` is every marker."""
    residual = np.asarray(residual, dtype=np.float64)
    index = {label: i for i, label in enumerate(labels)}
    out = {}
    for region, members in regions.items():
        rows = [index[m] for m in members if m in index]
        values = residual[:, rows]
        if rows and np.isfinite(values).any():
            out[region] = float(np.sqrt(np.nanmean(values ** 2)))
    if np.isfinite(residual).any():
        out["all"] = float(np.sqrt(np.nanmean(residual ** 2)))
    return out
