"""Writes ``data/ict_face.npz``, the sample face the extension ships, from the ICT-FaceKit copy in ../shared/data.

Run from the repository root: ``.venv/bin/python scripts/build_sample_face.py [ICT_FOLDER]``. It converts the face
to Blender's axes and metres (ICT is Y up, facing +Z, in cm: Blender x, -z, y, Z up, facing -Y), quantises the
neutral and the 53 expression deltas to int16 steps of ``core.sample_face.QUANTUM`` (0.01 mm), and prints the
loss against the float32 source. ``core.sample_face.load_sample_face`` reads and checks the result.
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from core import sample_face  # noqa: E402

CM = 0.01


def to_blender(points_cm: np.ndarray) -> np.ndarray:
    x, y, z = np.moveaxis(np.asarray(points_cm, dtype=np.float64) * CM, -1, 0)
    return np.stack([x, -z, y], axis=-1)


def main(source: Path) -> None:
    with np.load(source / "ict_face_expressions.npz", allow_pickle=False) as ict:
        neutral, triangles = ict["neutral"], ict["triangles"]
        names, deltas = ict["expression_names"], ict["deltas"]
    vertices = to_blender(neutral)
    offsets = to_blender(deltas)
    q_vertices = np.round(vertices / sample_face.QUANTUM).astype(np.int16)
    q_deltas = np.round(offsets / sample_face.QUANTUM).astype(np.int16)
    assert np.abs(vertices / sample_face.QUANTUM).max() < 32767 and np.abs(offsets / sample_face.QUANTUM).max() < 32767
    out = ROOT / sample_face.DATA_FILE
    np.savez_compressed(out, format_version=np.int64(sample_face.FORMAT_VERSION), vertices=q_vertices,
                        triangles=triangles.astype(np.uint16), ict_names=names.astype("<U16"), deltas=q_deltas,
                        quantum=np.float64(sample_face.QUANTUM))
    shutil.copyfile(source / "LICENSE", ROOT / sample_face.LICENSE_FILE)
    face = sample_face.load_sample_face(out)
    mm = 1000.0
    vertex_error = np.linalg.norm(face.vertices - vertices, axis=1) * mm
    delta_error = np.linalg.norm(face.ict_deltas - offsets, axis=2) * mm
    print(f"{out.relative_to(ROOT)}: {out.stat().st_size / 1024:.0f} KiB "
          f"(source {(source / 'ict_face_expressions.npz').stat().st_size / 1024:.0f} KiB)")
    print(f"neutral: max {vertex_error.max():.4f} mm; deltas: max {delta_error.max():.4f} mm, "
          f"RMS {np.sqrt((delta_error ** 2).mean()):.4f} mm "
          f"(largest delta {np.linalg.norm(offsets, axis=2).max() * mm:.1f} mm)")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT.parent / "shared" / "data" / "ict_face")
