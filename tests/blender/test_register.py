"""Enabling and disabling the add-on, twice in a row, leaves Blender exactly as it was."""

import importlib
import pkgutil
import sys
import types

import bpy
import pytest
from conftest import ADDON_MODULE, addon_enabled, disable_addon, enable_addon

# The mocap I/O classes (other capabilities add theirs; every class of the add-on is checked for leaks).
OUR_CLASSES = (
    "IMPORT_ANIM_OT_facial_mocap",
    "EXPORT_ANIM_OT_facial_mocap",
    "ORTHOFACE_OT_stabilize_head",
    "ORTHOFACE_FH_facial_mocap",
    "OrthoFaceSceneSettings",
)
MENUS = ("TOPBAR_MT_file_import", "TOPBAR_MT_file_export", "VIEW3D_MT_editor_menus", "GRAPH_MT_key")


# Operators that change no data (nothing to undo); every other operator must declare UNDO.
# Operators that change no data: export and the quality report write files; live propagation switches a mode
# (its edits are the animator's, each undone with the edit that caused it).
NO_UNDO = {"export_anim.facial_mocap", "orthoface.live_propagation", "orthoface.write_report",
           "export_anim.livelink_csv"}


def addon_submodules(addon) -> list:
    """Every module of the add-on (imported), found on disk: a module missing from the registration lists is
    still found, so its classes are checked."""
    found = [addon]
    for info in pkgutil.iter_modules(addon.__path__, prefix=addon.__name__ + "."):
        if info.name.rsplit(".", 1)[1] in ("bench", "tests", "core"):     # core never defines bpy classes
            continue
        module = importlib.import_module(info.name)
        found.append(module)
        if info.ispkg:
            found.extend(importlib.import_module(sub.name)
                         for sub in pkgutil.iter_modules(module.__path__, prefix=module.__name__ + "."))
    return found


def addon_classes(addon, base) -> list:
    """Every subclass of ``base`` defined in the add-on's modules."""
    classes = []
    for module in addon_submodules(addon):
        for value in vars(module).values():
            if isinstance(value, type) and issubclass(value, base) and value.__module__ == module.__name__:
                classes.append(value)
    return classes


def addon_operator_classes(addon) -> list:
    return addon_classes(addon, bpy.types.Operator)


def _menu_funcs(menu_name):
    draw = getattr(bpy.types, menu_name).draw
    return list(getattr(draw, "_draw_funcs", []))


def _handlers():
    return {name: list(getattr(bpy.app.handlers, name)) for name in dir(bpy.app.handlers)
            if isinstance(getattr(bpy.app.handlers, name), list)}


def _our_functions():
    """Every plain function defined in the add-on's modules (to ask bpy.app.timers about them)."""
    funcs = []
    for name, module in list(sys.modules.items()):
        if module is None or not name.startswith(ADDON_MODULE):
            continue
        for value in vars(module).values():
            if isinstance(value, types.FunctionType) and value.__module__ == name:
                funcs.append(value)
    return funcs


_BASES = (bpy.types.Operator, bpy.types.PropertyGroup, bpy.types.FileHandler, bpy.types.Panel,
          bpy.types.Menu, bpy.types.UIList, bpy.types.Header, bpy.types.AddonPreferences)


def _registered_classes():
    """Names of every registered class (of any kind) defined in the add-on's modules."""
    found = set()
    for base in _BASES:
        stack = list(base.__subclasses__())
        while stack:
            cls = stack.pop()
            stack.extend(cls.__subclasses__())
            if cls.__module__.startswith(ADDON_MODULE) and cls.is_registered:
                found.add(cls.__name__)
    return sorted(found)


def _state():
    return {
        "classes": _registered_classes(),
        "types": sorted(name for name in OUR_CLASSES if hasattr(bpy.types, name)),
        "scene_prop": "orthoface" in bpy.types.Scene.bl_rna.properties,
        "object_prop": "orthoface" in bpy.types.Object.bl_rna.properties,
        "menus": {menu: [f for f in _menu_funcs(menu) if f.__module__.startswith(ADDON_MODULE)] for menu in MENUS},
        "handlers": _handlers(),
        "shortcuts": _shortcuts(),
        "operators": sorted(op for op in ("import_anim.facial_mocap", "export_anim.facial_mocap",
                                          "orthoface.stabilize_head", "orthoface.build_model",
                                          "orthoface.project_take", "orthoface.bake_markers",
                                          "orthoface.auto_regions") if _op_exists(op)),
    }


def _shortcuts():
    """(keymap, operator, key) of every OrthoFace item in the add-on keyconfig."""
    keyconfig = bpy.context.window_manager.keyconfigs.addon
    return sorted((keymap.name, item.idname, item.type) for keymap in keyconfig.keymaps
                  for item in keymap.keymap_items if item.idname.startswith("orthoface."))


def _op_exists(idname):
    module, name = idname.split(".")
    try:
        getattr(getattr(bpy.ops, module), name).get_rna_type()
        return True
    except (KeyError, AttributeError):
        return False


@pytest.fixture
def disabled(addon):
    """Start with the add-on disabled; re-enable it afterwards for the other tests."""
    if addon_enabled():
        disable_addon()
    yield
    if not addon_enabled():
        enable_addon()


