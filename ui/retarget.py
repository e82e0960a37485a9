"""The sidebar's Character box: retarget the take onto a character's ARKit shape keys, Live Link Face in and out.
Draw only. (The File menu's Live Link entries are in ``ui/menus.py``.)"""

import bpy

from ..operators import base
from ..operators.livelink import EXPORT_ANIM_OT_livelink_csv
from ..operators.mocap_files import IMPORT_ANIM_OT_facial_mocap
from ..operators.retarget import ORTHOFACE_OT_retarget
from ..operators.sample_face import ORTHOFACE_OT_add_sample_face
from .panels import _OrthoFacePanel


class VIEW3D_PT_orthoface_character(_OrthoFacePanel, bpy.types.Panel):
    """Put the edited take on a character: its own ARKit shape keys, solved from the markers"""
    bl_idname = "VIEW3D_PT_orthoface_character"
    bl_label = "Character"
    bl_parent_id = "VIEW3D_PT_orthoface"
    bl_options = {'DEFAULT_CLOSED'}

    def draw(self, context):
        layout = self.layout
        settings = context.scene.orthoface
        box = layout.box()
        box.prop_search(settings, "character", bpy.data, "objects", icon='OUTLINER_OB_MESH')
        box.prop(settings, "character_mapping")
        row = box.row()
        row.prop(settings, "character_eyes")
        row.prop(settings, "character_rest", text="")
        model_obj = base.active_model_object(context)
        row = box.row()
        row.enabled = model_obj is not None and bool(settings.character)
        op = row.operator(ORTHOFACE_OT_retarget.bl_idname, icon='ARMATURE_DATA')
        op.model = model_obj.name if model_obj is not None else ""
        op.character, op.mapping_path, op.include_eyes = (settings.character, settings.character_mapping,
                                                          settings.character_eyes)
        op.rest = settings.character_rest
        if model_obj is None:
            box.label(text="Build a model and project a take first", icon='INFO')
        if settings.retarget_residual:
            box.label(text=settings.retarget_residual, icon='DRIVER_DISTANCE')
        box.operator(ORTHOFACE_OT_add_sample_face.bl_idname, icon='USER')
        row = box.row(align=True)
        row.operator(IMPORT_ANIM_OT_facial_mocap.bl_idname, text="Import Live Link", icon='IMPORT').character = \
            settings.character
        row.operator(EXPORT_ANIM_OT_livelink_csv.bl_idname, text="Export Live Link", icon='EXPORT').character = \
            settings.character


classes = (VIEW3D_PT_orthoface_character,)
register, unregister = bpy.utils.register_classes_factory(classes)
