"""The sample face: the ICT-FaceKit generic neutral face with its 53 expressions, shipped in ``data/ict_face.npz``.

ICT-FaceKit (github.com/ICT-VGL/ICT-FaceKit, FaceXModel), Copyright (c) 2020 USC Institute for Creative
Technologies, MIT licence (``data/ICT-FaceKit-LICENSE.txt``). The face area only: 9,409 vertices, 18,460
triangles. ``scripts/build_sample_face.py`` writes the file from the original: Blender's axes and metres (Z up,
the face looking toward -Y and its left at +X, like an imported take), the neutral and the deltas as int16 steps
of :data:`QUANTUM` (0.01 mm: at most 0.005 mm off per coordinate, measured in tests/core/test_sample_face.py).

Expressions carry ARKit's names (:data:`ARKIT_NAMES`, the order Live Link Face writes them). ICT splits two of
ARKit's shapes into halves (``browInnerUp_L/_R``, ``cheekPuff_L/_R``): their ARKit shape is the sum of the
halves, and the halves stay available (:attr:`SampleFace.ict_deltas`). ICT has no tongue, so ``tongueOut``
(:data:`MISSING_ARKIT_NAMES`) has no shape.

:func:`load_sample_face` reads the file without pickle and checks every member before it is used.
"""

from __future__ import annotations

import functools
import re
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

FORMAT_VERSION = 1
QUANTUM = 1e-5                       # metres per int16 step: 0.01 mm
DATA_FILE = Path("data") / "ict_face.npz"
LICENSE_FILE = Path("data") / "ICT-FaceKit-LICENSE.txt"
ROOT = Path(__file__).resolve().parent.parent
N_VERTICES, N_TRIANGLES, N_ICT_EXPRESSIONS = 9409, 18460, 53
ATTRIBUTION = ("ICT-FaceKit generic neutral face and expressions, Copyright (c) 2020 USC Institute for Creative "
               "Technologies, MIT licence")

# ARKit's 52 blendshapes in the order Live Link Face records them.
ARKIT_NAMES = (
    "eyeBlinkLeft", "eyeLookDownLeft", "eyeLookInLeft", "eyeLookOutLeft", "eyeLookUpLeft", "eyeSquintLeft",
    "eyeWideLeft", "eyeBlinkRight", "eyeLookDownRight", "eyeLookInRight", "eyeLookOutRight", "eyeLookUpRight",
    "eyeSquintRight", "eyeWideRight", "jawForward", "jawLeft", "jawRight", "jawOpen", "mouthClose", "mouthFunnel",
    "mouthPucker", "mouthLeft", "mouthRight", "mouthSmileLeft", "mouthSmileRight", "mouthFrownLeft",
    "mouthFrownRight", "mouthDimpleLeft", "mouthDimpleRight", "mouthStretchLeft", "mouthStretchRight",
    "mouthRollLower", "mouthRollUpper", "mouthShrugLower", "mouthShrugUpper", "mouthPressLeft", "mouthPressRight",
    "mouthLowerDownLeft", "mouthLowerDownRight", "mouthUpperUpLeft", "mouthUpperUpRight", "browDownLeft",
    "browDownRight", "browInnerUp", "browOuterUpLeft", "browOuterUpRight", "cheekPuff", "cheekSquintLeft",
    "cheekSquintRight", "noseSneerLeft", "noseSneerRight", "tongueOut",
)
MISSING_ARKIT_NAMES = ("tongueOut",)
# ARKit shapes that ICT splits into a left and a right half.
SPLIT_ARKIT_NAMES = ("browInnerUp", "cheekPuff")

# member -> (dtype kinds, shape); "E" is the number of ICT expressions.
MEMBERS = {
    "format_version": ("iu", ()),
    "vertices": ("i", (N_VERTICES, 3)),
    "triangles": ("iu", (N_TRIANGLES, 3)),
    "ict_names": ("U", ("E",)),
    "deltas": ("i", ("E", N_VERTICES, 3)),
    "quantum": ("f", ()),
}


def arkit_name(ict_name: str) -> str:
    """ARKit's name for an ICT expression: ``eyeBlink_L`` → ``eyeBlinkLeft``; a split half → its whole
    (``browInnerUp_R`` → ``browInnerUp``)."""
    stem = re.sub(r"_[LR]$", "", ict_name)
    if stem in SPLIT_ARKIT_NAMES:
        return stem
    return re.sub(r"_L$", "Left", re.sub(r"_R$", "Right", ict_name))


