"""Retarget: drive a character's own ARKit shape keys from the edited take.

**Retarget** (``orthoface.retarget``). The take as it is now (the model's curves, edits and propagation included:
what *Bake Markers* would make, ``operators.bake.plan_bake``) is brought into the character mesh's local space
through both objects' world matrices and aligned to its skin (its largest connected part) by *Bind Face Mesh*'s
alignment (``operators.bind``: ``alignment`` AUTO, AS_PLACED, VERTEX_GROUPS or MAPPING with ``alignment_mapping``;
the rest sample's markers, ``core.align``; a poor automatic fit is refused or warned about as Bind does). The
markers' nearest skin points are bound,
each shape key's offset from its relative key is read there, and the weights are solved per frame
(``core.retarget.solve_weights``: bounded least squares in each shape key's slider range within [0, 1], eyes off
unless ``include_eyes``). The character's shape keys are matched to ARKit names by the rules of
``core.retarget`` or the JSON ``mapping_path``; shape keys that match nothing are left alone.

The weights are keyed on the sample frames of the take in bulk (``fit_curves``: Catmull-Rom control keys within
0.1 mm of the solve at every marker place, ``core.catmull_rom.fit_region``, one curve at a time). An existing
shape-key action is first kept as a backup, as *Project Take* does (Output panel: *Restore Weights Backup*).
Retargeting again solves the take again but rewrites only the frames whose markers changed since the last time
(a per-frame signature stored on the character), so an edit on frames 100-140 changes the character on frames
100-140 and nowhere else; other settings, another model, or *Fit Curves* rewrite everything. The report gives the
marker residual per region in the capture's mm and the shape keys it left out.

The built-in character is the sample face (*Add Sample Face*, ``operators.sample_face``: ICT-FaceKit with its 51
ARKit shape keys).
"""

from __future__ import annotations

import json

import bpy
import numpy as np
from bpy.props import BoolProperty, EnumProperty, IntProperty, StringProperty

from .. import schema
from ..core import align, catmull_rom, retarget, surface
from . import backups, blend_data
from . import bake as bake_ops
from . import bind as bind_ops
from .base import ModelProperty, OrthoFaceError, OrthoFaceOperator, object_mode_poll, projected_model_poll

#: Changes smaller than this (metres of a marker, through the signature) do not count as a changed frame.
SIGNATURE_TOLERANCE = 1e-7
#: Fit Curves: the control keys may move any marker place on the character by at most this much from the solve.
FIT_TOLERANCE_MM = 0.1


class RetargetError(OrthoFaceError):
    """A reason to cancel a retarget or a Live Link import/export (the character, the mapping, the file)."""


# ----------------------------------------------------------------------------------------------------------
# The character

def character_object(name: str):
    """The mesh object ``name`` with shape keys; RetargetError naming what is missing."""
    if not name:
        raise RetargetError("Name the character: a mesh object with ARKit shape keys (or Add Sample Face)")
    obj = bpy.data.objects.get(name)
    if obj is None:
        raise RetargetError(f"No object named '{name}'")
    if obj.type != 'MESH':
        raise RetargetError(f"Character '{name}' is not a mesh object")
    key = obj.data.shape_keys
    if key is None or len(key.key_blocks) < 2:
        raise RetargetError(f"Character '{name}' has no shape keys to drive")
    return obj


def load_mapping(path: str) -> dict:
    if not path:
        return {}
    try:
        return retarget.read_mapping(bpy.path.abspath(path))
    except retarget.MappingError as error:
        raise RetargetError(f"Mapping: {error}") from error


def character_mapping(obj, mapping_path: str = "") -> retarget.ShapeMapping:
    """The character's shape keys (its reference key aside) matched to ARKit names; RetargetError when none is."""
    key = obj.data.shape_keys
    names = [block.name for block in key.key_blocks if block != key.reference_key]
    try:
        return retarget.map_shapes(names, load_mapping(mapping_path))
    except retarget.MappingError as error:
        raise RetargetError(f"Character '{obj.name}': {error}") from error


