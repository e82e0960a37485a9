"""Face regions of marker empties: assign by hand, assign automatically, select a region's markers.

Conventions
-----------
* **Storage.** A marker's region is the plain string custom property ``orthoface_region`` (one of
  ``core.regions.REGION_NAMES``; see :mod:`schema`). No property = unassigned. Reference markers (nose,
  bridge, temples, brow centre) are left unassigned on purpose: they move with the skull, not with expressions.
* **Colour.** Assigning sets the empty's object colour (``obj.color``) to its region's colour
  (:data:`REGION_COLORS`; unassigned markers are grey), shown in the viewport with Object colour shading.
* **Auto-assignment** (:func:`core.regions.auto_assign`): name heuristics first, then geometry in a frontal
  face frame built from each marker's mean position. Blender's frame is Z up with the face looking toward -Y
  (how ``import_anim.facial_mocap`` brings in Y-up files); names refine that frame when they can.
"""

import bpy
import numpy as np
from bpy.props import BoolProperty, EnumProperty

from .. import schema
from ..core import axes
from ..core import regions as core_regions
from .base import OrthoFaceError, OrthoFaceOperator, TakeProperty, active_take, find_take, object_mode_poll, take_poll
from .take_data import read_take_positions, required_markers, take_markers

REGION_COLORS = core_regions.REGION_COLORS
UNASSIGNED_COLOR = core_regions.UNASSIGNED_COLOR

REGION_ITEMS = [(r, r.replace("_", " ").title(), f"The {r.replace('_', ' ')} region")
                for r in core_regions.REGION_NAMES]
_ASSIGN_ITEMS = REGION_ITEMS + [('NONE', "None", "Unassign: the marker is not in any region (e.g. a reference "
                                                 "marker)")]


# ----------------------------------------------------------------------------------------------------------
# Helpers other modules use

marker_region = schema.marker_region


def set_marker_region(obj, region: str) -> None:
    """Store ``region`` ('' or 'NONE' unassigns) on ``obj`` and colour it."""
    region = "" if region == 'NONE' else region
    schema.store_marker_region(obj, region)
    obj.color = REGION_COLORS[region] if region else UNASSIGNED_COLOR


def take_regions(collection) -> tuple[list, dict[str, list[str]], list[str]]:
    """(markers, region -> labels in canonical order, unassigned labels) of a take."""
    markers = take_markers(collection)
    by_region = {region: [] for region in core_regions.REGION_NAMES}
    unassigned = []
    for obj in markers:
        region = marker_region(obj)
        (by_region[region] if region else unassigned).append(schema.marker_label(obj))
    return markers, {r: labels for r, labels in by_region.items() if labels}, unassigned


def region_counts(collection) -> dict[str, int]:
    """Markers per region (every region, 0 when empty) of a take."""
    counts = dict.fromkeys(core_regions.REGION_NAMES, 0)
    if collection is not None:
        for obj in take_markers(collection):
            region = marker_region(obj)
            if region:
                counts[region] += 1
    return counts


def select_region_markers(context, region: str, extend: bool = False, take=None) -> int:
    """Select the markers of ``region`` in ``take`` (default: the active take); returns how many."""
    take = take if take is not None else active_take(context)
    if take is None:
        return 0
    view_layer = context.view_layer
    chosen = [obj for obj in take_markers(take) if marker_region(obj) == region]
    if not extend:
        for obj in view_layer.objects:
            if obj.select_get(view_layer=view_layer):
                obj.select_set(False, view_layer=view_layer)
    for obj in chosen:
        if view_layer.objects.get(obj.name) is not None:
            obj.select_set(True, view_layer=view_layer)
    if chosen and view_layer.objects.get(chosen[0].name) is not None:
        view_layer.objects.active = chosen[0]
    return len(chosen)


def rest_positions(collection, markers) -> np.ndarray:
    """(M, 3) mean location of each marker over the take (NaN for a marker never present), in bulk."""
    positions = read_take_positions(collection, markers)
    if positions.shape[0] == 0:
        return np.full((len(markers), 3), np.nan)
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(positions).all(axis=2)
        counts = valid.sum(axis=0)
        total = np.where(valid[..., None], positions, 0.0).sum(axis=0)
        return np.where(counts[:, None] > 0, total / np.maximum(counts, 1)[:, None], np.nan)


