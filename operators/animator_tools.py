"""Tools an animator expects on the sliders: *Set Neutral Frame* (slider 0 is a chosen frame's pose), *Flip Sign*
(a slider's positive direction) and *Mirror Edit* (an edit of one side copied to the other through the markers).

Each rewrites the model consistently, in one undo step, so nothing the animator did is lost:

* the stored model (:mod:`core.neutral` recentres it; :func:`core.sliders.flip_components` flips components),
  kept under the same build token, so bound faces and the curve record stay valid, with the cache refreshed;
* every weight curve of the model, the current action's and its backups' alike (an affine map of each curve's
  keys and handles: a neutral shifts values, a flip negates them), the snapshot and the stored residuals: every
  frame's baked pose is unchanged, edits included;
* the model's shape keys (``Basis`` = the model's rest, key k = rest + σ_k · basis_k), the slider ranges, and the
  shape keys of face meshes bound to the model.

Mirror Edit writes the mirrored weights into the target region's curves and propagates them like any edit.
"""

import bpy
import numpy as np
from bpy.props import BoolProperty, EnumProperty, IntProperty, StringProperty

from .. import schema
from ..core import axes, mirror, neutral, sliders, storage
from ..core.propagate import EDIT_TOLERANCE
from ..core.regions import REGION_NAMES
from . import backups, blend_data, propagation
from . import bind as bind_ops
from . import control_curves as curves_ops
from . import model_data as model_ops
from .base import (
    ModelError,
    ModelProperty,
    OrthoFaceOperator,
    find_model_object,
    find_take,
    model_poll,
    projected_model_poll,
)
from .take_data import read_take_positions, take_markers, take_sample_frames

# ----------------------------------------------------------------------------------------------------------
# Rewriting a model in place

def _model_actions(obj) -> list:
    """The actions holding ``obj``'s weight curves: the current one and every backup."""
    found = [backups.weights_action(obj), *backups.backups_of(obj)]
    seen, actions = set(), []
    for action in found:
        if action is not None and action.name not in seen:
            seen.add(action.name)
            actions.append(action)
    return actions


def _map_curves(obj, model, scale: np.ndarray, offset: np.ndarray) -> None:
    """Every weight curve of ``obj`` (all its actions): value -> scale[k] * value + offset[k], keys and handles."""
    columns = {blend_data.shape_key_data_path(name): k for k, name in enumerate(model.names)}
    for action in _model_actions(obj):
        for fcurve in blend_data.action_fcurves(action):
            k = columns.get(fcurve.data_path)
            if k is not None and (scale[k] != 1.0 or offset[k] != 0.0):
                blend_data.map_fcurve_values(fcurve, float(scale[k]), float(offset[k]))
        action.update_tag()


def _write_shape_keys(obj, model) -> None:
    """The model's shape keys and mesh from ``model``: Basis at its rest, key k at rest + σ_k · basis_k."""
    key = model_ops.model_key(obj)
    rest = model.mean.reshape(-1, 3)
    blend_data.set_vertex_positions(obj.data, rest)
    blend_data.set_shape_key_coordinates(key.key_blocks[0], rest)
    coordinates = model.mean[None] + model.standard_deviations[:, None] * model.basis
    for k, name in enumerate(model.names):
        blend_data.set_shape_key_coordinates(key.key_blocks[name], coordinates[k])
    obj.data.update()


def _map_faces(obj, model, scale: np.ndarray, rest_values: np.ndarray) -> None:
    """Bound faces follow: key k's delta times scale[k]; the rest moves by the deltas times ``rest_values``."""
    for face in bind_ops.bound_faces(obj):
        key = face.data.shape_keys
        if key is None:
            continue
        basis = blend_data.shape_key_coordinates(key.key_blocks[0])
        deltas = {name: blend_data.shape_key_coordinates(key.key_blocks[name]) - basis
                  for name in model.names if key.key_blocks.get(name) is not None}
        rest = basis + sum((rest_values[k] * deltas[name] for k, name in enumerate(model.names) if name in deltas),
                           np.zeros_like(basis))
        blend_data.set_vertex_positions(face.data, rest)
        blend_data.set_shape_key_coordinates(key.key_blocks[0], rest)
        for k, name in enumerate(model.names):
            if name in deltas:
                blend_data.set_shape_key_coordinates(key.key_blocks[name], rest + scale[k] * deltas[name])
        face.data.update()


