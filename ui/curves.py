"""The Curves box of the OrthoFace sidebar: the control-curve tolerance, Fit / Bake / Fix, and the key counts
before and after. Draw only."""

import bpy

from ..operators import base
from ..operators import control_curves as curves_ops
from .panels import ORDER, _OrthoFacePanel


class VIEW3D_PT_orthoface_curves(_OrthoFacePanel, bpy.types.Panel):
    """Catmull-Rom control curves: a few keys per blendshape curve instead of one per frame"""
    bl_idname = "VIEW3D_PT_orthoface_curves"
    bl_label = "Curves"
    bl_parent_id = "VIEW3D_PT_orthoface"
    bl_order = ORDER["Curves"]

    def draw(self, context):
        layout = self.layout
        obj = base.active_model_object(context)
        if obj is None:
            layout.label(text="Build a model first", icon='INFO')
            return
        box = layout.box()
        box.prop(obj.orthoface, "curve_tolerance")
        row = box.row(align=True)
        fit = row.operator("orthoface.fit_curves", text="Fit", icon='IPO_BEZIER')
        fit.tolerance = obj.orthoface.curve_tolerance
        fit.model = obj.name
        selected = row.operator("orthoface.fit_curves", text="Fit Selected")
        selected.tolerance = obj.orthoface.curve_tolerance
        selected.regions = 'SELECTED'
        selected.model = obj.name
        row = box.row(align=True)
        row.operator("orthoface.fix_curves", text="Recalculate Handles", icon='HANDLE_FREE').model = obj.name
        row.operator("orthoface.bake_curves", text="Bake to Per-Frame Keys", icon='KEYFRAME').model = obj.name
        record = curves_ops.curve_record(obj)
        if record.get("regions"):
            col = box.column(align=True)
            col.label(text=f"Keys: {record['dense_keys']:,} -> {record['control_keys']:,} "
                           f"({record['dense_keys'] / max(record['control_keys'], 1):.1f}x fewer)")
            col.label(text=f"Fitted at {record['tolerance']:g} mm: {len(record['regions'])} region(s)")
            if record.get("backup"):
                col.label(text=f"Dense keys kept in '{record['backup']}'", icon='FILE_BACKUP')
        else:
            box.label(text="One key per frame (not fitted)")


classes = (VIEW3D_PT_orthoface_curves,)

register, unregister = bpy.utils.register_classes_factory(classes)
