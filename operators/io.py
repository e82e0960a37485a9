"""Mocap I/O operators: import a take as animated marker empties, remove head motion, export.

Conventions (the rest of the add-on relies on them)
----------------------------------------------------

**A take** is a collection with ``coll["orthoface_take"] = True`` and these custom properties:

=============================  ==========================================================================
``orthoface_rate``             capture rate in Hz (float)
``orthoface_first_frame``      the file's first frame number (int)
``orthoface_n_frames``         number of samples (int)
``orthoface_frame_start``      Blender frame of sample 0 (float)
``orthoface_frame_step``       Blender frames per sample (float; 1.0 when the scene rate was set)
``orthoface_up_axis``          'Y' or 'Z': the file's up axis (how to convert back on export)
``orthoface_scale``            the import scale (Blender metres = file metres x scale)
``orthoface_source_path``      the file it came from; ``orthoface_source_units`` its units ('mm', ...)
``orthoface_stabilized``       True once head motion was removed; then also ``orthoface_reference_markers``
                               (list of labels) and ``orthoface_reference_frame`` (sample index)
=============================  ==========================================================================

Sample ``i`` of a take sits on Blender frame ``frame_start + i * frame_step``.

Each marker is an empty in the collection with ``obj["orthoface_role"] = "marker"``,
``obj["orthoface_label"]`` (the file's label; the object's name may differ when the label is taken, e.g.
"Chin.001") and ``obj["orthoface_index"]`` (its column in the file). The head empty made by stabilisation has
``obj["orthoface_role"] = "head"``.

**Axes.** ``up_axis='Y'`` reads a Y-up file (AnimFace: Y up, subject facing +Z) into Blender's Z-up world with
the rotation of +90 degrees about X: file ``(x, y, z)`` -> Blender ``(x, -z, y)``. Up stays up, the face looks
toward -Y (at the viewer of Blender's Front view) and the subject's left stays +X. ``up_axis='Z'`` keeps the
coordinates. Positions are then multiplied by ``scale``. Export applies the inverse, Blender
``(x, y, z)`` -> file ``(x, z, -y)``, divided by the take's scale.

**Rate.** ``set_scene_rate=True`` sets the scene to the take's rate (``fps = round(rate)``,
``fps_base = fps / rate``, so 59.94 Hz is 60 / 1.001) and its frame range to the take's frame numbers:
sample ``i`` is keyed on frame ``first_frame + i``. ``set_scene_rate=False`` leaves the scene alone and maps
by time: sample ``i`` happens at ``t = (first_frame - 1 + i) / rate`` seconds (frame 1 is time 0, as in C3D
and TRC) and is keyed on the (usually fractional) frame ``1 + t * scene_fps``.

**Gaps.** A missing sample gets no key on any of the marker's three location F-curves; the key before a gap
is CONSTANT, so the marker holds its last seen position through the gap. Reading a take back (export,
stabilisation) takes the keys on the sample frames: a frame with no key is a gap again. A marker missing in
every frame is imported without keys (it stays at the origin) and named in a warning.

**Errors.** Every operator reads and validates everything before it creates or changes anything; on bad input
it reports an ERROR with the reason and returns {'CANCELLED'} with the scene untouched.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import bpy
import numpy as np
from bpy.props import BoolProperty, CollectionProperty, EnumProperty, FloatProperty, IntProperty, StringProperty
from bpy_extras.io_utils import ExportHelper, ImportHelper

from ..core import mocap, regions, stabilize
from . import blend_data

EXTENSIONS = (".c3d", ".trc", ".csv")
FILTER_GLOB = ";".join("*" + ext for ext in EXTENSIONS)
TAKE_KEY = "orthoface_take"
ROLE_KEY = "orthoface_role"
MARKER_DISPLAY_SIZE = 0.004   # metres (x scale): a 4 mm sphere
HEAD_DISPLAY_SIZE = 0.05

#: file -> Blender rotation for each up axis, acting on column vectors (``blender = A @ file``).
AXIS_MATRICES = {
    "Y": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]),
    "Z": np.eye(3),
}


class OrthoFaceError(Exception):
    """A reason to cancel an operator, reported to the user as an ERROR."""


# ----------------------------------------------------------------------------------------------------------
# Pure helpers: axes and frames

def to_blender(positions: np.ndarray, up_axis: str = "Y", scale: float = 1.0) -> np.ndarray:
    """File coordinates (..., 3) in metres -> Blender coordinates (see the module docstring)."""
    return (np.asarray(positions, dtype=np.float64) @ AXIS_MATRICES[up_axis].T) * scale


def to_file(positions: np.ndarray, up_axis: str = "Y", scale: float = 1.0) -> np.ndarray:
    """Blender coordinates (..., 3) -> file coordinates in metres: the inverse of :func:`to_blender`."""
    return (np.asarray(positions, dtype=np.float64) / scale) @ AXIS_MATRICES[up_axis]


def scene_rate(scene) -> float:
    return scene.render.fps / scene.render.fps_base


def fps_for_rate(rate: float) -> tuple[int, float]:
    """(fps, fps_base) with fps / fps_base == rate and fps a whole number Blender accepts."""
    fps = int(min(max(round(rate), 1), 32767))
    return fps, fps / rate


def sample_frames(frame_start: float, frame_step: float, n_frames: int) -> np.ndarray:
    return frame_start + frame_step * np.arange(n_frames, dtype=np.float64)


def parse_labels(text: str) -> list[str]:
    """'A, B,C' -> ['A', 'B', 'C'] (commas or semicolons; blanks dropped)."""
    return [part.strip() for part in text.replace(";", ",").split(",") if part.strip()]


# ----------------------------------------------------------------------------------------------------------
# Takes in the .blend

def is_take(collection) -> bool:
    return collection is not None and bool(collection.get(TAKE_KEY, False))


def takes() -> list:
    """Every take collection in the file."""
    return [coll for coll in bpy.data.collections if is_take(coll)]


def find_take(context, name: str = ""):
    """The take collection called ``name``; with no name, the scene's active take (``scene.orthoface.take``),
    else the take of the active object, else the only take in the file. Raises OrthoFaceError."""
    if name:
        coll = bpy.data.collections.get(name)
        if coll is None:
            raise OrthoFaceError(f"No collection named '{name}'")
        if not is_take(coll):
            raise OrthoFaceError(f"Collection '{name}' is not an OrthoFace take")
        return coll
    settings = getattr(context.scene, "orthoface", None)
    if settings is not None and settings.take:
        coll = bpy.data.collections.get(settings.take)
        if is_take(coll):
            return coll
    obj = context.active_object
    if obj is not None:
        for coll in obj.users_collection:
            if is_take(coll):
                return coll
    found = takes()
    if len(found) == 1:
        return found[0]
    if not found:
        raise OrthoFaceError("There is no OrthoFace take in this file; import one first")
    raise OrthoFaceError(f"{len(found)} takes in this file; name the one to use")


def take_markers(collection) -> list:
    """The take's marker empties, in file column order."""
    markers = [obj for obj in collection.objects if obj.get(ROLE_KEY) == "marker"]
    markers.sort(key=lambda obj: int(obj.get("orthoface_index", 0)))
    return markers