def _require_shape_keys(obj, model) -> None:
    """ModelError (before anything is written) when the model object lost shape keys its model needs."""
    key = model_ops.model_key(obj)
    missing = [name for name in model.names if key is None or key.key_blocks.get(name) is None]
    if missing:
        raise ModelError(f"Model '{obj.name}' lost shape keys {', '.join(missing)}; rebuild it")


def _store_model(obj, model) -> None:
    blend_data.store_arrays(obj, schema.MODEL_KEY, model.to_dict())
    model_ops.remember_model(obj, str(obj.get(schema.TOKEN_KEY, "")), model)


def _projected(obj, model):
    """(projection, snapshot) arrays of a projected model object; ModelError if it has none."""
    if not model_ops.has_projection(obj):
        raise ModelError(f"Model '{obj.name}' has no projected take: run Project Take first")
    projection = model_ops.checked_stored(obj, schema.PROJECTION_KEY, storage.check_projection, model)
    snapshot = model_ops.checked_stored(obj, schema.SNAPSHOT_KEY, storage.check_snapshot, model)
    if projection is None or snapshot is None:
        raise ModelError(f"Model '{obj.name}' lost its projection: run Project Take again")
    return projection, snapshot


def _store_snapshot(obj, snapshot) -> None:
    """Rewrite the snapshot (its arrays only: dropping live mode's tag tells it another tool rewrote it)."""
    blend_data.store_arrays(obj, schema.SNAPSHOT_KEY, {name: snapshot[name] for name in ("frames", "valid",
                                                                                          "weights")})


def _current_values(obj, model, frames) -> np.ndarray:
    return blend_data.read_shape_key_values(model_ops.model_key(obj), model.names, frames)


def _widen(obj, model, frames) -> None:
    model_ops.widen_sliders(model_ops.model_key(obj), model.names, _current_values(obj, model, frames))


# ----------------------------------------------------------------------------------------------------------
# Neutral frame

def original_pose(obj, model, frame: float) -> np.ndarray:
    """(Mm, 3) the modelled markers at ``frame`` of the take ``obj`` was projected from (or built from), as
    captured."""
    name = str(obj.get(schema.PROJECTION_TAKE_KEY, "") or obj.get(schema.MODEL_TAKE_KEY, ""))
    take = bpy.data.collections.get(name)
    if take is None:
        raise ModelError(f"Model '{obj.name}': its take '{name}' is gone; cannot read a frame of it")
    markers = take_markers(take)
    frames = take_sample_frames(take, markers)
    row = np.flatnonzero(np.abs(frames - frame) < 1e-3)
    if row.size == 0:
        raise ModelError(f"Frame {frame:g} is not a frame of take '{take.name}' ({frames[0]:g} to {frames[-1]:g})")
    positions = read_take_positions(take, markers, frames[row[:1]])[0]
    labels = [schema.marker_label(marker) for marker in markers]
    try:
        return positions[model.marker_indices(labels)]
    except ValueError as error:
        raise ModelError(f"Take '{take.name}': {error}") from error


