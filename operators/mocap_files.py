"""Mocap files: import a take as animated marker empties, remove head motion, export.

How a take is stored is :mod:`schema` (its properties) and :mod:`operators.take_data` (its keys and gaps);
axes and timing are :mod:`core.axes`.

**Rate.** ``set_scene_rate=True`` sets the scene to the take's rate (``fps = round(rate)``,
``fps_base = fps / rate``, so 59.94 Hz is 60 / 1.001) and its frame range to the take's frame numbers:
sample ``i`` is keyed on frame ``first_frame + i``. ``set_scene_rate=False`` leaves the scene alone and keys
samples by time (:func:`core.axes.import_timing`), on the (usually fractional) frames.

**Errors.** Every operator reads and validates everything before it creates or changes anything; on bad input
it reports an ERROR with the reason and returns {'CANCELLED'} with the scene untouched.
"""

import os

import bpy
import numpy as np
from bpy.props import BoolProperty, CollectionProperty, EnumProperty, FloatProperty, IntProperty, StringProperty
from bpy_extras.io_utils import ExportHelper, ImportHelper

from .. import schema
from ..core import axes, mocap, regions, stabilize
from . import blend_data, playback, provenance
from .base import (
    OrthoFaceError,
    OrthoFaceOperator,
    TakeProperty,
    active_model_object,
    find_take,
    last_baked_take,
    object_mode_poll,
    take_poll,
    takes,
)
from .gapfill import filled_samples
from .take_data import (
    ImportPlan,
    build_take,
    collection_to_take,
    parent_to_head,
    read_take_positions,
    scene_rate,
    take_head,
    take_markers,
    take_sample_frames,
    write_head,
)

EXTENSIONS = (".c3d", ".trc", ".csv")
FILTER_GLOB = ";".join("*" + ext for ext in EXTENSIONS)


def parse_labels(text: str) -> list[str]:
    """'A, B,C' -> ['A', 'B', 'C'] (commas or semicolons; blanks dropped)."""
    return [part.strip() for part in text.replace(";", ",").split(",") if part.strip()]


def _cannot_import(filepath: str, error) -> OrthoFaceError:
    reason = str(error)
    if reason.startswith(f"{filepath}: "):       # core names the file first; say it once
        reason = reason[len(filepath) + 2:]
    return OrthoFaceError(f"Cannot import {os.path.basename(filepath)}: {reason}")


def _check_path(filepath: str) -> None:
    ext = os.path.splitext(filepath)[1].lower()
    if ext not in EXTENSIONS:
        raise OrthoFaceError(f"Unsupported file type '{ext or '(none)'}': expected {', '.join(EXTENSIONS)}")
    if not os.path.isfile(filepath):
        raise OrthoFaceError(f"File not found: {filepath}")


def read_take_header(filepath: str) -> mocap.TakeHeader:
    """What the file says about its take (labels, frames, rate), read without decoding any frame."""
    _check_path(filepath)
    try:
        return mocap.read_header(filepath)
    except (mocap.MocapFormatError, ValueError, OSError) as error:
        raise _cannot_import(filepath, error) from error


def read_take_file(filepath: str) -> mocap.Take:
    """Read and validate a mocap file; every problem becomes an OrthoFaceError with the reason."""
    _check_path(filepath)
    try:
        take = mocap.read(filepath)
    except (mocap.MocapFormatError, ValueError, OSError) as error:
        raise _cannot_import(filepath, error) from error
    if take.n_frames == 0 or take.n_markers == 0:
        raise OrthoFaceError(f"{os.path.basename(filepath)} holds {take.n_frames} frames of "
                             f"{take.n_markers} markers: nothing to import")
    labels = take.labels
    if any(not label for label in labels):
        raise OrthoFaceError(f"{os.path.basename(filepath)} has a marker without a label")
    duplicates = sorted({label for label in labels if labels.count(label) > 1})
    if duplicates:
        raise OrthoFaceError(f"{os.path.basename(filepath)} has duplicate marker labels: {', '.join(duplicates)}")
    if np.isinf(take.positions).any():
        raise OrthoFaceError(f"{os.path.basename(filepath)} has infinite coordinates")
    if np.isnan(take.positions).all():
        raise OrthoFaceError(f"{os.path.basename(filepath)} has no valid marker sample at all")
    return take