def shape_deltas(obj, names) -> tuple[np.ndarray, np.ndarray]:
    """(basis vertices (N, 3), offsets (K, N, 3) of the shape keys ``names`` from their relative keys), in bulk."""
    key = obj.data.shape_keys
    basis = blend_data.shape_key_coordinates(key.reference_key)
    deltas = np.empty((len(names), basis.shape[0], 3))
    for k, name in enumerate(names):
        block = key.key_blocks[name]
        deltas[k] = blend_data.shape_key_coordinates(block) - blend_data.shape_key_coordinates(block.relative_key)
    return basis, deltas


def weight_bounds(obj, names) -> tuple[np.ndarray, np.ndarray]:
    """Each shape key's slider range within [0, 1]: ARKit weights are 0..1, and Blender clamps to the slider."""
    blocks = [obj.data.shape_keys.key_blocks[name] for name in names]
    low = np.array([max(0.0, block.slider_min) for block in blocks])
    high = np.array([min(1.0, block.slider_max) for block in blocks])
    return low, np.maximum(low, high)


# ----------------------------------------------------------------------------------------------------------
# Planning a retarget (changes nothing)

class RetargetPlan:
    """What a retarget writes: ``values`` (F, K) on ``frames`` for ``mapping.shapes``, the rows to write
    (``rows``; all when the curves are rewritten), the residual per region (mm), the shapes left out."""

    def __init__(self, **fields):
        self.__dict__.update(fields)


def _signature(positions) -> np.ndarray:
    """(F,) one number per frame that changes whenever a marker of that frame moves (a fixed random projection;
    a gap counts as a fixed far position)."""
    flat = np.nan_to_num(positions.reshape(positions.shape[0], -1), nan=1e3)
    direction = np.random.default_rng(20261218).standard_normal(flat.shape[1])
    return flat @ (direction / np.linalg.norm(direction))


def _rest_frame(positions, rest_frame: int) -> int:
    complete = np.flatnonzero(np.isfinite(positions).all(axis=(1, 2)))
    if rest_frame >= 0:
        if rest_frame >= positions.shape[0] or rest_frame not in complete:
            raise RetargetError(f"Rest sample {rest_frame} is not a sample of the take with every marker present")
        return rest_frame
    if complete.size == 0:
        raise RetargetError("No sample of the take has every marker present: fill its gaps first")
    return int(complete[0])