# Blender's face frame for imported takes: Z up, the face looking toward -Y (see core.axes).
BLENDER_UP = axes.BLENDER_UP
BLENDER_FORWARD = axes.BLENDER_FORWARD


# ----------------------------------------------------------------------------------------------------------
# Operators

def _selected_markers(context) -> list:
    return [obj for obj in (context.selected_objects or []) if schema.is_marker(obj)]


class ORTHOFACE_OT_assign_region(OrthoFaceOperator, bpy.types.Operator):
    """Put the selected markers in a face region (None takes them out of every region)"""
    bl_idname = "orthoface.assign_region"
    bl_label = "Assign Region"
    bl_options = {'REGISTER', 'UNDO'}

    region: EnumProperty(name="Region", items=_ASSIGN_ITEMS, default="jaw",
                         description="The region to put the selected markers in")

    @classmethod
    def poll(cls, context):
        if not object_mode_poll(cls, context):
            return False
        if not _selected_markers(context):
            cls.poll_message_set("Select marker empties of a take first")
            return False
        return True

    def run(self, context):
        markers = _selected_markers(context)
        if not markers:
            raise OrthoFaceError("No marker empties are selected")
        for obj in markers:
            set_marker_region(obj, self.region)
        what = "unassigned" if self.region == 'NONE' else f"assigned to {self.region}"
        self.report({'INFO'}, f"{len(markers)} marker(s) {what}")
        return {'FINISHED'}


class ORTHOFACE_OT_auto_regions(OrthoFaceOperator, TakeProperty, bpy.types.Operator):
    """Put every marker of the take in a face region, from its name or its place on the face"""
    bl_idname = "orthoface.auto_regions"
    bl_label = "Auto Assign Regions"
    bl_options = {'REGISTER', 'UNDO'}

    keep_existing: BoolProperty(name="Keep Existing", default=False,
                                description="Leave markers that already have a region as they are")

    @classmethod
    def poll(cls, context):
        return take_poll(cls, context)

    def run(self, context):
        coll = find_take(context, self.take)
        markers = required_markers(coll)
        labels = [schema.marker_label(obj) for obj in markers]
        result = core_regions.auto_assign(labels, rest_positions(coll, markers), BLENDER_UP, BLENDER_FORWARD)
        changed = 0
        for obj, label in zip(markers, labels, strict=True):
            if self.keep_existing and marker_region(obj):
                continue
            set_marker_region(obj, result.regions.get(label, ""))
            changed += 1
        counts = region_counts(coll)
        placed = sum(counts.values())
        self.report({'INFO'}, f"'{coll.name}': {placed} of {len(markers)} markers in "
                              f"{sum(1 for c in counts.values() if c)} regions"
                              + (f", {len(result.by_geometry)} placed by position" if result.by_geometry else "")
                              + (f"; reference (no region): {', '.join(result.reference)}"
                                 if result.reference else ""))
        if result.unplaced:
            shown = "; ".join(f"{label}: {why}" for label, why in list(result.unplaced.items())[:10])
            more = f" (and {len(result.unplaced) - 10} more)" if len(result.unplaced) > 10 else ""
            self.report({'WARNING'}, f"Could not place {len(result.unplaced)} marker(s): {shown}{more}")
        return {'FINISHED'}


class ORTHOFACE_OT_select_region(OrthoFaceOperator, bpy.types.Operator):
    """Select the markers of a face region in the active take"""
    bl_idname = "orthoface.select_region"
    bl_label = "Select Region Markers"
    bl_options = {'REGISTER', 'UNDO'}

    region: EnumProperty(name="Region", items=REGION_ITEMS, description="The region whose markers to select")
    extend: BoolProperty(name="Extend", default=False, description="Add to the selection instead of replacing it")

    @classmethod
    def poll(cls, context):
        if not object_mode_poll(cls, context):
            return False
        if active_take(context) is None:
            cls.poll_message_set("There is no active take (import one, or make one active)")
            return False
        return True

    def run(self, context):
        count = select_region_markers(context, self.region, self.extend)
        if not count:
            self.report({'WARNING'}, f"No marker of the active take is in {self.region}")
            return {'CANCELLED'}
        self.report({'INFO'}, f"Selected {count} {self.region} marker(s)")
        return {'FINISHED'}


classes = (
    ORTHOFACE_OT_assign_region,
    ORTHOFACE_OT_auto_regions,
    ORTHOFACE_OT_select_region,
)

register, unregister = bpy.utils.register_classes_factory(classes)