def plan_timing(header: mocap.TakeHeader, scene, set_scene_rate: bool, name: str = "The take"):
    """(fps or None, frame_start, frame_step, frames) of a take in this scene, checked against Blender's limits
    from the header alone: a take whose frames or rate Blender cannot hold is refused before it is decoded."""
    try:
        fps = axes.fps_for_rate(header.rate) if set_scene_rate else None
    except ValueError as error:
        raise OrthoFaceError(f"{name}: {error}; untick Set Scene Rate to key it by time in this scene's rate") \
            from error
    start, step = axes.import_timing(header.rate, header.first_frame, None if set_scene_rate else scene_rate(scene))
    last = start + step * (header.n_frames - 1)
    if not (np.isfinite(start) and np.isfinite(last)) or start < -axes.MAX_FRAME or last > axes.MAX_FRAME:
        raise OrthoFaceError(f"The take's {header.n_frames:,} frames {start:g}..{last:g} are outside Blender's frame "
                             f"range (-{axes.MAX_FRAME}..{axes.MAX_FRAME})")
    if header.n_frames > 1 and not float(np.float32(start + step)) > float(np.float32(start)):
        raise OrthoFaceError(f"At {header.rate:g} Hz in a {scene_rate(scene):g} fps scene, the take's samples fall "
                             f"{step:.3g} frames apart: Blender's keys cannot tell them apart")
    return fps, start, step, axes.sample_frames(start, step, header.n_frames)


def plan_stabilization(positions: np.ndarray, labels: list[str], reference: list[str],
                       reference_frame: int) -> stabilize.RigidMotion:
    """Run core.stabilize on Blender-space positions; problems become OrthoFaceError."""
    missing = [name for name in reference if name not in labels]
    if missing:
        raise OrthoFaceError(f"Reference markers not in the take: {', '.join(missing)}")
    if len(set(reference)) < 3:
        raise OrthoFaceError(f"Head stabilisation needs at least 3 reference markers, got {len(set(reference))}"
                             + (f" ({', '.join(reference)})" if reference else ""))
    indices = [labels.index(name) for name in reference]
    try:
        motion = stabilize.remove_rigid_motion(positions, indices, reference_frame)
    except ValueError as error:
        raise OrthoFaceError(f"Head stabilisation failed: {error}") from error
    if motion.invalid_frames.size == positions.shape[0]:
        raise OrthoFaceError("Head stabilisation failed: no frame has 3 valid reference markers")
    return motion


def default_reference(labels: list[str], selected_labels: list[str] | None = None,
                      modelled: list[str] | tuple = ()) -> list[str]:
    """The user's selected markers when there are 3 or more, else the name heuristic."""
    if selected_labels and len(selected_labels) >= 3:
        return list(selected_labels)
    return regions.guess_reference_markers(labels, modelled)


def plan_import(filepath: str, scene, *, up_axis: str = axes.DEFAULT_UP_AXIS, scale: float = 1.0,
                set_scene_rate: bool = True, stabilize_head: bool = False, reference_markers: str = "",
                reference_frame: int = 0) -> ImportPlan:
    if not np.isfinite(scale) or scale <= 0:
        raise OrthoFaceError(f"Scale must be positive, got {scale}")
    header = read_take_header(filepath)
    fps, start, step, frames = plan_timing(header, scene, set_scene_rate, os.path.basename(filepath))
    take = read_take_file(filepath)
    if (take.n_frames, take.first_frame) != (header.n_frames, header.first_frame):
        raise OrthoFaceError(f"{os.path.basename(filepath)}: its header promises {header.n_frames} frames from "
                             f"{header.first_frame}, its data holds {take.n_frames} from {take.first_frame}")
    positions = axes.to_blender(take.positions, up_axis, scale)
    empty = [label for m, label in enumerate(take.labels) if np.isnan(take.positions[:, m]).all()]
    plan = ImportPlan(name=os.path.splitext(os.path.basename(filepath))[0] or "Take", take=take,
                      positions=positions, frames=frames, frame_step=step, up_axis=up_axis, scale=scale,
                      scene_fps=fps, empty_markers=empty)
    if stabilize_head:
        reference = parse_labels(reference_markers) or default_reference(take.labels)
        plan.motion = plan_stabilization(positions, take.labels, reference, reference_frame)
        plan.positions = plan.motion.positions
        plan.reference = reference
        plan.reference_frame = reference_frame
    return plan


