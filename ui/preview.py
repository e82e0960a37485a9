"""The sidebar's Preview box: bind a face mesh, show the three-panel comparison, render it. Draw only."""

import bpy

from .. import schema
from ..operators import base
from ..operators import bind as bind_ops
from ..operators import comparison as comparison_ops
from .panels import ORDER, _OrthoFacePanel


class VIEW3D_PT_orthoface_preview(_OrthoFacePanel, bpy.types.Panel):
    """See the edit on a face: a bound face mesh, and the original | edit only | edit + propagation comparison"""
    bl_idname = "VIEW3D_PT_orthoface_preview"
    bl_label = "Preview"
    bl_parent_id = "VIEW3D_PT_orthoface"
    bl_order = ORDER["Preview"]

    def draw(self, context):
        layout = self.layout
        model_obj = base.active_model_object(context)
        if model_obj is None:
            layout.label(text="Build a model first", icon='INFO')
            return
        box = layout.box()
        faces = bind_ops.bound_faces(model_obj)
        active = context.active_object
        if active is not None and active.type == 'MESH' and active is not model_obj and \
                schema.COMPARISON_KEY not in active:
            # The button opens the options dialog (alignment, mapping, driving); the menu opens it preset.
            row = box.row(align=True)
            op = row.operator("orthoface.bind_face_mesh", text=f"Bind '{active.name}'", icon='MOD_MESHDEFORM')
            op.model, op.mesh = model_obj.name, active.name
            op = row.operator_menu_enum("orthoface.bind_face_mesh", "alignment", text="", icon='DOWNARROW_HLT')
            op.model, op.mesh = model_obj.name, active.name
        row = box.row(align=True)
        op = row.operator("orthoface.bind_face_mesh", text="Bind Sample Face", icon='USER')
        op.model, op.mesh, op.default_face = model_obj.name, "", 'SAMPLE_FACE'
        op = row.operator("orthoface.bind_face_mesh", text="Demo Head")
        op.model, op.mesh, op.default_face = model_obj.name, "", 'DEMO_HEAD'
        box.operator("orthoface.add_sample_face", icon='ADD')
        for face in faces:
            box.label(text=f"{face.name}: {face.get(schema.FACE_ALIGNMENT_KEY, '')}", icon='CHECKMARK')
        box = layout.box()
        row = box.row(align=True)
        row.label(text="Original")
        for display, icon in (('FACE', 'MOD_WIREFRAME'), ('POINTS', 'PARTICLE_POINT'), ('NONE', 'HIDE_ON')):
            op = row.operator("orthoface.show_original", text="", icon=icon)
            op.model, op.display = model_obj.name, display
        box = layout.box()
        coll = comparison_ops.comparison_collection(model_obj)
        row = box.row(align=True)
        shown = coll.get(schema.COMPARISON_ROLE_KEY, "") if coll is not None else ""
        for display, icon in (('FACE', 'USER'), ('POINTS', 'PARTICLE_POINT')):
            op = row.operator("orthoface.show_comparison", text=display.title(), icon=icon, depress=shown == display)
            op.model, op.display = model_obj.name, display
        if coll is not None:
            box.operator("orthoface.hide_comparison", text="Remove Comparison", icon='TRASH').model = model_obj.name
            op = box.operator("orthoface.render_preview", icon='RENDER_STILL')
            op.model = model_obj.name


classes = (VIEW3D_PT_orthoface_preview,)
register, unregister = bpy.utils.register_classes_factory(classes)