def plan_retarget(context, model_name: str, character: str, mapping_path: str = "", include_eyes: bool = False,
                  rest_frame: int = -1, fit_curves: bool = False, rest: str = 'TAKE', alignment: str = 'AUTO',
                  alignment_mapping: str = "") -> RetargetPlan:
    """``rest``: ``'TAKE'``: the markers' rest is the take's rest sample (``rest_frame``, -1: the first complete
    one), for an actor who starts neutral; ``'CHARACTER'``: the character's own neutral surface at the markers,
    for a take made from this face (a Live Link import through the sample face) or one that never rests."""
    bake = bake_ops.plan_bake(context, model_name, "", refused="Retarget refused: ")
    obj = character_object(character)
    mapping = character_mapping(obj, mapping_path)
    model_obj, model = bake.obj, bake.model
    positions, labels, frames = bake.take.positions, bake.take.take.labels, bake.take.frames
    present = [i for i in range(len(labels)) if np.isfinite(positions[:, i]).any()]
    positions, labels = positions[:, present], [labels[i] for i in present]
    to_mesh = np.linalg.inv(np.asarray(obj.matrix_world, dtype=np.float64)) @ np.asarray(model_obj.matrix_world)
    local = positions @ to_mesh[:3, :3].T + to_mesh[:3, 3]
    if rest_frame < 0 and schema.NEUTRAL_FRAME_KEY in model_obj:    # Set Neutral Frame chose the actor's rest
        at = np.flatnonzero(np.abs(np.asarray(frames, dtype=np.float64) - float(model_obj[schema.NEUTRAL_FRAME_KEY]))
                            < 1e-3)
        rest_frame = int(at[0]) if at.size else rest_frame
    rest_index = _rest_frame(local, rest_frame)
    basis, deltas = shape_deltas(obj, mapping.shapes)
    all_triangles = bind_ops.mesh_triangles(obj.data)
    if all_triangles.size == 0:
        raise RetargetError(f"Character '{obj.name}' has no faces to bind the markers to")
    skin = surface.largest_component(basis, all_triangles)       # never an eyeball or a mouth cavity
    triangles = all_triangles[skin]
    signature = _signature(positions)
    settings = json.dumps({"model": model_obj.name, "mapping": mapping_path, "eyes": include_eyes,
                           "rest": [rest, rest_index], "fit": fit_curves, "shapes": mapping.shapes,
                           # a moved character or another mesh: align again, rewrite everything
                           "mesh": [len(basis), np.round(to_mesh, 9).ravel().tolist()],
                           "alignment": [alignment, alignment_mapping]})
    stored = None if fit_curves else _last_retarget(obj, frames, settings)
    unit_scale = bind_ops.world_scale(obj.matrix_world), bind_ops.world_scale(model_obj.matrix_world)
    warning = ""
    if stored is not None and abs(stored["signature"][rest_index] - signature[rest_index]) <= SIGNATURE_TOLERANCE:
        # The rest sample is as it was: the same alignment (it depends on nothing else), and only changed rows.
        fitted = _alignment_from_matrix(stored["alignment"])
        rows = np.flatnonzero(np.abs(stored["signature"] - signature) > SIGNATURE_TOLERANCE)
    else:
        rows = None
        try:
            fitted = bind_ops._align(alignment, local[rest_index], labels, obj, basis, all_triangles, skin,
                                     alignment_mapping)
            if alignment == 'AUTO':
                warning = align.check_alignment(fitted, local[rest_index],
                                                align.capture_mm(*unit_scale, fitted.transform.scale))
        except ValueError as error:
            raise RetargetError(f"Cannot align the markers to '{obj.name}': {error}") from error
    aligned = fitted.transform.apply(local.reshape(-1, 3)).reshape(local.shape)
    bound = retarget.bound_points(basis, triangles, deltas, aligned[rest_index])
    low, high = weight_bounds(obj, mapping.shapes)
    excluded = [] if include_eyes else mapping.eye_indices()
    rest_points = aligned[rest_index] if rest == 'TAKE' else bound.rest
    targets = bound.targets(rest_points)
    options = {"lower": low, "upper": high, "exclude": excluded}
    if rows is None:
        values = retarget.solve_weights(aligned, targets, rest_points, **options).weights
    else:
        # Only the spans that changed, each pulled toward the character's curve on the frame before it.
        values = blend_data.read_shape_key_values(obj.data.shape_keys, mapping.shapes, frames)
        for start, stop in _spans(rows):
            previous = values[start - 1] if start > 0 and np.isfinite(values[start - 1]).all() else None
            values[start:stop] = retarget.solve_weights(aligned[start:stop], targets, rest_points,
                                                        previous=previous, **options).weights
    residual = retarget.marker_residuals(aligned, targets, rest_points, values)
    unit_mm = align.capture_mm(*unit_scale, fitted.transform.scale)
    residual_mm = {region: value * unit_mm for region, value in
                   retarget.region_residuals(residual, labels, model.regions).items()}
    return RetargetPlan(obj=obj, mapping=mapping, frames=frames, values=values, rows=rows,
                        residual_mm=residual_mm, excluded=[mapping.shapes[i] for i in excluded],
                        alignment=fitted, unit_mm=unit_mm, signature=signature, settings=settings, warning=warning,
                        fit_curves=fit_curves, metric=bound.deltas * unit_mm)