@dataclass(frozen=True)
class SampleFace:
    """The sample face in Blender's axes and metres. ``vertices`` (N, 3), ``triangles`` (T, 3) int64,
    ``expression_names`` the ARKit names ICT has (51, in :data:`ARKIT_NAMES` order), ``deltas`` (51, N, 3)
    offsets from the neutral; ``ict_names`` / ``ict_deltas`` the 53 shapes as ICT stores them (halves kept)."""

    vertices: np.ndarray
    triangles: np.ndarray
    expression_names: tuple[str, ...]
    deltas: np.ndarray
    ict_names: tuple[str, ...]
    ict_deltas: np.ndarray

    def expression(self, name: str) -> np.ndarray:
        """(N, 3) offsets of the ARKit expression ``name``; KeyError naming the known ones otherwise."""
        if name not in self.expression_names:
            missing = " (ICT has no tongue)" if name in MISSING_ARKIT_NAMES else ""
            raise KeyError(f"the sample face has no expression {name!r}{missing}; it has "
                           f"{', '.join(self.expression_names)}")
        return self.deltas[self.expression_names.index(name)]

    def shaped(self, weights: dict[str, float]) -> np.ndarray:
        """(N, 3) vertices with ARKit expression weights applied (the blendshape sum)."""
        out = self.vertices.copy()
        for name, weight in weights.items():
            out += float(weight) * self.expression(name)
        return out


def _damaged(path, problem: str) -> ValueError:
    return ValueError(f"sample face {path} is damaged: {problem}")


def _checked(path, data) -> dict[str, np.ndarray]:
    sizes: dict[str, int] = {}
    arrays = {}
    for name, (kinds, shape) in MEMBERS.items():
        if name not in data.files:
            raise _damaged(path, f"it has no {name!r}")
        array = data[name]
        if array.dtype.kind not in kinds or array.dtype.hasobject:
            raise _damaged(path, f"{name!r} has dtype {array.dtype}")
        if array.ndim != len(shape) or any(
                sizes.setdefault(want, got) != got if isinstance(want, str) else want != got
                for want, got in zip(shape, array.shape, strict=False)):
            raise _damaged(path, f"{name!r} has shape {array.shape}, expected {shape}")
        arrays[name] = array
    if int(arrays["format_version"]) != FORMAT_VERSION:
        raise _damaged(path, f"format version {int(arrays['format_version'])}, this add-on reads {FORMAT_VERSION}")
    quantum = float(arrays["quantum"])
    if not 0 < quantum <= 1e-3:
        raise _damaged(path, f"quantum {quantum!r} m is not a small positive step")
    triangles = arrays["triangles"].astype(np.int64)
    if triangles.min() < 0 or triangles.max() >= N_VERTICES:
        raise _damaged(path, f"triangles index vertices outside 0..{N_VERTICES - 1}")
    if (np.diff(np.sort(triangles, axis=1), axis=1) == 0).any():
        raise _damaged(path, "a triangle repeats a vertex")
    ict_names = tuple(str(n) for n in arrays["ict_names"])
    if len(set(ict_names)) != len(ict_names):
        raise _damaged(path, "an expression name repeats")
    unknown = [n for n in ict_names if arkit_name(n) not in ARKIT_NAMES]
    if unknown:
        raise _damaged(path, f"expression {unknown[0]!r} has no ARKit name")
    return {"vertices": arrays["vertices"].astype(np.float64) * quantum, "triangles": triangles,
            "ict_names": ict_names, "ict_deltas": arrays["deltas"].astype(np.float64) * quantum}


def load_sample_face(path=None) -> SampleFace:
    """The sample face from ``path`` (default: the shipped ``data/ict_face.npz``), checked; ValueError naming
    what is wrong with a damaged file. The default is cached (its arrays are read-only)."""
    if path is None:
        return _shipped()
    return _load(Path(path))


@functools.cache
def _shipped() -> SampleFace:
    face = _load(ROOT / DATA_FILE)
    for array in (face.vertices, face.triangles, face.deltas, face.ict_deltas):
        array.flags.writeable = False
    return face


def _load(path: Path) -> SampleFace:
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = _checked(path, data)
    except ValueError:
        raise
    except (OSError, EOFError, KeyError, RuntimeError, zipfile.BadZipFile) as error:
        raise ValueError(f"sample face {path} cannot be read ({type(error).__name__}: {error})") from None
    ict_names, ict_deltas = arrays["ict_names"], arrays["ict_deltas"]
    names = tuple(n for n in ARKIT_NAMES if any(arkit_name(i) == n for i in ict_names))
    deltas = np.zeros((len(names), N_VERTICES, 3))
    for index, ict_name in enumerate(ict_names):
        deltas[names.index(arkit_name(ict_name))] += ict_deltas[index]
    return SampleFace(vertices=arrays["vertices"], triangles=arrays["triangles"], expression_names=names,
                      deltas=deltas, ict_names=ict_names, ict_deltas=ict_deltas)