HEAD_TAKE_KEY = "orthoface_head_take"


def take_head(collection):
    """The take's head empty (made by stabilisation), or None. A take baked from a stabilised one shares its
    source's head (``collection[HEAD_TAKE_KEY]`` names the source), so its motion can be put back on export."""
    for obj in collection.objects:
        if obj.get(ROLE_KEY) == "head":
            return obj
    source = bpy.data.collections.get(str(collection.get(HEAD_TAKE_KEY, "")))
    if source is not None and source != collection:
        return take_head(source)
    return None


def marker_label(obj) -> str:
    return str(obj.get("orthoface_label", obj.name))


def take_sample_frames(collection, markers=None) -> np.ndarray:
    """Blender frames of the take's samples: the imported count, extended to cover any later key."""
    start = float(collection.get("orthoface_frame_start", 1.0))
    step = float(collection.get("orthoface_frame_step", 1.0))
    n = int(collection.get("orthoface_n_frames", 0))
    span = blend_data.key_frame_span(markers if markers is not None else take_markers(collection))
    if span is not None:
        n = max(n, int(np.floor((span[1] - start) / step + 1e-6)) + 1)
    return sample_frames(start, step, n)


def read_take_positions(collection, markers=None, frames=None) -> np.ndarray:
    """(F, M, 3) Blender-space marker locations on the take's sample frames (NaN in gaps), read in bulk."""
    markers = take_markers(collection) if markers is None else markers
    frames = take_sample_frames(collection, markers) if frames is None else frames
    return blend_data.read_locations(markers, frames, mode="keys",
                                     tolerance=0.25 * float(collection.get("orthoface_frame_step", 1.0)))


