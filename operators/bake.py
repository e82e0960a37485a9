"""Bake Markers: the model object's shape-key curves (edits included) evaluated into a new take of marker empties,
ready to export: ``reconstruct(weights as the viewport shows them) + residual``, so unedited curves give back the
projected take and edits move only what the weights move (conventions: :mod:`operators.model`)."""

from dataclasses import dataclass

import bpy
import numpy as np
from bpy.props import StringProperty

from .. import schema
from ..core import axes, mocap, planning, storage
from ..core.model import OrthoBlendshapeModel
from . import model_data, playback, provenance
from . import regions as regions_ops
from .base import (
    ModelError,
    ModelProperty,
    OrthoFaceOperator,
    find_model_object,
    object_mode_poll,
    projected_model_poll,
)
from .progress import Progress
from .take_data import ImportPlan, build_take, take_head, take_markers


@dataclass
class BakePlan:
    """The take a bake will create (``take``), from model object ``obj`` projected from take ``source``."""

    obj: object
    model: OrthoBlendshapeModel
    take: ImportPlan
    source: str
    n_clamped: int = 0      # curve values past their slider range: baked as the viewport shows them, clamped


def plan_bake(context, model_name: str, name: str, refused: str = "Bake refused: ") -> BakePlan:
    """Evaluate the model's animation into marker positions; changes nothing. Raises ModelError whose message
    starts with ``refused`` (the operator the user pressed)."""
    obj = find_model_object(context, model_name)
    model = model_data.get_model(obj)
    data = model_data.checked_stored(obj, schema.PROJECTION_KEY, storage.check_projection, model) \
        if model_data.has_projection(obj) else None
    if data is None:
        raise ModelError(f"Model '{obj.name}' has no projected take to bake: run Project Take first")
    provenance.check_current(obj, "Bake Markers")
    frames, valid = data["frames"], data["valid"].astype(bool)
    # What Blender plays (operators/playback.py): modifiers, mutes and slider ranges evaluated; NLA, drivers and
    # non-finite values refused.
    played = playback.played_values(obj, model_data.model_key(obj), model.names, frames[valid],
                                    what=refused)
    shown = np.zeros((frames.size, model.n_components))
    shown[valid] = played.values
    n_clamped = played.n_clamped
    weights = model.values_to_weights(shown)
    labels = [str(s) for s in data["labels"]]
    try:
        positions = planning.reconstruct_take(model, weights, data["valid"], data["residual"], labels,
                                              [str(s) for s in data["extra_labels"]], data["extra"])
    except ValueError as error:
        raise ModelError(f"The projection stored in '{obj.name}' does not match its model: {error}") from error
    up_axis, scale = str(data["up_axis"]), float(data["scale"])
    projected = provenance.projected_take(obj)          # by id: a renamed take is still the source
    source = projected.name if projected is not None else str(obj.get(schema.PROJECTION_TAKE_KEY, obj.name))
    take = mocap.Take(labels=labels, positions=axes.to_file(positions, up_axis, scale),
                      rate=float(data["rate"]), first_frame=int(data["first_frame"]), source_units="m",
                      source_path="")
    plan = ImportPlan(name=name or f"{source} Baked", take=take, positions=positions, frames=frames,
                      frame_step=float(data["frame_step"]), up_axis=up_axis, scale=scale, scene_fps=None)
    return BakePlan(obj=obj, model=model, take=plan, source=source, n_clamped=n_clamped)


class ORTHOFACE_OT_bake_markers(OrthoFaceOperator, ModelProperty, bpy.types.Operator):
    """Turn the model's animation, edits included, into a new take of markers, ready to export"""
    bl_idname = "orthoface.bake_markers"
    bl_label = "Bake Markers"
    bl_options = {'REGISTER', 'UNDO'}

    name: StringProperty(name="Take Name", default="", description="Name of the new take (empty: '<take> Baked')")

    @classmethod
    def poll(cls, context):
        return object_mode_poll(cls, context) and projected_model_poll(cls, context)

    def run(self, context):
        with Progress(context, "Bake Markers", 2) as progress:
            progress.step(0, "reconstructing the markers")
            bake = plan_bake(context, self.model, self.name)
            progress.step(1, "keying the baked take")
            settings = getattr(context.scene, "orthoface", None)
            active = settings.take if settings is not None else ""
            coll = build_take(context, bake.take)
        if settings is not None:
            settings.take = active          # keep working on the source take; the bake is for export
        source = bpy.data.collections.get(bake.source)
        if source is not None:
            regions = {schema.marker_label(m): schema.marker_region(m) for m in take_markers(source)}
            for marker in take_markers(coll):
                regions_ops.set_marker_region(marker, regions.get(schema.marker_label(marker), ""))
        schema.set_take_fields(coll, baked_from=bake.obj.name)
        if source is not None and take_head(source) is not None and provenance.projected_stabilized(bake.obj, source):
            schema.set_take_fields(coll, head_take=source.name)  # in the source's stabilised frame: share its head
        bake.obj[schema.LAST_BAKE_KEY] = coll.name
        take = bake.take.take
        if bake.n_clamped:
            self.report({'WARNING'}, f"{bake.n_clamped} curve value(s) of '{bake.obj.name}' are past their "
                                     f"shape key's slider range: baked clamped, as the viewport shows them")
        self.report({'INFO'}, f"Baked '{bake.obj.name}' into take '{coll.name}': {take.n_markers} markers, "
                              f"{take.n_frames} frames")
        return {'FINISHED'}


classes = (ORTHOFACE_OT_bake_markers,)
register, unregister = bpy.utils.register_classes_factory(classes)