# ------------------------------------------------------------------------------------------------------------------
# Where markers sit on the sample face, and the parts a preview adds (eyeballs, a mouth cavity)

# Frontal (x, z) places in metres of the AnimFace labels on the face's left (+X) side (right-side labels mirror
# them); each label's landmark is the front-most vertex within 2.5 mm of its place. Lip markers sit on the lips'
# outer surface, clear of the line where the lips meet.
ANIMFACE_LEFT_PLACES = {
    "ForeHead_M": (0.0, 0.080), "ForeHead_L": (0.030, 0.076), "Leyebrow_Inside": (0.015, 0.053),
    "Leyebrow_M": (0.032, 0.056), "Leyebrow_Outside": (0.048, 0.051), "Eyebrow_Center": (0.0, 0.046),
    "NoseTop": (0.0, 0.025), "NoseHead": (0.0, 0.004), "NoseHead_L": (0.013, -0.002), "Leye_Up": (0.032, 0.0445),
    "Leye_Down": (0.032, 0.026), "Leye_Inside": (0.017, 0.034), "Leye_Outside": (0.048, 0.036),
    "Lcheek_Up": (0.039, 0.012), "Lcheek_Down": (0.035, -0.018), "Lcheek_Outside": (0.056, 0.002),
    "Mouth_Up": (0.0, -0.027), "Mouth_UpL1": (0.012, -0.0285), "Mouth_Lend": (0.0255, -0.0338),
    "Mouth_DownL": (0.012, -0.0385), "Mouth_Down": (0.0, -0.0395), "Chin": (0.0, -0.066),
    "Chin_L1": (0.020, -0.062), "Chin_L2": (0.040, -0.050),
}
RIGHT_LABELS = {"ForeHead_L": "ForeHead_R", "Mouth_UpL1": "Mouth_UpR1", "Mouth_Lend": "Mouth_Rend",
                "Mouth_DownL": "Mouth_DownR", "Chin_L1": "Chin_R1", "Chin_L2": "Chin_R2",
                "NoseHead_L": "NoseHead_R", "Lcheek_Up": "Rcheek_up"}
LANDMARK_REACH = 0.0025
PART_NAMES = ("skin", "left_eyeball", "right_eyeball", "mouth_cavity")
LOOK_NAMES = ("skin", "lip", "eye", "iris", "mouth", "brow")
BROW_HALF_WIDTH = 0.0035                 # the brows drawn along the brow markers' arc, so brow edits read
EYEBALL_RADIUS = 0.0125


def animface_landmarks(face: SampleFace) -> dict[str, int]:
    """AnimFace label → the sample-face vertex where that marker sits (41 labels)."""
    places = dict(ANIMFACE_LEFT_PLACES)
    for label, (x, z) in ANIMFACE_LEFT_PLACES.items():
        if x > 0:
            places[RIGHT_LABELS.get(label, "R" + label[1:])] = (-x, z)
    out = {}
    for label, (x, z) in places.items():
        near = np.flatnonzero(np.hypot(face.vertices[:, 0] - x, face.vertices[:, 2] - z) < LANDMARK_REACH)
        out[label] = int(near[np.argmin(face.vertices[near, 1])])
    return out


def boundary_loops(triangles) -> list[np.ndarray]:
    """The mesh's open boundaries as vertex loops (the outline, the eye openings, the mouth opening)."""
    edges = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    _, inverse, counts = np.unique(np.sort(edges, axis=1), axis=0, return_inverse=True, return_counts=True)
    following = {int(a): int(b) for a, b in edges[counts[inverse.ravel()] == 1]}
    loops, seen = [], set()
    for start in following:
        if start in seen:
            continue
        loop, vertex = [], start
        while vertex not in seen:
            seen.add(vertex)
            loop.append(vertex)
            vertex = following[vertex]
        loops.append(np.array(loop))
    return loops


@dataclass(frozen=True)
class PreviewFace:
    """The sample face with what a preview needs: ``vertices`` (N + extra, 3) and ``triangles``, the face first
    (its N vertices unchanged, so the expression deltas apply to ``vertices[:N]``), then two eyeballs and a dark
    mouth cavity behind the lips, separate parts the markers never move; ``parts`` (per vertex, into
    :data:`PART_NAMES`), ``looks`` (per triangle, into :data:`LOOK_NAMES`), ``skin`` (the face's triangles)."""

    vertices: np.ndarray
    triangles: np.ndarray
    parts: np.ndarray
    looks: np.ndarray
    skin: np.ndarray


