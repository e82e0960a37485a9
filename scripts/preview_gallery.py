"""Render the face previews to look at: on each AnimFace take, the sample face (and the demo head) at the jaw's
widest opening and the brows' highest raise, before and after the issue's edit (+2 sigma on the jaw's first
blendshape over frames 300-420, forehead and eyes locked, propagated).

Run from the repository root: ``.venv/bin/python scripts/preview_gallery.py [OUT]`` (default ``build/gallery``);
it prints each image's path and what it measured. ``... OUT TAKE FACE`` renders one take (JawMoCap, CheeksMoCap,
EyebrowsMoCap) on one face (SAMPLE_FACE, DEMO_HEAD). Needs ../shared/data.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bench.common import SHARED_DATA  # noqa: E402
from cli import headless  # noqa: E402

bpy = headless.bpy


def _op(operator, **props):
    result = operator(**props)
    if 'FINISHED' not in result:
        raise RuntimeError(f"{operator.idname()} returned {result}")


def frame_where(obj, model, region, direction):
    """The projected frame where ``region``'s markers are furthest along Z ``direction``."""
    blend_data = headless.addon_module("operators.blend_data")
    model_ops = headless.addon_module("operators.model")
    snapshot = model_ops.load_stored(obj, headless.addon_module("schema").SNAPSHOT_KEY)
    frames = snapshot["frames"]
    values = blend_data.read_shape_key_values(obj.data.shape_keys, model.names, frames)
    markers = model.reconstruct(model.values_to_weights(values)).reshape(len(frames), -1, 3)
    rows = [model.model_labels.index(m) for m in model.regions[region]]
    return int(frames[np.argmax(direction * markers[:, rows, 2].mean(axis=1))])


def jaw_edit(obj, model, first=300, last=420, sigmas=2.0):
    """The issue's edit: +``sigmas`` on the jaw's first blendshape over ``first``..``last`` (a smooth bump)."""
    blend_data = headless.addon_module("operators.blend_data")
    name = model.names[model.region_components["jaw"][0]]
    fcurve = blend_data.find_fcurve(obj.data.shape_keys, blend_data.shape_key_data_path(name))
    frames, values = blend_data.read_fcurve_keys(fcurve)
    bump = sigmas * np.clip(np.sin(np.pi * (frames - first) / (last - first)), 0, None) * \
        ((frames >= first) & (frames <= last))
    blend_data.write_keys(fcurve, frames, values + bump)


def main(out: Path, takes=("JawMoCap", "CheeksMoCap", "EyebrowsMoCap"), faces=("SAMPLE_FACE", "DEMO_HEAD")) -> None:
    headless.enable_addon()
    model_ops = headless.addon_module("operators.model")
    out.mkdir(parents=True, exist_ok=True)
    for take in takes:
        for face in faces:
            bpy.ops.wm.read_homefile(use_empty=True)
            _op(bpy.ops.import_anim.facial_mocap, filepath=str(SHARED_DATA / "animface" / f"{take}.c3d"),
                stabilize=True)
            coll = next(c for c in bpy.data.collections if c.get("orthoface_take"))
            _op(bpy.ops.orthoface.auto_regions, take=coll.name)
            _op(bpy.ops.orthoface.build_model, take=coll.name)
            obj = bpy.data.objects[f"{coll.name} Model"]
            _op(bpy.ops.orthoface.project_take, take=coll.name, model=obj.name)
            model = model_ops.get_model(obj)
            _op(bpy.ops.orthoface.bind_face_mesh, model=obj.name, default_face=face)
            print(f"{take} {face}: {bpy.data.objects[f'{obj.name} Face']['orthoface_face_alignment']}")
            _op(bpy.ops.orthoface.show_comparison, model=obj.name)
            for what, region, direction in (("jaw", "jaw", -1.0), ("brow", "left_eyebrow", 1.0)):
                frame = frame_where(obj, model, region, direction)
                path = out / f"{take}_{face.lower()}_{what}_{frame}.png"
                _op(bpy.ops.orthoface.render_preview, model=obj.name, frame_start=frame, filepath=str(path))
                print(f"  {what} frame {frame}: {path}")
            if take == "JawMoCap":
                jaw_edit(obj, model)
                obj.orthoface.lock_forehead = True
                obj.orthoface.lock_left_eye = obj.orthoface.lock_right_eye = True
                _op(bpy.ops.orthoface.propagate_edits, model=obj.name)
                path = out / f"{take}_{face.lower()}_edit_360.png"
                _op(bpy.ops.orthoface.render_preview, model=obj.name, frame_start=360, filepath=str(path))
                print(f"  +2 sigma jaw edit, frame 360: {path}")


if __name__ == "__main__":
    out = Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT / "build" / "gallery"
    if len(sys.argv) > 3:
        main(out, (sys.argv[2],), (sys.argv[3],))
    else:
        main(out)
