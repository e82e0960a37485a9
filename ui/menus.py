"""Menus and shortcuts: File > Import / Export entries, the drag-and-drop FileHandler for mocap files, an OrthoFace
menu in the 3D Viewport's header and in the Graph Editor's Key menu (each step's operators, so F3 finds them all),
and the shortcuts in the add-on keyconfig (:data:`SHORTCUTS`), removed on unregister."""

import contextlib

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


#: The OrthoFace menu, step by step: (heading, [(operator, text or None)]).
STEPS = (
    ("Take", [("import_anim.facial_mocap", "Import Facial Mocap..."), ("orthoface.import_demo_take", None),
              ("orthoface.stabilize_head", "Remove Head Motion..."), ("orthoface.fill_gaps", "Fill Gaps..."),
              ("orthoface.restore_gaps", None)]),
    ("Regions", [("orthoface.auto_regions", None)]),
    ("Model", [("orthoface.build_model", None), ("orthoface.project_take", None),
               ("orthoface.set_neutral_frame", None), ("orthoface.restore_weights_backup", None)]),
    ("Curves", [("orthoface.fit_curves", None), ("orthoface.fix_curves", "Recalculate Handles"),
                ("orthoface.bake_curves", "Bake to Per-Frame Keys")]),
    ("Weights", [("orthoface.live_propagation", None), ("orthoface.propagate_edits", None)]),
    ("Preview", [("orthoface.add_sample_face", None), ("orthoface.bind_face_mesh", None),
                 ("orthoface.show_comparison", None),
                 ("orthoface.hide_comparison", "Remove Comparison"), ("orthoface.render_preview", None)]),
    ("Output", [("orthoface.bake_markers", None), ("export_anim.facial_mocap", "Export Facial Mocap..."),
                ("orthoface.write_report", None), ("orthoface.retarget", "Retarget onto a Character..."),
                ("export_anim.livelink_csv", "Export Live Link Face CSV...")]),
)
#: The Graph Editor's OrthoFace menu: the weight-curve tools.
GRAPH_STEPS = (
    ("Curves", [("orthoface.fit_curves", None), ("orthoface.fix_curves", "Recalculate Handles"),
                ("orthoface.bake_curves", "Bake to Per-Frame Keys")]),
    ("Weights", [("orthoface.live_propagation", None), ("orthoface.propagate_edits", None)]),
)
#: Menu entries that open a sub-menu of an operator's choices: (after step, operator, property, text).
ENUM_ENTRIES = {
    "Regions": [("orthoface.assign_region", "region", "Assign Region")],
    "Weights": [("orthoface.mirror_edit", "region", "Mirror Edit"), ("orthoface.solo_region", "region",
                                                                     "Solo Region")],
    "Preview": [("orthoface.show_original", "display", "Show Original")],
}
#: Shortcuts in the add-on keyconfig: (keymap name, space, operator, key, modifiers).
SHORTCUTS = (
    ("3D View", 'VIEW_3D', "orthoface.live_propagation", 'L', {"ctrl": True, "shift": True}),
    ("3D View", 'VIEW_3D', "orthoface.propagate_edits", 'E', {"ctrl": True, "shift": True}),
    ("Graph Editor", 'GRAPH_EDITOR', "orthoface.live_propagation", 'L', {"ctrl": True, "shift": True}),
    ("Graph Editor", 'GRAPH_EDITOR', "orthoface.propagate_edits", 'E', {"ctrl": True, "shift": True}),
)


def _draw_steps(layout, steps) -> None:
    for i, (heading, entries) in enumerate(steps):
        if i:
            layout.separator()
        layout.label(text=heading)
        for idname, text in entries:
            if text is None:
                layout.operator(idname)
            else:
                layout.operator(idname, text=text)
        for idname, prop, text in ENUM_ENTRIES.get(heading, ()):
            layout.operator_menu_enum(idname, prop, text=text)


class VIEW3D_MT_orthoface(bpy.types.Menu):
    """Every OrthoFace step: take, regions, model, curves, weights, preview, output"""
    bl_idname = "VIEW3D_MT_orthoface"
    bl_label = "OrthoFace"

    def draw(self, context):
        self.layout.operator_context = 'INVOKE_DEFAULT'
        _draw_steps(self.layout, STEPS)


class GRAPH_MT_orthoface(bpy.types.Menu):
    """OrthoFace's weight-curve tools: control curves and propagation"""
    bl_idname = "GRAPH_MT_orthoface"
    bl_label = "OrthoFace"

    def draw(self, context):
        self.layout.operator_context = 'INVOKE_DEFAULT'
        _draw_steps(self.layout, GRAPH_STEPS)
        self.layout.operator_menu_enum("orthoface.solo_region", "region", text="Solo Region")


def menu_func_view3d(self, context):
    self.layout.menu(VIEW3D_MT_orthoface.bl_idname)


def menu_func_graph(self, context):
    self.layout.separator()
    self.layout.menu(GRAPH_MT_orthoface.bl_idname)


classes = (
    ORTHOFACE_FH_facial_mocap,
    VIEW3D_MT_orthoface,
    GRAPH_MT_orthoface,
)

_register_classes, _unregister_classes = bpy.utils.register_classes_factory(classes)
_keymap_items: list = []        # (keymap, item) added to the add-on keyconfig, removed on unregister


def register_shortcuts() -> None:
    keyconfig = bpy.context.window_manager.keyconfigs.addon
    if keyconfig is None:           # Blender started without a window manager keyconfig (nothing to add to)
        return
    for name, space, idname, key, modifiers in SHORTCUTS:
        keymap = keyconfig.keymaps.new(name=name, space_type=space)
        _keymap_items.append((keymap, keymap.keymap_items.new(idname, key, 'PRESS', **modifiers)))


def unregister_shortcuts() -> None:
    for keymap, item in _keymap_items:
        with contextlib.suppress(ReferenceError, RuntimeError):    # the keyconfig went first (Blender quitting)
            keymap.keymap_items.remove(item)
    _keymap_items.clear()


def register():
    _register_classes()
    bpy.types.TOPBAR_MT_file_import.append(menu_func_import)
    bpy.types.TOPBAR_MT_file_export.append(menu_func_export)
    bpy.types.VIEW3D_MT_editor_menus.append(menu_func_view3d)
    bpy.types.GRAPH_MT_key.append(menu_func_graph)
    register_shortcuts()


def unregister():
    unregister_shortcuts()
    bpy.types.GRAPH_MT_key.remove(menu_func_graph)
    bpy.types.VIEW3D_MT_editor_menus.remove(menu_func_view3d)
    bpy.types.TOPBAR_MT_file_export.remove(menu_func_export)
    bpy.types.TOPBAR_MT_file_import.remove(menu_func_import)
    _unregister_classes()
