"""Live Link Face (iPhone ARKit) CSVs: import onto a character or into a marker take, export a character's weights.

**Import** goes through *Import Facial Mocap* (``import_anim.facial_mocap``): a ``.csv`` whose header is a Live
Link header (either form, ``core.livelink``) comes here. The rate is inferred from the timecodes (the frame-number
form has none: 60 Hz assumed) unless ``livelink_rate`` overrides it; the report says which was used and how many
frames the phone dropped. Sample ``i`` sits on frame ``1 + i`` (*Set Scene Rate*) or at its time in the scene's
rate.

- With ``character``: the weights become that character's shape-key F-curves (``core.retarget`` name rules or the
  JSON mapping), one key per received frame, so a dropped frame has no key and the curve interpolates across it.
  An existing shape-key action is kept as a backup first. ``rotate_character`` keys the head's yaw/pitch/roll on
  the character object's rotation (about Z, X and Y: Blender's up, right and forward axes; radians, as ARKit).
- Without: the weights drive the sample face (``core.sample_face``) and its 41 marker places
  (``core.retarget.sample_face_layout``, AnimFace's labels and regions) become a marker take, so the whole
  OrthoFace loop applies (model, edits, propagation, retarget). A dropped frame is a gap. The head rotation is not
  baked into the markers: it is keyed on the take's head empty (as if stabilised), about the bridge and nose
  markers' centre, so *Export* with *Restore Head Motion* puts it back.

**Export** (``export_anim.livelink_csv``): the character's mapped shape keys, sampled on every scene frame from its
first key to its last, as ARKit weights (a split shape's sides averaged; shapes it lacks are 0) in the app's own
form, timecodes at the scene's whole frame rate; head and eye rotations are written as 0.

Nothing changes when a file, the character or the mapping is refused.
"""

from __future__ import annotations

import os
from types import SimpleNamespace

import bpy
import numpy as np
from bpy.props import StringProperty
from bpy_extras.io_utils import ExportHelper

from .. import schema
from ..core import axes, livelink, retarget
from ..core.sample_face import load_sample_face
from . import backups, blend_data
from . import regions as regions_ops
from .base import OrthoFaceOperator, object_mode_poll
from .retarget import RetargetError, character_mapping, character_object
from .take_data import ImportPlan, build_take, scene_rate, take_markers


def _cannot(filepath: str, error) -> RetargetError:
    reason = str(error)
    if reason.startswith(f"{filepath}: "):
        reason = reason[len(filepath) + 2:]
    return RetargetError(f"Cannot import {os.path.basename(filepath)}: {reason}")


def read_recording(filepath: str, rate: float = 0.0) -> livelink.LiveLinkTake:
    try:
        return livelink.read(filepath, rate=rate or None)
    except (livelink.LiveLinkFormatError, ValueError) as error:
        raise _cannot(filepath, error) from error


def _timing(recording, scene, set_scene_rate: bool):
    """(scene fps to set or None, frame of each received row, frame of every sample)."""
    try:
        fps = axes.fps_for_rate(recording.rate) if set_scene_rate else None
    except ValueError as error:
        raise RetargetError(f"{recording.rate:g} Hz: {error}") from error
    start, step = axes.import_timing(recording.rate, 1, None if set_scene_rate else scene_rate(scene))
    every = axes.sample_frames(start, step, recording.n_samples)
    return fps, step, every[recording.samples], every


def head_rotations(head) -> np.ndarray:
    """(R, 3, 3) rotations from yaw/pitch/roll (R, 3) radians: about Z (up), X (right), Y (forward), in that
    order of application reversed (R = Rz(yaw) Rx(pitch) Ry(roll))."""
    from scipy.spatial.transform import Rotation
    return Rotation.from_euler("ZXY", np.asarray(head, dtype=np.float64)).as_matrix()


class LiveLinkPlan(SimpleNamespace):
    """What a Live Link import writes: ``recording``, the frames, and either ``character`` (+ ``mapping``,
    ``values``) or ``take`` (an ImportPlan of the sample face's markers)."""


def plan_livelink(filepath: str, scene, *, character: str = "", mapping_path: str = "", rate: float = 0.0,
                  set_scene_rate: bool = True, rotate_character: bool = False) -> LiveLinkPlan:
    """Read and validate; changes nothing."""
    recording = read_recording(filepath, rate)
    fps, step, row_frames, every = _timing(recording, scene, set_scene_rate)
    name = os.path.splitext(os.path.basename(filepath))[0] or "Live Link"
    if character:
        obj = character_object(character)
        mapping = character_mapping(obj, mapping_path)
        return LiveLinkPlan(recording=recording, fps=fps, frames=row_frames, character=obj, mapping=mapping,
                            values=mapping.character_weights(recording.weights), take=None, name=name,
                            rotate=rotate_character)
    face = load_sample_face()
    labels, vertices, layout_regions = retarget.sample_face_layout()
    reference_labels = retarget.sample_face_reference(labels, layout_regions)
    mapping = retarget.map_shapes(face.expression_names)
    take = retarget.weights_to_take(mapping.character_weights(recording.weights), face.vertices, face.deltas,
                                    vertices, labels, recording.rate, samples=recording.samples,
                                    head=recording.head, source_path=str(filepath))
    rotations = np.full((recording.n_samples, 3, 3), np.nan)
    rotations[recording.samples] = head_rotations(recording.head)
    reference = [labels.index(m) for m in reference_labels]
    pivot = face.vertices[vertices[reference]].mean(axis=0)
    translations = pivot - np.einsum("fij,j->fi", rotations, pivot)
    motion = SimpleNamespace(rotations=rotations, translations=translations)
    plan = ImportPlan(name=name, take=take, positions=take.positions, frames=every, frame_step=step, up_axis="Z",
                      scale=1.0, scene_fps=fps, motion=motion, reference=reference_labels)
    return LiveLinkPlan(recording=recording, fps=fps, frames=row_frames, character=None, take=plan, name=name)