def _invalid_frames_text(invalid: np.ndarray, frames: np.ndarray) -> str:
    shown = ", ".join(f"{frames[i]:g}" for i in invalid[:8])
    more = f" and {invalid.size - 8} more" if invalid.size > 8 else ""
    return f"{invalid.size} frame(s) with fewer than 3 valid reference markers (not stabilised, no keys): " \
           f"{shown}{more}"


# ----------------------------------------------------------------------------------------------------------
# Operators

_UP_AXIS_ITEMS = (  # one per core.axes.UP_AXES
    ('Y', "Y Up", "The file is Y up (AnimFace, Maya, most capture systems): (x, y, z) -> Blender (x, -z, y)"),
    ('Z', "Z Up", "The file is already Z up: coordinates are kept"),
)


def _is_selected(obj, context) -> bool:
    try:
        return obj.select_get(view_layer=context.view_layer)
    except RuntimeError:          # not in this view layer (e.g. its collection is excluded)
        return False


class IMPORT_ANIM_OT_facial_mocap(OrthoFaceOperator, bpy.types.Operator, ImportHelper):
    """Import facial marker capture (.c3d, .trc, .csv) as a take: one animated empty per marker"""
    bl_idname = "import_anim.facial_mocap"
    bl_label = "Import Facial Mocap"
    bl_options = {'REGISTER', 'UNDO'}

    filename_ext = ".c3d"
    filter_glob: StringProperty(default=FILTER_GLOB, options={'HIDDEN'})
    files: CollectionProperty(type=bpy.types.OperatorFileListElement, options={'HIDDEN', 'SKIP_SAVE'})
    directory: StringProperty(subtype='DIR_PATH', options={'HIDDEN', 'SKIP_SAVE'})

    up_axis: EnumProperty(name="Up Axis", items=_UP_AXIS_ITEMS, default=axes.DEFAULT_UP_AXIS,
                          description="The file's up axis; converted to Blender's Z up")
    scale: FloatProperty(name="Scale", default=1.0, min=1e-6, soft_max=100.0,
                         description="Multiply positions (in metres) by this")
    set_scene_rate: BoolProperty(
        name="Set Scene Frame Rate", default=True,
        description="Set the scene's frame rate and range to the take's (one key per frame); "
                    "otherwise keep the scene's rate and key samples at their time (fractional frames)")
    stabilize: BoolProperty(name="Remove Head Motion", default=False,
                            description="Stabilise the markers on import (a 'head' empty keeps the motion)")
    reference_markers: StringProperty(
        name="Reference Markers", default="",
        description="Comma-separated labels of rigid skull markers for stabilisation (empty: the markers named "
                    "as skull-fixed: nose bridge and tip, temples, brow centre, ears, headband)")
    # Live Link Face CSVs (operators/livelink.py)
    character: StringProperty(name="Character", default="",
                              description="Live Link CSV: key these weights on this mesh's ARKit shape keys "
                                          "(empty: make a marker take through the sample face)")
    character_mapping: StringProperty(name="Mapping", default="", subtype='FILE_PATH',
                                      description='Live Link CSV: JSON {"shape key": "ARKit name"} for the '
                                                  'character')
    livelink_rate: FloatProperty(name="Live Link Rate", default=0.0, min=0.0, soft_max=240.0,
                                 description="Live Link CSV: its frame rate in Hz (0: inferred from the "
                                             "timecodes; 60 for a file without)")
    rotate_character: BoolProperty(name="Rotate Character", default=False,
                                   description="Live Link CSV onto a character: key the head's yaw, pitch and "
                                               "roll on the character object")

    @classmethod
    def poll(cls, context):
        return object_mode_poll(cls, context)

    def invoke(self, context, event):
        if self.properties.is_property_set("filepath") and hasattr(self, "invoke_popup"):
            return self.invoke_popup(context)      # dropped on the viewport: confirm the options
        return ImportHelper.invoke(self, context, event)

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.prop(self, "up_axis")
        layout.prop(self, "scale")
        layout.prop(self, "set_scene_rate")
        layout.prop(self, "stabilize")
        row = layout.row()
        row.enabled = self.stabilize
        row.prop(self, "reference_markers")
        box = layout.box()
        box.label(text="Live Link Face CSV")
        box.prop(self, "character")
        box.prop(self, "character_mapping")
        box.prop(self, "livelink_rate")
        box.prop(self, "rotate_character")

    def _paths(self) -> list[str]:
        names = [f.name for f in self.files if f.name]
        if len(names) > 1 and self.directory:
            return [os.path.join(self.directory, name) for name in names]
        return [self.filepath]

    def run(self, context):
        from ..core import livelink
        from . import livelink as livelink_ops
        paths = self._paths()
        live = [path for path in paths if path.lower().endswith(".csv") and livelink.sniff(path)]
        live_plans = [livelink_ops.plan_livelink(path, context.scene, character=self.character,
                                                 mapping_path=self.character_mapping, rate=self.livelink_rate,
                                                 set_scene_rate=self.set_scene_rate,
                                                 rotate_character=self.rotate_character) for path in live]
        plans = [plan_import(path, context.scene, up_axis=self.up_axis, scale=self.scale,
                             set_scene_rate=self.set_scene_rate, stabilize_head=self.stabilize,
                             reference_markers=self.reference_markers)
                 for path in paths if path not in live]
        for plan in live_plans:
            self.report({'INFO'}, livelink_ops.apply_livelink(context, plan))
        for warning in (w for plan in live_plans for w in plan.recording.warnings):
            self.report({'WARNING'}, warning)
        if not plans:
            return {'FINISHED'}
        made = []
        for plan in plans:
            coll = build_take(context, plan)
            made.append(coll)
            if plan.empty_markers:
                self.report({'WARNING'}, f"{coll.name}: marker(s) missing in every frame, imported without "
                                         f"keys: {', '.join(plan.empty_markers)}")
            if plan.motion is not None and plan.motion.invalid_frames.size:
                self.report({'WARNING'}, f"{coll.name}: " +
                            _invalid_frames_text(plan.motion.invalid_frames, plan.frames))
            if plan.motion is not None:
                for warning in plan.motion.warnings(plan.take.labels):
                    self.report({'WARNING'}, f"{coll.name}: {warning}")
        total = sum(p.take.n_markers for p in plans)
        self.report({'INFO'}, f"Imported {', '.join(c.name for c in made)}: {total} markers, "
                              f"{sum(p.take.n_frames for p in plans)} frames")
        return {'FINISHED'}