def read_head_motion(head, frames) -> tuple[np.ndarray, np.ndarray]:
    """(rotations (F, 3, 3), translations (F, 3)) keyed on the head empty on ``frames`` (NaN where unkeyed)."""
    loc = blend_data.read_locations([head], frames, mode="keys")[:, 0]
    quat = blend_data.read_locations([head], frames, data_path="rotation_quaternion", size=4, mode="keys")[:, 0]
    rotations = np.full((len(frames), 3, 3), np.nan)
    ok = np.isfinite(quat).all(axis=1)
    rotations[ok] = stabilize.quaternions_to_rotations(quat[ok])
    return rotations, loc


def collection_to_take(collection, apply_head: bool = False) -> mocap.Take:
    """The take stored in ``collection`` as a core ``Take`` in file axes and metres (inverse of import)."""
    markers = take_markers(collection)
    if not markers:
        raise OrthoFaceError(f"Take '{collection.name}' has no marker empties")
    frames = take_sample_frames(collection, markers)
    if frames.size == 0:
        raise OrthoFaceError(f"Take '{collection.name}' has no frames")
    positions = read_take_positions(collection, markers, frames)
    if apply_head:
        head = take_head(collection)
        if head is None:
            raise OrthoFaceError(f"Take '{collection.name}' has no head empty to put back")
        rotations, translations = read_head_motion(head, frames)
        positions = stabilize.apply_rigid_motion(positions, rotations, translations)
    up_axis = str(collection.get("orthoface_up_axis", "Z"))
    scale = float(collection.get("orthoface_scale", 1.0))
    return mocap.Take(
        labels=[marker_label(obj) for obj in markers],
        positions=to_file(positions, up_axis, scale),
        rate=float(collection.get("orthoface_rate", 0.0)) or scene_rate(bpy.context.scene),
        first_frame=int(collection.get("orthoface_first_frame", 1)),
        source_units=str(collection.get("orthoface_source_units", "m")),
        source_path=str(collection.get("orthoface_source_path", "")),
    )


# ----------------------------------------------------------------------------------------------------------
# Import: plan (read + validate, no bpy writes), then build

@dataclass
class ImportPlan:
    """Everything an import will create, computed and validated before anything is created."""

    name: str
    take: mocap.Take
    positions: np.ndarray             # (F, M, 3) Blender space (stabilised when ``motion`` is set)
    frames: np.ndarray                # (F,) Blender frames of the samples
    frame_step: float
    up_axis: str
    scale: float
    scene_fps: tuple[int, float] | None      # (fps, fps_base) to set, or None to keep the scene's
    empty_markers: list[str] = field(default_factory=list)
    motion: stabilize.RigidMotion | None = None
    reference: list[str] = field(default_factory=list)
    reference_frame: int = 0


def read_take_file(filepath: str) -> mocap.Take:
    """Read and validate a mocap file; every problem becomes an OrthoFaceError with the reason."""
    ext = os.path.splitext(filepath)[1].lower()
    if ext not in EXTENSIONS:
        raise OrthoFaceError(f"Unsupported file type '{ext or '(none)'}': expected {', '.join(EXTENSIONS)}")
    if not os.path.isfile(filepath):
        raise OrthoFaceError(f"File not found: {filepath}")
    try:
        take = mocap.read(filepath)
    except (mocap.MocapFormatError, ValueError, OSError) as error:
        reason = str(error)
        if reason.startswith(f"{filepath}: "):       # core names the file first; say it once
            reason = reason[len(filepath) + 2:]
        raise OrthoFaceError(f"Cannot import {os.path.basename(filepath)}: {reason}") from error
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


def default_reference(labels: list[str], selected_labels: list[str] | None = None) -> list[str]:
    """The user's selected markers when there are 3 or more, else the name heuristic."""
    if selected_labels and len(selected_labels) >= 3:
        return list(selected_labels)
    return regions.guess_reference_markers(labels)