def apply_livelink(context, plan: LiveLinkPlan) -> str:
    """Write a plan; returns what it did, for the report."""
    recording = plan.recording
    dropped = f", {recording.dropped} dropped frame(s)" if recording.dropped else ""
    rate = f"{recording.rate:g} Hz ({recording.rate_source})"
    if plan.character is None:
        coll = build_take(context, plan.take)
        _, _, layout_regions = retarget.sample_face_layout()
        region_of = {label: region for region, labels in layout_regions.items() for label in labels}
        for marker in take_markers(coll):
            regions_ops.set_marker_region(marker, region_of.get(schema.marker_label(marker), ""))
        return (f"Imported Live Link take '{coll.name}' through the sample face: 41 markers, {recording.n_samples} "
                f"frames at {rate}{dropped}{' (gaps)' if recording.dropped else ''}; head rotation on its head empty")
    obj = plan.character
    kept = backups.keep_backup(obj, "before Live Link import")
    blend_data.write_shape_key_values(obj.data.shape_keys, plan.mapping.shapes, plan.frames, plan.values,
                                      ["Live Link"] * len(plan.mapping), action_name=f"{obj.name} Shape Keys")
    if plan.rotate:
        obj.rotation_mode = 'XYZ'
        from mathutils import Matrix
        base = np.asarray(obj.matrix_basis.to_3x3().normalized())
        eulers = np.array([Matrix((r @ base).tolist()).to_euler('XYZ') for r in head_rotations(recording.head)])
        blend_data.write_locations([obj], plan.frames, eulers[:, None, :], data_path="rotation_euler")
    if plan.fps is not None:
        context.scene.render.fps, context.scene.render.fps_base = plan.fps
        context.scene.frame_start, context.scene.frame_end = int(plan.frames[0]), int(np.ceil(plan.frames[-1]))
    unmatched = [name for name in retarget.ARKIT_NAMES if name not in set(plan.mapping.arkit)]
    return (f"Imported Live Link weights onto '{obj.name}': {len(plan.mapping)} shape keys, {len(plan.frames)} "
            f"frames at {rate}{dropped}{' (no key there)' if recording.dropped else ''}"
            + (f"; ARKit shapes it lacks: {', '.join(unmatched)}" if unmatched else "")
            + (f"; {backups.kept_message(kept)}" if kept else ""))


# ----------------------------------------------------------------------------------------------------------
# Export

def plan_export(context, character: str) -> tuple[np.ndarray, int, np.ndarray]:
    """(ARKit weights (F, 52), whole fps, frames) of the character's shape-key animation; changes nothing."""
    obj = character_object(character)
    mapping = character_mapping(obj)
    key = obj.data.shape_keys
    span = None
    fcurves = blend_data.fcurve_collection(key)
    paths = {blend_data.shape_key_data_path(name) for name in mapping.shapes}
    if fcurves is not None:
        keyed = [f.range() for f in fcurves if f.data_path in paths and len(f.keyframe_points)]
        if keyed:
            span = (min(r[0] for r in keyed), max(r[1] for r in keyed))
    if span is None:
        raise RetargetError(f"Character '{obj.name}' has no keyed ARKit shape keys to export")
    fps = scene_rate(context.scene)
    if abs(fps - round(fps)) > 1e-6:
        raise RetargetError(f"Live Link timecodes need a whole frame rate; the scene runs at {fps:.4g} fps")
    frames = np.arange(np.floor(span[0]), np.ceil(span[1]) + 1)
    values = blend_data.read_shape_key_values(key, mapping.shapes, frames)
    return np.clip(mapping.arkit_weights(values), 0.0, 1.0), int(round(fps)), frames


class EXPORT_ANIM_OT_livelink_csv(OrthoFaceOperator, bpy.types.Operator, ExportHelper):
    """Write a character's ARKit shape-key animation as a Live Link Face CSV (for Unreal, Unity or the phone)"""
    bl_idname = "export_anim.livelink_csv"
    bl_label = "Export Live Link Face CSV"
    bl_options = {'REGISTER'}

    filename_ext = ".csv"
    filter_glob: StringProperty(default="*.csv", options={'HIDDEN'})
    character: StringProperty(name="Character", default="",
                              description="Mesh object whose ARKit shape keys to export (empty: the Character "
                                          "box's)")

    @classmethod
    def poll(cls, context):
        return object_mode_poll(cls, context)

    def run(self, context):
        settings = getattr(context.scene, "orthoface", None)
        name = self.character or (settings.character if settings is not None else "")
        weights, fps, frames = plan_export(context, name)
        try:
            livelink.write(self.filepath, weights, fps, start_seconds=float(frames[0]) / fps)
        except (OSError, ValueError) as error:
            raise RetargetError(f"Cannot write {self.filepath}: {error}") from error
        self.report({'INFO'}, f"Wrote {len(frames)} frames of '{name}' at {fps} fps to {self.filepath}")
        return {'FINISHED'}


classes = (EXPORT_ANIM_OT_livelink_csv,)
register, unregister = bpy.utils.register_classes_factory(classes)