def preview_face(face: SampleFace) -> PreviewFace:
    """Eyeballs in the eye openings and a mouth cavity behind the mouth opening (see :class:`PreviewFace`)."""
    from .surface import uv_sphere

    v, n = face.vertices, len(face.vertices)
    openings = sorted(boundary_loops(face.triangles), key=len)[:3]            # two eyes, then the mouth
    eyes = sorted(openings[:2], key=lambda loop: -v[loop, 0].mean())           # the left eye (+X) first
    mouth = openings[2]
    pieces_v, pieces_t, parts = [v], [face.triangles], [np.zeros(n, np.int8)]
    offset = n
    unit, faces, _, _ = uv_sphere((0, 0, 0), 1.0)
    front = unit[:, [0, 2, 1]] * np.array([1.0, -1.0, 1.0])                    # the sphere's pole toward -Y
    for part, loop in enumerate(eyes, start=1):
        rim = v[loop]
        centre = rim.mean(axis=0) + np.array([0.0, EYEBALL_RADIUS - 0.0035, 0.0])
        cornea = 1.0 + 0.09 * np.clip((-front[:, 1] - 0.85) / 0.15, 0, 1)      # a bulge where the iris is
        pieces_v.append(centre + EYEBALL_RADIUS * front * cornea[:, None])
        pieces_t.append(faces[:, [0, 2, 1]] + offset)
        parts.append(np.full(len(unit), part, np.int8))
        offset += len(unit)
    lips = v[mouth]
    size = np.ptp(lips, axis=0)
    # Set back from the lips (its front 4 mm behind the opening), so that an open mouth shows darkness, not a ball.
    centre = lips.mean(axis=0) + np.array([0.0, 0.022, -0.008])
    pieces_v.append(centre + front * np.array([0.55 * size[0], 0.018, 0.022]))
    pieces_t.append(faces[:, [0, 2, 1]] + offset)
    parts.append(np.full(len(unit), 3, np.int8))
    vertices, triangles = np.vstack(pieces_v), np.vstack(pieces_t).astype(np.int64)
    parts = np.concatenate(parts)
    looks = np.zeros(len(triangles), np.int8)
    part = parts[triangles[:, 0]]
    centroid = vertices[triangles].mean(axis=1)
    # The lips: the face within 1.2 cm (frontally) of the mouth opening's outline, in front of it.
    lip_line = np.array([lips[:, 0], lips[:, 2]]).T
    from scipy.spatial import cKDTree

    distance, _ = cKDTree(lip_line).query(centroid[:, [0, 2]])
    lip_height = 0.0085 * np.clip(1 - (centroid[:, 0] / (0.62 * size[0])) ** 2, 0, 1)
    looks[(part == 0) & (distance < lip_height) & (centroid[:, 1] < lips[:, 1].max() + 0.004)] = 1
    for side in (1, 2):
        eye = part == side
        centre = vertices[parts == side].mean(axis=0)
        facing = (centre[1] - centroid[:, 1]) / EYEBALL_RADIUS
        looks[eye] = 2
        looks[eye & (facing > 0.88)] = 3
    looks[part == 3] = 4
    # The brows: a band along the arc through the AnimFace brow places (inside, middle, outside), each side.
    arc = np.array([ANIMFACE_LEFT_PLACES[f"Leyebrow_{p}"] for p in ("Inside", "M", "Outside")])
    for side in (1.0, -1.0):
        x = side * centroid[:, 0]
        along = (x > arc[0, 0] - 0.004) & (x < arc[2, 0] + 0.004)
        height = np.interp(x, arc[:, 0], arc[:, 1])
        front = centroid[:, 1] < np.interp(x, [0.0, 0.06], [-0.09, -0.06])
        looks[(part == 0) & along & front & (np.abs(centroid[:, 2] - height) < BROW_HALF_WIDTH)] = 5
    return PreviewFace(vertices=vertices, triangles=triangles, parts=parts, looks=looks,
                       skin=np.flatnonzero(part == 0))


def template(face: SampleFace | None = None):
    """The sample face as an alignment template (``core.align.Template``): its AnimFace landmarks, and the
    centroid of each standard region's landmarks."""
    from .align import Template
    from .regions import auto_assign

    face = face or load_sample_face()
    landmarks = {label: face.vertices[index] for label, index in animface_landmarks(face).items()}
    regions = auto_assign(list(landmarks)).region_map()
    places = {region: np.mean([landmarks[label] for label in labels], axis=0) for region, labels in regions.items()}
    return Template("sample face", face.vertices, face.triangles, np.arange(len(face.triangles)), landmarks, places)
