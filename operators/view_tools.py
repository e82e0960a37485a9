"""Getting started and looking: *Import Demo Take*, the Take picker (*Set Active Take*), *Show Original* (a ghost
of the captured take in place) and *Solo Region* (only one region's weight curves in the Graph Editor).

The ghost is a copy of the model's mesh whose shape keys play the take as captured (its projected weights, read
from the take's markers, not from the edited curves), drawn as a wireframe in front; or, as points, the take's own
marker empties made visible. It is tagged ``schema.GHOST_KEY`` with the model's name, and removed by showing
``'NONE'`` (or by showing the ghost again, which rebuilds it from the take as it is).
"""

import os
import tempfile

import bpy
import numpy as np
from bpy.props import BoolProperty, EnumProperty, FloatProperty

from .. import schema
from ..core import mocap, synth
from ..core.regions import REGION_NAMES
from . import blend_data
from . import model_data as model_ops
from .base import (
    ModelError,
    ModelProperty,
    OrthoFaceError,
    OrthoFaceOperator,
    find_model_object,
    model_poll,
    object_mode_poll,
    takes,
)
from .take_data import build_take, read_take_positions, take_markers, take_sample_frames

DEMO_NAME = "Demo Take"


# ----------------------------------------------------------------------------------------------------------
# The demo take

def import_demo_take(context, seconds: float, stabilize: bool):
    """A take of the procedural demo face (:func:`core.synth.demo_take`), imported as a file would be."""
    from . import mocap_files
    take = synth.demo_take(seconds=seconds, rate=60.0)
    with tempfile.TemporaryDirectory() as folder:
        path = os.path.join(folder, f"{DEMO_NAME}.c3d")
        mocap.write(take, path)
        plan = mocap_files.plan_import(path, context.scene, stabilize_head=stabilize,
                                       reference_markers=", ".join(take.reference_labels))
    plan.take.source_path = ""
    return build_take(context, plan), plan


# ----------------------------------------------------------------------------------------------------------
# The ghost of the original capture

def ghosts_of(obj) -> list:
    return [o for o in bpy.data.objects if o.get(schema.GHOST_KEY) == obj.name]


def remove_ghosts(obj) -> int:
    found = ghosts_of(obj)
    for ghost in found:
        mesh, key = ghost.data, ghost.data.shape_keys
        action = key.animation_data.action if key is not None and key.animation_data else None
        bpy.data.objects.remove(ghost)
        if key is not None:
            key.animation_data_clear()
        if mesh.users == 0:
            bpy.data.meshes.remove(mesh)
        if action is not None and action.users == 0:
            bpy.data.actions.remove(action)
    return len(found)


def _source_take(obj):
    name = str(obj.get(schema.PROJECTION_TAKE_KEY, "") or obj.get(schema.MODEL_TAKE_KEY, ""))
    take = bpy.data.collections.get(name)
    if take is None:
        raise ModelError(f"Model '{obj.name}': its take '{name}' is gone")
    return take


def show_ghost_face(context, obj):
    """A wireframe copy of the model whose shape keys play the captured take. Returns it."""
    model = model_ops.get_model(obj)
    take = _source_take(obj)
    markers = take_markers(take)
    frames = take_sample_frames(take, markers)
    labels = [schema.marker_label(marker) for marker in markers]
    positions = read_take_positions(take, markers, frames)
    try:
        modelled = positions[:, model.marker_indices(labels)]
    except ValueError as error:
        raise ModelError(f"Take '{take.name}': {error}") from error
    valid = ~np.isnan(modelled).any(axis=(1, 2))
    values = np.full((frames.size, len(model.names)), np.nan)
    if valid.any():
        values[valid] = model.weights_to_values(model.project(modelled[valid], model.model_labels))
    remove_ghosts(obj)
    mesh = obj.data.copy()                       # the model's mesh and shape keys, animation dropped below
    mesh.name = f"{obj.name} Original"
    ghost = bpy.data.objects.new(f"{obj.name} Original", mesh)
    for collection in obj.users_collection:
        collection.objects.link(ghost)
    ghost.parent = obj.parent
    ghost.matrix_parent_inverse = obj.matrix_parent_inverse.copy()
    ghost.matrix_basis = obj.matrix_basis.copy()
    ghost.display_type = 'WIRE'
    ghost.show_in_front = True
    ghost.hide_select = True
    ghost[schema.GHOST_KEY] = obj.name
    key = mesh.shape_keys
    if key.animation_data is not None:
        key.animation_data_clear()
    blend_data.write_shape_key_values(key, model.names, frames, values,
                                      [name.rsplit(".", 1)[0] for name in model.names],
                                      action_name=f"{obj.name} Original Weights")
    model_ops.widen_sliders(key, model.names, np.nan_to_num(values))
    return ghost


def set_take_visible(context, take, visible: bool) -> None:
    """Show or hide a take's markers in the viewport (its view-layer collection)."""
    def find(layer):
        if layer.collection == take:
            return layer
        for child in layer.children:
            found = find(child)
            if found is not None:
                return found
        return None

    layer = find(context.view_layer.layer_collection)
    if layer is not None:
        layer.hide_viewport = not visible
    take.hide_viewport = False if visible else take.hide_viewport


# ----------------------------------------------------------------------------------------------------------
# Solo region

