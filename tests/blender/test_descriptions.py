"""Tooltips and menus: every operator and property says what it does in one line, and the OrthoFace menus list
every step's operators (Blender's F3 search finds what is in a menu)."""

import bpy
import pytest
from test_panels import OperatorProps, RecordingError, RecordingLayout
from test_register import _BASES, addon_classes, addon_operator_classes

from cli.headless import addon_module


def _registered(addon):
    return [cls for base in _BASES for cls in addon_classes(addon, base) if cls.is_registered]


def _rna(cls):
    if issubclass(cls, bpy.types.Operator):
        category, name = cls.bl_idname.split(".")
        return getattr(getattr(bpy.ops, category), name).get_rna_type()
    return cls.bl_rna


def test_every_operator_and_property_has_a_one_line_description(addon):
    problems = []
    for cls in _registered(addon):
        rna = _rna(cls)
        description = rna.description or ""
        if "\n" in description:
            problems.append(f"{cls.__name__}: description has a line break: {description!r}")
        if issubclass(cls, (bpy.types.Operator, bpy.types.PropertyGroup)):
            if issubclass(cls, bpy.types.Operator) and not description.strip():
                problems.append(f"{cls.__name__}: no description")
            for prop in rna.properties:
                if prop.identifier == "rna_type" or prop.is_hidden:
                    continue
                if not (prop.description or "").strip():
                    problems.append(f"{cls.__name__}.{prop.identifier}: no description")
                elif "\n" in prop.description:
                    problems.append(f"{cls.__name__}.{prop.identifier}: description has a line break")
    assert not problems, "\n".join(problems)


def test_the_recorder_would_catch_a_multiline_tooltip(addon):
    """The check above is not vacuous: Blender keeps a docstring's line breaks in the description."""
    class ORTHOFACE_OT_probe_tooltip(bpy.types.Operator):
        """First line
        second line"""
        bl_idname = "orthoface.probe_tooltip"
        bl_label = "Probe"

        def execute(self, context):
            return {'FINISHED'}

    bpy.utils.register_class(ORTHOFACE_OT_probe_tooltip)
    try:
        assert "\n" in bpy.ops.orthoface.probe_tooltip.get_rna_type().description
    finally:
        bpy.utils.unregister_class(ORTHOFACE_OT_probe_tooltip)


def _menu_log(menu_name):
    layout = RecordingLayout()

    class _Menu:
        pass

    menu = _Menu()
    menu.layout = layout
    getattr(bpy.types, menu_name).draw(menu, bpy.context)
    return layout.log


def test_the_orthoface_menus_list_every_step(scene, addon):
    listed = {entry[1] for entry in _menu_log("VIEW3D_MT_orthoface") if entry[0] in ("operator",
                                                                                        "operator_menu_enum")}
    operators = {cls.bl_idname for cls in addon_operator_classes(addon)}
    internal = {"orthoface.select_region", "orthoface.resolve_refused_edit", "orthoface.flip_sign",
                "orthoface.set_active_take"}           # buttons on one region / slider / refusal / the picker
    assert operators - internal <= listed, sorted(operators - internal - listed)
    graph = {entry[1] for entry in _menu_log("GRAPH_MT_orthoface") if entry[0] in ("operator",
                                                                                    "operator_menu_enum")}
    assert {"orthoface.fit_curves", "orthoface.propagate_edits", "orthoface.live_propagation",
            "orthoface.solo_region"} <= graph
    headings = [entry[1] for entry in _menu_log("VIEW3D_MT_orthoface") if entry[0] == "label"]
    assert headings == ["Take", "Regions", "Model", "Curves", "Weights", "Preview", "Output"]


def test_menu_entries_are_real_operators(scene):
    with pytest.raises(RecordingError):
        OperatorProps("orthoface.no_such_operator")
    menus = addon_module("ui.menus")
    for steps in (menus.STEPS, menus.GRAPH_STEPS):
        for _, entries in steps:
            for idname, _ in entries:
                OperatorProps(idname)