def set_neutral_frame(obj, frame: float) -> None:
    """Make ``frame``'s captured pose ``obj``'s slider 0 (see the module docstring). Raises ModelError."""
    model = model_ops.get_model(obj)
    _require_shape_keys(obj, model)
    projection, snapshot = _projected(obj, model)
    pose = original_pose(obj, model, frame)
    updated = type(model).from_dict(model.to_dict())
    try:
        shift = neutral.recentred(updated, pose)
    except ValueError as error:
        raise ModelError(f"Frame {frame:g}: {error}") from error
    values_shift = -shift.weights / model.standard_deviations
    check = _current_values(obj, model, snapshot["frames"]) + values_shift
    model_ops.check_displayable(check[snapshot["valid"].astype(bool)], model.names, snapshot["frames"])
    valid = projection["valid"].astype(bool)
    projection["residual"][valid] -= shift.residual.astype(np.float32)
    snapshot["weights"][snapshot["valid"].astype(bool)] -= shift.weights
    _map_curves(obj, model, np.ones(len(model.names)), values_shift)
    _store_model(obj, updated)
    blend_data.store_arrays(obj, schema.PROJECTION_KEY, projection)
    _store_snapshot(obj, snapshot)
    _write_shape_keys(obj, updated)
    _map_faces(obj, model, np.ones(len(model.names)), -values_shift)
    _widen(obj, updated, snapshot["frames"])
    obj[schema.NEUTRAL_FRAME_KEY] = float(frame)


# ----------------------------------------------------------------------------------------------------------
# Flip sign

def flip_sign(obj, name: str) -> None:
    """Reverse blendshape ``name``'s slider on ``obj`` (model, curves, snapshot, shape keys, bound faces)."""
    model = model_ops.get_model(obj)
    if name not in model.names:
        raise ModelError(f"Model '{obj.name}' has no blendshape '{name}'")
    _require_shape_keys(obj, model)
    k = model.names.index(name)
    updated = type(model).from_dict(model.to_dict())
    sliders.flip_components(updated, [k])
    scale = np.ones(len(model.names))
    scale[k] = -1.0
    key = model_ops.model_key(obj)
    block = key.key_blocks[name]
    if model_ops.has_projection(obj):
        _, snapshot = _projected(obj, model)
        snapshot["weights"][:, k] *= -1.0
        _store_snapshot(obj, snapshot)
    _map_curves(obj, model, scale, np.zeros(len(model.names)))
    _store_model(obj, updated)
    _write_shape_keys(obj, updated)
    _map_faces(obj, model, scale, np.zeros(len(model.names)))
    block.slider_min, block.slider_max = -block.slider_max, -block.slider_min
    block.value = -block.value
    for face in bind_ops.bound_faces(obj):
        face_block = face.data.shape_keys.key_blocks.get(name) if face.data.shape_keys else None
        if face_block is not None:
            face_block.slider_min, face_block.slider_max = block.slider_min, block.slider_max


# ----------------------------------------------------------------------------------------------------------
# Mirror edit

