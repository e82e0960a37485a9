"""File > Import / Export menu entries and the drag-and-drop FileHandler for mocap files."""

import bpy

from ..operators.mocap_files import (
    EXTENSIONS,
    EXPORT_ANIM_OT_facial_mocap,
    IMPORT_ANIM_OT_facial_mocap,
)

MENU_LABEL = "Facial Mocap (.c3d/.trc/.csv)"
LIVELINK_LABEL = "Live Link Face (.csv)"


def menu_func_import(self, context):
    self.layout.operator(IMPORT_ANIM_OT_facial_mocap.bl_idname, text=MENU_LABEL)
    self.layout.operator(IMPORT_ANIM_OT_facial_mocap.bl_idname, text=LIVELINK_LABEL).filter_glob = "*.csv"


def menu_func_export(self, context):
    self.layout.operator(EXPORT_ANIM_OT_facial_mocap.bl_idname, text=MENU_LABEL)
    self.layout.operator("export_anim.livelink_csv", text=LIVELINK_LABEL)


class ORTHOFACE_FH_facial_mocap(bpy.types.FileHandler):
    """Drop a .c3d/.trc/.csv file on the 3D Viewport to import it as a take."""
    bl_idname = "ORTHOFACE_FH_facial_mocap"
    bl_label = "Facial Mocap"
    bl_import_operator = IMPORT_ANIM_OT_facial_mocap.bl_idname
    bl_file_extensions = ";".join(EXTENSIONS)

    @classmethod
    def poll_drop(cls, context):
        area = context.area
        return area is not None and area.type == 'VIEW_3D'


classes = (
    ORTHOFACE_FH_facial_mocap,
)

_register_classes, _unregister_classes = bpy.utils.register_classes_factory(classes)


def register():
    _register_classes()
    bpy.types.TOPBAR_MT_file_import.append(menu_func_import)
    bpy.types.TOPBAR_MT_file_export.append(menu_func_export)


def unregister():
    bpy.types.TOPBAR_MT_file_export.remove(menu_func_export)
    bpy.types.TOPBAR_MT_file_import.remove(menu_func_import)
    _unregister_classes()