class ORTHOFACE_OT_stabilize_head(OrthoFaceOperator, TakeProperty, bpy.types.Operator):
    """Take the head's rigid motion out of the markers and keep it on a head empty"""
    bl_idname = "orthoface.stabilize_head"
    bl_label = "Remove Head Motion"
    bl_options = {'REGISTER', 'UNDO'}

    reference_markers: StringProperty(
        name="Reference Markers", default="",
        description="Comma-separated labels of rigid skull markers (empty: the selected markers if 3 or more, "
                    "else the markers named as skull-fixed: nose bridge and tip, temples, brow centre, ears, "
                    "headband; never a region's)")
    reference_frame: IntProperty(name="Reference Sample", default=0, min=0,
                                 description="Sample (0 = the take's first) whose head pose is kept")
    parent_markers: BoolProperty(
        name="Parent to Head", default=False,
        description="Parent the stabilised markers to the head empty, so the viewport shows the original motion")

    @classmethod
    def poll(cls, context):
        return take_poll(cls, context)

    def invoke(self, context, event):
        return context.window_manager.invoke_props_dialog(self)

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.prop(self, "reference_markers")
        layout.prop(self, "reference_frame")
        layout.prop(self, "parent_markers")

    def run(self, context):
        coll = find_take(context, self.take)
        info = schema.read_take_info(coll)
        if take_head(coll) is not None or info.stabilized:
            raise OrthoFaceError(f"Take '{coll.name}' is already stabilised (it has a head empty)")
        markers = take_markers(coll)
        labels = [schema.marker_label(obj) for obj in markers]
        frames = take_sample_frames(coll, markers)
        if frames.size == 0:
            raise OrthoFaceError(f"Take '{coll.name}' has no frames")
        if self.reference_frame >= frames.size:
            raise OrthoFaceError(f"Reference sample {self.reference_frame} is past the take's "
                                 f"{frames.size} samples")
        selected = [schema.marker_label(obj) for obj in markers if _is_selected(obj, context)]
        modelled = [label for label, obj in zip(labels, markers, strict=True) if schema.marker_region(obj)]
        reference = parse_labels(self.reference_markers) or default_reference(labels, selected, modelled)
        positions = read_take_positions(coll, markers, frames)
        motion = plan_stabilization(positions, labels, reference, self.reference_frame)
        blend_data.write_locations(markers, frames, motion.positions)
        action = None
        if blend_data.LAYERED_ACTIONS and markers and markers[0].animation_data:
            action = markers[0].animation_data.action
        head = write_head(coll, frames, motion, scale=info.scale, action=action,
                          reference=reference, reference_frame=self.reference_frame)
        if self.parent_markers:
            parent_to_head(markers, head)
        if motion.invalid_frames.size:
            self.report({'WARNING'}, _invalid_frames_text(motion.invalid_frames, frames))
        for warning in motion.warnings(labels):
            self.report({'WARNING'}, warning)
        rigidity = ", ".join(f"{labels[i]} {rms * 1e3 / info.scale:.2f} mm"
                             for i, rms in zip(motion.reference.tolist(), motion.reference_rms.tolist(), strict=True))
        self.report({'INFO'}, f"Removed head motion from '{coll.name}' using {', '.join(reference)} "
                              f"(RMS residual after the fit: {rigidity})")
        return {'FINISHED'}