def test_enabled_state(addon, scene):
    state = _state()
    assert set(OUR_CLASSES) <= set(state["classes"])
    assert state["types"] == sorted(OUR_CLASSES[:4])
    assert state["scene_prop"]
    assert all(len(funcs) == 1 for funcs in state["menus"].values()), state["menus"]
    assert len(state["operators"]) == 7 and state["object_prop"]
    assert state["shortcuts"] == sorted([("3D View", "orthoface.live_propagation", "L"),
                                         ("3D View", "orthoface.propagate_edits", "E"),
                                         ("Graph Editor", "orthoface.live_propagation", "L"),
                                         ("Graph Editor", "orthoface.propagate_edits", "E")])
    assert hasattr(scene, "orthoface") and scene.orthoface.take == ""


def test_submodules_register_in_order(addon):
    assert addon.SUBMODULES[0] == "props"
    for name in addon.SUBMODULES:
        module = sys.modules[f"{ADDON_MODULE}.{name}"]
        assert callable(module.register) and callable(module.unregister)


def test_every_class_of_every_module_is_registered(addon):
    """A new module with operators or panels that is not in operators.MODULES / ui.MODULES fails here."""
    for base in _BASES:
        for cls in addon_classes(addon, base):
            assert cls.is_registered, f"{cls.__module__}.{cls.__name__} is not registered"
    operators = sys.modules[f"{ADDON_MODULE}.operators"]
    assert sorted(operators.operator_classes(), key=repr) == sorted(addon_operator_classes(addon), key=repr)


def test_every_operator_that_changes_data_can_be_undone(addon):
    """Undo cannot run headless (no window), so check the declaration: an operator without UNDO must be one
    that changes no data."""
    classes = addon_operator_classes(addon)
    assert len(classes) >= 10
    for cls in classes:
        if cls.bl_idname in NO_UNDO:
            assert 'UNDO' not in cls.bl_options, cls
        else:
            assert {'REGISTER', 'UNDO'} <= set(cls.bl_options), f"{cls.bl_idname} writes data but has no UNDO"


def test_props_import_nothing_from_operators_or_ui(addon):
    props = sys.modules[f"{ADDON_MODULE}.props"]
    imported = {value.__name__ for value in vars(props).values() if isinstance(value, types.ModuleType)}
    imported |= {getattr(value, "__module__", "") or "" for value in vars(props).values()}
    assert not any(name.startswith((f"{ADDON_MODULE}.operators", f"{ADDON_MODULE}.ui")) for name in imported)


def test_disable_enable_twice_leaves_nothing(disabled):
    baseline = _state()
    assert baseline["classes"] == [] and baseline["types"] == [] and not baseline["scene_prop"]
    assert not baseline["object_prop"]
    assert baseline["operators"] == [] and baseline["shortcuts"] == []
    assert all(not funcs for funcs in baseline["menus"].values())
    for _ in range(2):
        enable_addon()
        enabled = _state()
        assert set(OUR_CLASSES) <= set(enabled["classes"])
        assert all(len(funcs) == 1 for funcs in enabled["menus"].values()), "menu entry added twice"
        assert len(enabled["shortcuts"]) == 4, "shortcuts missing or added twice"
        for name, funcs in enabled["handlers"].items():
            extra = [f for f in funcs if f not in baseline["handlers"][name]]
            assert all(getattr(f, "__module__", "").startswith(ADDON_MODULE) for f in extra), (name, extra)
            assert len(extra) == len(set(extra)), f"{name} handler added twice"
        funcs = _our_functions()
        assert funcs, "add-on modules should be loaded"
        disable_addon()
        assert _state() == baseline
        assert not any(bpy.app.timers.is_registered(f) for f in funcs), "timer left registered"


def test_register_unregister_directly_twice(addon):
    """The module's own register()/unregister() pair is re-entrant (what Blender's reload relies on)."""
    addon.unregister()
    try:
        off = _state()
        assert off["classes"] == [] and not off["scene_prop"]
        addon.register()
        addon.unregister()
        assert _state() == off
    finally:
        addon.register()
    assert set(OUR_CLASSES) <= set(_state()["classes"])


def test_scene_property_survives_new_file_and_goes_away(disabled):
    enable_addon()
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.context.scene.orthoface.take = "X"
    disable_addon()
    assert not hasattr(bpy.context.scene, "orthoface")


def test_a_failing_module_rolls_back_the_ones_before_it(addon):
    """register_modules is all or nothing: the modules before a failing one are unregistered, in reverse."""
    registration = sys.modules[f"{ADDON_MODULE}.registration"]
    calls = []

    def module(name, fails=False):
        def register():
            if fails:
                raise RuntimeError(f"{name} failed")
            calls.append(f"+{name}")
        return types.SimpleNamespace(register=register, unregister=lambda: calls.append(f"-{name}"))

    with pytest.raises(RuntimeError, match="c failed"):
        registration.register_modules([module("a"), module("b"), module("c", fails=True), module("d")])
    assert calls == ["+a", "+b", "-b", "-a"]