def _spans(rows: np.ndarray) -> list[tuple[int, int]]:
    """Sorted row indices → [start, stop) runs of consecutive rows."""
    if rows.size == 0:
        return []
    breaks = np.flatnonzero(np.diff(rows) > 1)
    starts = np.r_[rows[0], rows[breaks + 1]]
    stops = np.r_[rows[breaks] + 1, rows[-1] + 1]
    return list(zip(starts.tolist(), stops.tolist(), strict=True))


def _last_retarget(obj, frames, settings: str) -> dict | None:
    """What the last retarget onto ``obj`` stored (frames, per-frame signature, alignment), if it used the same
    settings on the same frames and its curves are still there; else None (rewrite everything)."""
    if obj.get(schema.RETARGET_SETTINGS_KEY) != settings or backups.weights_action(obj) is None:
        return None
    try:
        stored = blend_data.load_arrays(obj, schema.RETARGET_KEY)
    except ValueError:
        return None
    if stored is None or any(stored.get(name) is None for name in ("frames", "signature", "alignment")):
        return None
    if stored["frames"].shape != frames.shape or not np.allclose(stored["frames"], frames) \
            or stored["signature"].shape != frames.shape or stored["alignment"].shape != (4, 4):
        return None
    return stored


def _alignment_from_matrix(matrix) -> align.Alignment:
    matrix = np.asarray(matrix, dtype=np.float64)
    scale = float(np.cbrt(np.linalg.det(matrix[:3, :3])))
    return align.Alignment(align.Similarity(scale, matrix[:3, :3] / scale, matrix[:3, 3].copy()), 0.0, 0.0,
                           "as last time")


# ----------------------------------------------------------------------------------------------------------
# Writing

def write_weights(obj, names, frames, values, *, metric=None) -> None:
    """Key ``values`` (F, K) on ``frames`` for the shape keys ``names`` of ``obj`` in bulk (NaN: no key). With
    ``metric`` (K, M, 3: mm of marker motion per unit of each weight), Catmull-Rom control keys instead of one key
    per frame, each curve within :data:`FIT_TOLERANCE_MM`."""
    key = obj.data.shape_keys
    if metric is None:
        blend_data.write_shape_key_values(key, names, frames, values, ["Retarget"] * len(names),
                                          action_name=f"{obj.name} Shape Keys")
        return
    specs = []
    for k, name in enumerate(names):
        valid = np.isfinite(values[:, k])
        curve = catmull_rom.fit_region(frames[valid], values[valid, k:k + 1], metric[k:k + 1], FIT_TOLERANCE_MM)
        key_frames, key_values = curve.curves[0].key_frames, curve.curves[0].key_values
        left, right = catmull_rom.bezier_handles(key_frames, key_values)
        specs.append((blend_data.shape_key_data_path(name), key_frames, key_values, left, right))
    blend_data.write_fcurves(key, [blend_data.FCurveSpec(path, 0, f, v, "Retarget", "BEZIER")
                                   for path, f, v, _, _ in specs], action_name=f"{obj.name} Shape Keys")
    for path, _, _, left, right in specs:
        blend_data.set_fcurve_handles(blend_data.find_fcurve(key, path), left, right)


def apply_plan(plan: RetargetPlan) -> str | None:
    """Write a plan; returns the name of the backup kept (None when there was no action)."""
    obj, names, values = plan.obj, plan.mapping.shapes, plan.values
    if plan.rows is not None and plan.rows.size == 0:
        return None
    kept = backups.keep_backup(obj, "before Retarget")
    write_weights(obj, names, plan.frames, values, metric=plan.metric if plan.fit_curves else None)
    blend_data.store_arrays(obj, schema.RETARGET_KEY, {"frames": np.asarray(plan.frames, dtype=np.float64),
                                                       "signature": plan.signature,
                                                       "alignment": plan.alignment.transform.matrix()})
    obj[schema.RETARGET_SETTINGS_KEY] = plan.settings
    return kept