def plan_import(filepath: str, scene, *, up_axis: str = "Y", scale: float = 1.0, set_scene_rate: bool = True,
                stabilize_head: bool = False, reference_markers: str = "", reference_frame: int = 0) -> ImportPlan:
    take = read_take_file(filepath)
    if not np.isfinite(scale) or scale <= 0:
        raise OrthoFaceError(f"Scale must be positive, got {scale}")
    positions = to_blender(take.positions, up_axis, scale)
    if set_scene_rate:
        fps = fps_for_rate(take.rate)
        step = 1.0
        start = float(take.first_frame)
    else:
        fps = None
        step = scene_rate(scene) / take.rate
        start = 1.0 + (take.first_frame - 1) * step
    frames = sample_frames(start, step, take.n_frames)
    last = frames[-1] if frames.size else start
    if start < -1048574 or last > 1048574:
        raise OrthoFaceError(f"The take's frames {start:g}..{last:g} are outside Blender's frame range")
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


class _Progress:
    """window_manager progress, always ended."""

    def __init__(self, context, total: int):
        self.wm = context.window_manager
        self.total = max(int(total), 1)

    def __enter__(self):
        self.wm.progress_begin(0, self.total)
        return self

    def update(self, value):
        self.wm.progress_update(min(int(value), self.total))

    def __exit__(self, *exc):
        self.wm.progress_end()
        return False


def write_head(collection, frames: np.ndarray, motion: stabilize.RigidMotion, *, scale: float, action=None,
               reference: list[str], reference_frame: int):
    """Create the take's head empty keyed (in bulk) with the removed rigid motion."""
    head = bpy.data.objects.new(f"{collection.name}_head", None)
    collection.objects.link(head)
    head.empty_display_type = 'ARROWS'
    head.empty_display_size = HEAD_DISPLAY_SIZE * scale
    head.rotation_mode = 'QUATERNION'
    head[ROLE_KEY] = "head"
    quats = stabilize.rotations_to_quaternions(motion.rotations)
    blend_data.write_locations([head], frames, motion.translations[:, None, :], action=action,
                               action_names=[head.name])
    blend_data.write_locations([head], frames, quats[:, None, :], action=action, action_names=[head.name],
                               data_path="rotation_quaternion")
    collection["orthoface_stabilized"] = True
    collection["orthoface_reference_markers"] = list(reference)
    collection["orthoface_reference_frame"] = int(reference_frame)
    return head


def parent_to_head(markers, head) -> None:
    """Parent the (stabilised) markers to the head with an identity parent inverse: world = head @ local."""
    identity = head.matrix_parent_inverse.copy()
    identity.identity()
    for obj in markers:
        obj.parent = head
        obj.matrix_parent_inverse = identity


def build_take(context, plan: ImportPlan, *, parent_markers: bool = False):
    """Create the take collection and its keyed empties from a validated plan. Returns the collection.
    If anything fails half-way, everything created so far is removed before the error propagates."""
    created = []
    try:
        coll = bpy.data.collections.new(plan.name)
        created.append(coll)
        action = None
        if blend_data.LAYERED_ACTIONS:
            action = bpy.data.actions.new(coll.name)
            created.append(action)
        context.scene.collection.children.link(coll)
        labels = plan.take.labels
        markers = []
        for m, label in enumerate(labels):
            obj = bpy.data.objects.new(label, None)
            created.append(obj)
            obj.empty_display_type = 'SPHERE'
            obj.empty_display_size = MARKER_DISPLAY_SIZE * plan.scale
            obj[ROLE_KEY] = "marker"
            obj["orthoface_label"] = label
            obj["orthoface_index"] = m
            coll.objects.link(obj)
            markers.append(obj)
        action_names = None if action is not None else [f"{coll.name}|{obj.name}" for obj in markers]
        with _Progress(context, len(markers)) as progress:
            blend_data.write_locations(markers, plan.frames, plan.positions, action=action,
                                       action_names=action_names, progress=progress.update)
        take = plan.take
        coll[TAKE_KEY] = True
        coll["orthoface_rate"] = float(take.rate)
        coll["orthoface_first_frame"] = int(take.first_frame)
        coll["orthoface_n_frames"] = int(take.n_frames)
        coll["orthoface_frame_start"] = float(plan.frames[0])
        coll["orthoface_frame_step"] = float(plan.frame_step)
        coll["orthoface_up_axis"] = plan.up_axis
        coll["orthoface_scale"] = float(plan.scale)
        coll["orthoface_source_path"] = str(take.source_path)
        coll["orthoface_source_units"] = str(take.source_units)
        coll["orthoface_stabilized"] = False
        if plan.motion is not None:
            head = write_head(coll, plan.frames, plan.motion, scale=plan.scale, action=action,
                              reference=plan.reference, reference_frame=plan.reference_frame)
            created.append(head)
            if parent_markers:
                parent_to_head(markers, head)
    except Exception:
        for obj in [i for i in created if isinstance(i, bpy.types.Object)]:
            if obj.animation_data and obj.animation_data.action and obj.animation_data.action not in created:
                created.append(obj.animation_data.action)
        blend_data.remove_ids(created)
        raise
    scene = context.scene
    if plan.scene_fps is not None:
        scene.render.fps, scene.render.fps_base = plan.scene_fps
        scene.frame_start = int(round(plan.frames[0]))
        scene.frame_end = int(round(plan.frames[-1]))
    settings = getattr(scene, "orthoface", None)
    if settings is not None:
        settings.take = coll.name
    return coll