def mirror_model_edit(obj, region: str, scene=None, propagate: bool = True) -> tuple[str, int, float]:
    """Copy the edit of ``region`` (its weights now against the captured take's) onto its mirror region's curves,
    then propagate. Returns (target region, frames changed, mm the target's blendshapes could not show)."""
    model = model_ops.get_model(obj)
    target = mirror.mirror_region(region)
    if target is None:
        raise ModelError(f"{region.replace('_', ' ').title()} is in the middle of the face: it has no mirror")
    if region not in model.region_components or target not in model.region_components:
        raise ModelError(f"Model '{obj.name}' lacks the {region} or {target} region")
    if getattr(obj.orthoface, f"lock_{target}", False):
        raise ModelError(f"{target.replace('_', ' ').title()} is locked: unlock it to mirror onto it")
    _require_shape_keys(obj, model)
    projection, snapshot = _projected(obj, model)
    frames, valid = snapshot["frames"], snapshot["valid"].astype(bool)
    name = str(obj.get(schema.PROJECTION_TAKE_KEY, ""))
    take = find_take(bpy.context, name)
    markers = take_markers(take)
    labels = [schema.marker_label(marker) for marker in markers]
    captured = read_take_positions(take, markers, frames)[:, model.marker_indices(labels)]
    residual = projection["residual"].astype(np.float64)
    original = model.project(captured - residual, model.model_labels)       # the weights as projected
    current = model.values_to_weights(_current_values(obj, model, frames))
    source = model.region_components[region]
    edited = valid & _source_edited(obj, model, region, current - original)
    delta = np.where(edited[:, None], current[:, source] - original[:, source], 0.0)
    edit = mirror.mirror_edit(model, delta, region, axes.BLENDER_UP, axes.BLENDER_FORWARD, target)
    new = current.copy()                    # frames the source did not change keep the target as it is
    new[np.ix_(edited, edit.columns)] = original[np.ix_(edited, edit.columns)] + edit.delta[edited]
    sigma = model.standard_deviations
    changed = valid & (np.abs((new - current)[:, edit.columns]) > EDIT_TOLERANCE * sigma[edit.columns]).any(axis=1)
    if not changed.any():
        return target, 0, edit.lost * 1e3
    values = model.weights_to_values(new)
    model_ops.check_displayable(values[changed][:, edit.columns], [model.names[k] for k in edit.columns],
                                frames[changed])
    _write_region(obj, model, target, frames[valid], values[valid][:, edit.columns], changed[valid])
    _widen(obj, model, frames)
    pending = np.abs(current[:, source] - snapshot["weights"][:, source]) > EDIT_TOLERANCE * sigma[source]
    if propagate:
        # The source is where the edit came from: it must not move in answer to its own mirror (unless it holds
        # edits not propagated yet, which propagate with the mirror as edits of both).
        settings = obj.orthoface
        lock = f"lock_{region}"
        was_locked = getattr(settings, lock)
        setattr(settings, lock, was_locked or not pending[valid].any())
        try:
            propagation.propagate_model_edits(obj)
        finally:
            setattr(settings, lock, was_locked)
    return target, int(changed.sum()), edit.lost * 1e3


def _source_edited(obj, model, region: str, delta) -> np.ndarray:
    """(F,) frames where ``region`` moved from the captured take: by more than the edit tolerance, or, on fitted
    control curves, by more than the fit's tolerance at any marker (the fit itself moves every frame that much)."""
    rows = model.region_components[region]
    sigma = model.standard_deviations[rows]
    if region not in curves_ops.fitted_regions(obj):
        return (np.abs(delta[:, rows]) > EDIT_TOLERANCE * sigma).any(axis=1)
    tolerance_m = 1e-3 * float(curves_ops.curve_record(obj).get("tolerance", 0.0))
    moved = (np.nan_to_num(delta[:, rows]) @ model.basis[np.ix_(rows, model.region_columns[region])])
    return np.linalg.norm(moved.reshape(len(delta), -1, 3), axis=2).max(axis=1) > tolerance_m


def _write_region(obj, model, region: str, frames, values, changed) -> None:
    """Key ``values`` (F, k: the region's blendshapes on every frame ``frames``) where ``changed``: into the
    per-frame keys, or, on a fitted region, as control keys refitted over the changed span within the fit's
    tolerance."""
    columns = model.region_components[region]
    if region in curves_ops.fitted_regions(obj):
        span = frames[changed]
        curves_ops.write_control_keys(obj, region, frames, values, float(span[0]), float(span[-1]))
        return
    key = model_ops.model_key(obj)
    for j, k in enumerate(columns):
        fcurve = blend_data.find_fcurve(key, blend_data.shape_key_data_path(model.names[k]))
        blend_data.write_keys(fcurve, frames[changed], values[changed, j], replace=False)


# ----------------------------------------------------------------------------------------------------------
# What the sliders mean (for the Weights panel)

_MEANINGS: dict[int, tuple[object, list, np.ndarray]] = {}


def slider_labels(obj, model) -> tuple[list, np.ndarray]:
    """(label per component, e.g. "Open", share 0-1 of its region's motion) of ``obj``'s ``model``, measured once
    per stored model (:mod:`core.sliders`)."""
    cached = _MEANINGS.get(obj.session_uid)
    if cached is None or cached[0] is not model:
        meaning = sliders.measure(model, axes.BLENDER_UP, axes.BLENDER_FORWARD)
        cached = _MEANINGS[obj.session_uid] = (model, meaning.labels, sliders.variance_shares(model))
    return cached[1], cached[2]