def residual_text(residual_mm: dict) -> str:
    regions = [f"{region} {value:.2f}" for region, value in residual_mm.items() if region != "all"]
    return f"marker residual {residual_mm.get('all', float('nan')):.2f} mm RMS ({', '.join(regions)} mm)"


# ----------------------------------------------------------------------------------------------------------
# Operators

class ORTHOFACE_OT_retarget(OrthoFaceOperator, ModelProperty, bpy.types.Operator):
    """Key a character's ARKit shape keys from the take as it is now, edits included (a backup is kept)"""
    bl_idname = "orthoface.retarget"
    bl_label = "Retarget"
    bl_options = {'REGISTER', 'UNDO'}

    character: StringProperty(name="Character", default="",
                              description="Mesh object whose ARKit shape keys the take drives")
    mapping_path: StringProperty(name="Mapping", default="", subtype='FILE_PATH',
                                 description='JSON {"shape key": "ARKit name"} for a rig with its own names '
                                             '(empty: match ARKit, Live Link and ICT-style names)')
    include_eyes: BoolProperty(name="Include Eyes", default=False,
                               description="Solve blink, gaze, squint and wide too (markers say little about "
                                           "them: off by default)")
    fit_curves: BoolProperty(name="Fit Curves", default=False,
                             description="Key Catmull-Rom control keys instead of one key per frame")
    rest: EnumProperty(name="Rest", default='TAKE', items=(
        ('TAKE', "Take", "The actor's neutral face is a sample of the take (Rest Sample)"),
        ('CHARACTER', "Character", "The character's own neutral face: for a take made from this face (a Live Link "
                                   "import through the sample face) or one that never rests")),
        description="Which neutral face the markers' motion is measured from")
    rest_frame: IntProperty(name="Rest Sample", default=-1, min=-1,
                            description="Sample index of the actor's neutral face (-1: the model's neutral frame if "
                                        "Set Neutral Frame chose one, else the first complete sample)")
    alignment: EnumProperty(name="Alignment", items=bind_ops._ALIGNMENTS, default='AUTO',
                            description="How the markers are put on the character (as Bind Face Mesh does)")
    alignment_mapping: StringProperty(name="Alignment Mapping", default="", subtype='FILE_PATH',
                                      description='Alignment JSON Mapping: {"marker label": vertex index}')

    @classmethod
    def poll(cls, context):
        return object_mode_poll(cls, context) and projected_model_poll(cls, context)

    def run(self, context):
        plan = plan_retarget(context, self.model, self.character, self.mapping_path, self.include_eyes,
                             self.rest_frame, self.fit_curves, self.rest, self.alignment, self.alignment_mapping)
        if plan.warning:
            self.report({'WARNING'}, f"'{plan.obj.name}': {plan.warning}")
        kept = apply_plan(plan)
        if kept:
            self.report({'INFO'}, backups.kept_message(kept))
        written = len(plan.frames) if plan.rows is None else int(plan.rows.size)
        left_out = plan.excluded + plan.mapping.unmapped
        settings = getattr(context.scene, "orthoface", None)
        if settings is not None and hasattr(settings, "character"):
            settings.character = plan.obj.name
            settings.retarget_residual = residual_text(plan.residual_mm)
        self.report({'INFO'}, f"Retargeted onto '{plan.obj.name}': {len(plan.mapping)} shape keys, {written} of "
                              f"{len(plan.frames)} frames written; {residual_text(plan.residual_mm)}; left out: "
                              f"{', '.join(left_out) if left_out else 'none'}")
        return {'FINISHED'}


classes = (ORTHOFACE_OT_retarget,)
register, unregister = bpy.utils.register_classes_factory(classes)