def _invalid_frames_text(invalid: np.ndarray, frames: np.ndarray) -> str:
    shown = ", ".join(f"{frames[i]:g}" for i in invalid[:8])
    more = f" and {invalid.size - 8} more" if invalid.size > 8 else ""
    return f"{invalid.size} frame(s) with fewer than 3 valid reference markers (not stabilised, no keys): " \
           f"{shown}{more}"


# ----------------------------------------------------------------------------------------------------------
# Operators

_UP_AXIS_ITEMS = (
    ('Y', "Y Up", "The file is Y up (AnimFace, Maya, most capture systems): (x, y, z) -> Blender (x, -z, y)"),
    ('Z', "Z Up", "The file is already Z up: coordinates are kept"),
)


def _is_selected(obj, context) -> bool:
    try:
        return obj.select_get(view_layer=context.view_layer)
    except RuntimeError:          # not in this view layer (e.g. its collection is excluded)
        return False


def object_mode_poll(cls, context) -> bool:
    """Shared poll: our operators create and animate objects, which needs Object Mode."""
    if context.mode != 'OBJECT':
        cls.poll_message_set("Switch to Object Mode first")
        return False
    return True


def take_poll(cls, context) -> bool:
    """Shared poll of the operators that work on a take: Object Mode, and a take to work on."""
    if not object_mode_poll(cls, context):
        return False
    if not takes():
        cls.poll_message_set("Import a facial mocap take first")
        return False
    return True


class IMPORT_ANIM_OT_facial_mocap(bpy.types.Operator, ImportHelper):
    """Import facial marker capture (.c3d, .trc, .csv) as animated empties in a new take collection"""
    bl_idname = "import_anim.facial_mocap"
    bl_label = "Import Facial Mocap"
    bl_options = {'REGISTER', 'UNDO'}

    filename_ext = ".c3d"
    filter_glob: StringProperty(default=FILTER_GLOB, options={'HIDDEN'})
    files: CollectionProperty(type=bpy.types.OperatorFileListElement, options={'HIDDEN', 'SKIP_SAVE'})
    directory: StringProperty(subtype='DIR_PATH', options={'HIDDEN', 'SKIP_SAVE'})

    up_axis: EnumProperty(name="Up Axis", items=_UP_AXIS_ITEMS, default='Y',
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
        description="Comma-separated labels of rigid skull markers for stabilisation "
                    "(empty: guess from names: nose, bridge, forehead)")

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

    def _paths(self) -> list[str]:
        names = [f.name for f in self.files if f.name]
        if len(names) > 1 and self.directory:
            return [os.path.join(self.directory, name) for name in names]
        return [self.filepath]

    def execute(self, context):
        try:
            plans = [plan_import(path, context.scene, up_axis=self.up_axis, scale=self.scale,
                                 set_scene_rate=self.set_scene_rate, stabilize_head=self.stabilize,
                                 reference_markers=self.reference_markers)
                     for path in self._paths()]
        except OrthoFaceError as error:
            self.report({'ERROR'}, str(error))
            return {'CANCELLED'}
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
        total = sum(p.take.n_markers for p in plans)
        self.report({'INFO'}, f"Imported {', '.join(c.name for c in made)}: {total} markers, "
                              f"{sum(p.take.n_frames for p in plans)} frames")
        return {'FINISHED'}