def solo_region(obj, region: str) -> int:
    """Hide every weight curve of ``obj`` but ``region``'s ('' shows them all); returns the curves shown."""
    model = model_ops.get_model(obj)
    key = model_ops.model_key(obj)
    if region and region not in model.region_components:
        raise ModelError(f"Model '{obj.name}' has no {region} region")
    shown = 0
    for name in model.names:
        fcurve = blend_data.find_fcurve(key, blend_data.shape_key_data_path(name)) if key is not None else None
        if fcurve is None:
            continue
        visible = not region or name.rsplit(".", 1)[0] == region
        fcurve.hide = not visible
        fcurve.select = visible and bool(region)
        shown += visible
    return shown


# ----------------------------------------------------------------------------------------------------------
# Operators

_TAKE_ITEMS: list = []      # Blender keeps pointers to a dynamic enum's strings: hold them here


def _take_items(self, context):
    _TAKE_ITEMS[:] = [(t.name, t.name, f"Work on take '{t.name}'") for t in takes()] or [
        ('NONE', "No takes", "Import a take first")]
    return _TAKE_ITEMS


class ORTHOFACE_OT_set_active_take(OrthoFaceOperator, bpy.types.Operator):
    """Choose the take the OrthoFace tools work on"""
    bl_idname = "orthoface.set_active_take"
    bl_label = "Set Active Take"
    bl_options = {'REGISTER', 'UNDO'}
    bl_property = "take"

    take: EnumProperty(name="Take", items=_take_items, description="The take collection to work on")

    def run(self, context):
        if self.take in ("", 'NONE') or bpy.data.collections.get(self.take) is None:
            raise OrthoFaceError("No take to choose: import one first")
        context.scene.orthoface.take = self.take
        return {'FINISHED'}


class ORTHOFACE_OT_import_demo_take(OrthoFaceOperator, bpy.types.Operator):
    """Import a take of a procedural face (made on the spot, no file needed), to try OrthoFace out"""
    bl_idname = "orthoface.import_demo_take"
    bl_label = "Import Demo Take"
    bl_options = {'REGISTER', 'UNDO'}

    seconds: FloatProperty(name="Length", default=10.0, min=1.0, max=120.0, unit='TIME_ABSOLUTE',
                           description="How long the demo take is (60 frames a second)")
    stabilize: BoolProperty(name="Remove Head Motion", default=True,
                            description="Stabilise the markers on import, on the demo's skull markers (nose, "
                                        "temples)")

    @classmethod
    def poll(cls, context):
        return object_mode_poll(cls, context)

    def run(self, context):
        coll, plan = import_demo_take(context, self.seconds, self.stabilize)
        self.report({'INFO'}, f"Imported the demo take '{coll.name}': {plan.take.n_markers} markers, "
                              f"{plan.take.n_frames} frames")
        return {'FINISHED'}


class ORTHOFACE_OT_show_original(OrthoFaceOperator, ModelProperty, bpy.types.Operator):
    """Show the take as captured beside your edit: a wireframe face in place, or the capture's own markers"""
    bl_idname = "orthoface.show_original"
    bl_label = "Show Original"
    bl_options = {'REGISTER', 'UNDO'}

    display: EnumProperty(name="Show", default='FACE', items=[
        ('FACE', "Face", "A wireframe copy of the model playing the captured take"),
        ('POINTS', "Points", "The captured take's marker empties"),
        ('NONE', "Hide", "Remove the ghost face and hide the captured markers")],
        description="How to show the original capture")

    @classmethod
    def poll(cls, context):
        return model_poll(cls, context)

    def run(self, context):
        obj = find_model_object(context, self.model)
        take = _source_take(obj)
        if self.display == 'FACE':
            ghost = show_ghost_face(context, obj)
            self.report({'INFO'}, f"'{ghost.name}' plays '{take.name}' as captured (wireframe, in front)")
        elif self.display == 'POINTS':
            remove_ghosts(obj)
            set_take_visible(context, take, True)
            self.report({'INFO'}, f"Showing the markers of '{take.name}' as captured")
        else:
            removed = remove_ghosts(obj)
            set_take_visible(context, take, False)
            self.report({'INFO'}, f"Hid the original capture ({removed} ghost removed)")
        return {'FINISHED'}


def _solo_items(self, context):
    return [('ALL', "All Regions", "Show every region's curves")] + [
        (r, r.replace("_", " ").title(), f"Show only the {r.replace('_', ' ')} curves") for r in REGION_NAMES]


class ORTHOFACE_OT_solo_region(OrthoFaceOperator, ModelProperty, bpy.types.Operator):
    """Show only one region's weight curves in the Graph Editor (All Regions shows them all again)"""
    bl_idname = "orthoface.solo_region"
    bl_label = "Solo Region"
    bl_options = {'REGISTER', 'UNDO'}

    region: EnumProperty(name="Region", items=_solo_items, description="The region whose curves stay visible")

    @classmethod
    def poll(cls, context):
        return model_poll(cls, context)

    def run(self, context):
        obj = find_model_object(context, self.model)
        region = "" if self.region == 'ALL' else self.region
        shown = solo_region(obj, region)
        if context.view_layer.objects.get(obj.name) is not None:
            obj.select_set(True)                 # the Graph Editor lists the selected objects' curves
            context.view_layer.objects.active = obj
        what = region.replace("_", " ") if region else "every region"
        self.report({'INFO'}, f"Graph Editor: {shown} curve(s) of {what}")
        return {'FINISHED'}


classes = (ORTHOFACE_OT_set_active_take, ORTHOFACE_OT_import_demo_take, ORTHOFACE_OT_show_original,
           ORTHOFACE_OT_solo_region)
register, unregister = bpy.utils.register_classes_factory(classes)