def export_take(context, name: str = ""):
    """The take Export writes: ``name``; with no name, what the animator just baked (the active model's last
    bake, when that model was projected from the active take or no take is active), else the active take."""
    if name:
        return find_take(context, name)
    model_obj = active_model_object(context)
    baked = last_baked_take(model_obj)
    if baked is not None:
        settings = getattr(context.scene, "orthoface", None)
        active = settings.take if settings is not None else ""
        projected = provenance.projected_take(model_obj)
        if not active or (projected is not None and active == projected.name):
            return baked
    return find_take(context)


class EXPORT_ANIM_OT_facial_mocap(OrthoFaceOperator, TakeProperty, bpy.types.Operator, ExportHelper):
    """Write a take's markers to .c3d, .trc or .csv (by default your last bake, else the active take)"""
    bl_idname = "export_anim.facial_mocap"
    bl_label = "Export Facial Mocap"
    bl_options = {'REGISTER'}         # writes a file, changes no data: nothing to undo

    filename_ext = ".c3d"
    check_extension = None            # keep the extension the user typed: it picks the format
    filter_glob: StringProperty(default=FILTER_GLOB, options={'HIDDEN'})
    restore_head_motion: BoolProperty(
        name="Restore Head Motion", default=False,
        description="For a stabilised take: put the head empty's motion back (export the original motion)")
    filled_as_gaps: BoolProperty(
        name="Filled Samples as Gaps", default=False,
        description="Write the samples keyed by Fill Gaps as gaps (missing), as they were in the source")

    @classmethod
    def poll(cls, context):
        if not takes():
            cls.poll_message_set("There is no facial mocap take to export")
            return False
        return True

    def run(self, context):
        path = self.filepath
        ext = os.path.splitext(path)[1].lower()
        if ext not in EXTENSIONS:
            raise OrthoFaceError(f"Unsupported file type '{ext or '(none)'}': expected {', '.join(EXTENSIONS)}")
        coll = export_take(context, self.take)
        markers = take_markers(coll)
        playback.check_location_keys(markers, [schema.marker_label(m) for m in markers], what="Export refused: ")
        head = take_head(coll) if self.restore_head_motion else None
        if head is not None:
            playback.check_location_keys([head], [head.name], what="Export refused: ")
        take = collection_to_take(coll, apply_head=self.restore_head_motion)
        if np.isinf(take.positions).any():
            raise OrthoFaceError(f"Export refused: take '{coll.name}' evaluates to an infinite position; nothing "
                                 f"was written")
        if self.filled_as_gaps:
            take.positions[filled_samples(take_markers(coll), take.n_frames)] = np.nan
        try:
            mocap.write(take, path)
        except (mocap.MocapFormatError, ValueError, OSError) as error:
            raise OrthoFaceError(f"Cannot write {os.path.basename(path)}: {error}") from error
        self.report({'INFO'}, f"Exported '{coll.name}' ({take.n_markers} markers, {take.n_frames} frames) "
                              f"to {os.path.basename(path)}")
        return {'FINISHED'}


classes = (
    IMPORT_ANIM_OT_facial_mocap,
    ORTHOFACE_OT_stabilize_head,
    EXPORT_ANIM_OT_facial_mocap,
)

register, unregister = bpy.utils.register_classes_factory(classes)