class ORTHOFACE_OT_stabilize_head(bpy.types.Operator):
    """Remove rigid head motion from a take: stabilised marker keys plus a head empty carrying the motion"""
    bl_idname = "orthoface.stabilize_head"
    bl_label = "Remove Head Motion"
    bl_options = {'REGISTER', 'UNDO'}

    take: StringProperty(name="Take", default="", description="Take collection (empty: the active take)")
    reference_markers: StringProperty(
        name="Reference Markers", default="",
        description="Comma-separated labels of rigid skull markers (empty: the selected markers if 3 or more, "
                    "else guessed from names: nose, bridge, forehead)")
    reference_frame: IntProperty(name="Reference Sample", default=0, min=0,
                                 description="Sample (0 = the take's first) whose head pose is kept")
    parent_markers: BoolProperty(
        name="Parent to Head", default=False,
        description="Parent the stabilised markers to the head empty, so the viewport shows the original motion")

    @classmethod
    def poll(cls, context):
        return take_poll(cls, context)

    def execute(self, context):
        try:
            coll = find_take(context, self.take)
            if take_head(coll) is not None or coll.get("orthoface_stabilized"):
                raise OrthoFaceError(f"Take '{coll.name}' is already stabilised (it has a head empty)")
            markers = take_markers(coll)
            labels = [marker_label(obj) for obj in markers]
            frames = take_sample_frames(coll, markers)
            if frames.size == 0:
                raise OrthoFaceError(f"Take '{coll.name}' has no frames")
            if self.reference_frame >= frames.size:
                raise OrthoFaceError(f"Reference sample {self.reference_frame} is past the take's "
                                     f"{frames.size} samples")
            selected = [marker_label(obj) for obj in markers if _is_selected(obj, context)]
            reference = parse_labels(self.reference_markers) or default_reference(labels, selected)
            positions = read_take_positions(coll, markers, frames)
            motion = plan_stabilization(positions, labels, reference, self.reference_frame)
        except OrthoFaceError as error:
            self.report({'ERROR'}, str(error))
            return {'CANCELLED'}
        blend_data.write_locations(markers, frames, motion.positions)
        action = None
        if blend_data.LAYERED_ACTIONS and markers and markers[0].animation_data:
            action = markers[0].animation_data.action
        head = write_head(coll, frames, motion, scale=float(coll.get("orthoface_scale", 1.0)), action=action,
                          reference=reference, reference_frame=self.reference_frame)
        if self.parent_markers:
            parent_to_head(markers, head)
        if motion.invalid_frames.size:
            self.report({'WARNING'}, _invalid_frames_text(motion.invalid_frames, frames))
        self.report({'INFO'}, f"Removed head motion from '{coll.name}' using {', '.join(reference)}")
        return {'FINISHED'}


class EXPORT_ANIM_OT_facial_mocap(bpy.types.Operator, ExportHelper):
    """Export a take's marker empties as facial marker capture (.c3d, .trc or .csv, by extension)"""
    bl_idname = "export_anim.facial_mocap"
    bl_label = "Export Facial Mocap"
    bl_options = {'REGISTER'}         # writes a file, changes no data: nothing to undo

    filename_ext = ".c3d"
    check_extension = None            # keep the extension the user typed: it picks the format
    filter_glob: StringProperty(default=FILTER_GLOB, options={'HIDDEN'})
    take: StringProperty(name="Take", default="", description="Take collection (empty: the active take)")
    restore_head_motion: BoolProperty(
        name="Restore Head Motion", default=False,
        description="For a stabilised take: put the head empty's motion back (export the original motion)")

    @classmethod
    def poll(cls, context):
        if not takes():
            cls.poll_message_set("There is no facial mocap take to export")
            return False
        return True

    def execute(self, context):
        path = self.filepath
        ext = os.path.splitext(path)[1].lower()
        try:
            if ext not in EXTENSIONS:
                raise OrthoFaceError(f"Unsupported file type '{ext or '(none)'}': expected {', '.join(EXTENSIONS)}")
            coll = find_take(context, self.take)
            take = collection_to_take(coll, apply_head=self.restore_head_motion)
            mocap.write(take, path)
        except OrthoFaceError as error:
            self.report({'ERROR'}, str(error))
            return {'CANCELLED'}
        except (mocap.MocapFormatError, ValueError, OSError) as error:
            self.report({'ERROR'}, f"Cannot write {os.path.basename(path)}: {error}")
            return {'CANCELLED'}
        self.report({'INFO'}, f"Exported '{coll.name}' ({take.n_markers} markers, {take.n_frames} frames) "
                              f"to {os.path.basename(path)}")
        return {'FINISHED'}


classes = (
    IMPORT_ANIM_OT_facial_mocap,
    ORTHOFACE_OT_stabilize_head,
    EXPORT_ANIM_OT_facial_mocap,
)

register, unregister = bpy.utils.register_classes_factory(classes)
