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