# ----------------------------------------------------------------------------------------------------------
# Operators

def _region_items(self, context):
    return [(r, r.replace("_", " ").title(), f"Mirror the {r.replace('_', ' ')} edit onto "
             f"the {mirror.mirror_region(r).replace('_', ' ')}") for r in REGION_NAMES if mirror.mirror_region(r)]


class ORTHOFACE_OT_set_neutral_frame(OrthoFaceOperator, ModelProperty, bpy.types.Operator):
    """Make a frame's captured pose the model's rest pose (and Retarget's): every slider reads 0 on that frame"""
    bl_idname = "orthoface.set_neutral_frame"
    bl_label = "Set Neutral Frame"
    bl_options = {'REGISTER', 'UNDO'}

    frame: IntProperty(name="Frame", default=-1, description="The frame whose pose becomes slider 0 (-1: the "
                                                             "current frame)")

    @classmethod
    def poll(cls, context):
        return projected_model_poll(cls, context)

    def run(self, context):
        obj = find_model_object(context, self.model)
        frame = context.scene.frame_current if self.frame < 0 else self.frame
        set_neutral_frame(obj, float(frame))
        context.scene.frame_set(context.scene.frame_current)     # the sliders show the shifted curves now
        self.report({'INFO'}, f"Frame {frame} is now the neutral pose of '{obj.name}': its sliders read 0 there")
        return {'FINISHED'}


class ORTHOFACE_OT_flip_sign(OrthoFaceOperator, ModelProperty, bpy.types.Operator):
    """Reverse a slider's direction; the face does not change, only which way is positive"""
    bl_idname = "orthoface.flip_sign"
    bl_label = "Flip Sign"
    bl_options = {'REGISTER', 'UNDO'}

    blendshape: StringProperty(name="Blendshape", default="", description="The shape key to flip, e.g. 'jaw.2'")

    @classmethod
    def poll(cls, context):
        return model_poll(cls, context)

    def run(self, context):
        obj = find_model_object(context, self.model)
        flip_sign(obj, self.blendshape)
        context.scene.frame_set(context.scene.frame_current)     # the slider shows the flipped curve now
        self.report({'INFO'}, f"Flipped '{self.blendshape}' of '{obj.name}': positive now moves the other way")
        return {'FINISHED'}


class ORTHOFACE_OT_mirror_edit(OrthoFaceOperator, ModelProperty, bpy.types.Operator):
    """Copy your edit of a left or right region onto the other side (through the markers) and propagate it"""
    bl_idname = "orthoface.mirror_edit"
    bl_label = "Mirror Edit"
    bl_options = {'REGISTER', 'UNDO'}

    region: EnumProperty(name="From", items=_region_items, description="The region whose edit is mirrored")
    propagate: BoolProperty(name="Propagate", default=True,
                            description="Propagate the mirrored edit to the other regions, as Propagate Edits does")

    @classmethod
    def poll(cls, context):
        return projected_model_poll(cls, context)

    def run(self, context):
        obj = find_model_object(context, self.model)
        target, n_frames, lost = mirror_model_edit(obj, self.region, context.scene, self.propagate)
        if not n_frames:
            self.report({'INFO'}, f"No edit of the {self.region.replace('_', ' ')} to mirror")
            return {'FINISHED'}
        self.report({'INFO'}, f"Mirrored the {self.region.replace('_', ' ')} edit onto the "
                              f"{target.replace('_', ' ')} on {n_frames} frame(s) (its blendshapes show it to "
                              f"within {lost:.2f} mm)")
        return {'FINISHED'}


classes = (ORTHOFACE_OT_set_neutral_frame, ORTHOFACE_OT_flip_sign, ORTHOFACE_OT_mirror_edit)
register, unregister = bpy.utils.register_classes_factory(classes)
