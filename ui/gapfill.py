"""The Take panel's Gaps box: how many samples are missing and filled, Fill Gaps (pick a method) and Restore.
Draw only: the counts come from :func:`operators.gapfill.gap_counts`."""

import bpy

from ..operators import base
from ..operators import gapfill as gapfill_ops
from .panels import _OrthoFacePanel


class VIEW3D_PT_orthoface_gaps(_OrthoFacePanel, bpy.types.Panel):
    """Missing marker samples of the active take, and filling them from the rest of the face"""
    bl_idname = "VIEW3D_PT_orthoface_gaps"
    bl_label = "Gaps"
    bl_parent_id = "VIEW3D_PT_orthoface_take"

    @classmethod
    def poll(cls, context):
        return base.active_take(context) is not None

    def draw(self, context):
        layout = self.layout
        take = base.active_take(context)
        if take is None:
            layout.label(text="No take: import one", icon='INFO')
            return
        counts = gapfill_ops.gap_counts(take)
        col = layout.column(align=True)
        if counts.missing:
            col.label(text=f"Missing: {counts.missing} samples on {counts.markers_with_gaps} markers",
                      icon='ERROR')
        else:
            col.label(text="No gaps", icon='CHECKMARK')
        if counts.filled:
            col.label(text=f"Filled: {counts.filled} samples on {counts.markers_filled} markers", icon='KEYFRAME')
        row = layout.row(align=True)
        row.enabled = bool(counts.missing or counts.filled)
        op = row.operator("orthoface.fill_gaps", text="Fill Gaps", icon='GRAPH')
        op.take = take.name
        row.operator_menu_enum("orthoface.fill_gaps", "method", text="", icon='DOWNARROW_HLT')
        if counts.filled:
            layout.operator("orthoface.restore_gaps", icon='LOOP_BACK').take = take.name


classes = (VIEW3D_PT_orthoface_gaps,)

register, unregister = bpy.utils.register_classes_factory(classes)
