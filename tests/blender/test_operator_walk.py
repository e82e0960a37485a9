"""Every operator's failure path is a report: every registered OrthoFace operator, called as a script calls it, in
each of a set of bad contexts (no model, a deleted shape key, a renamed take, an unsaved file, an unwritable path),
ends FINISHED or CANCELLED with a report, never with a Python traceback.

``bpy.ops`` raises RuntimeError for an ERROR report and for an exception inside the operator; only the latter
carries "Traceback". Blender also prints exceptions from draw code and handlers to stderr, so that is checked too.
Each operator runs on a fresh copy of the context (the .blend reloaded), so no operator repairs the context for the
next one; the unsaved-file context cannot be reloaded, so there the operators run one after another.
"""

import sys

import bpy
import pytest
from conftest import import_and_project

from cli.headless import addon_module


def _operators(addon):
    """(idname, bpy.ops callable) of every registered operator of the add-on, sorted."""
    found = []
    stack = list(bpy.types.Operator.__subclasses__())
    while stack:
        cls = stack.pop()
        stack.extend(cls.__subclasses__())
        if cls.__module__.startswith(addon.__name__) and getattr(cls, "bl_idname", ""):
            category, name = cls.bl_idname.split(".")
            op = getattr(getattr(bpy.ops, category), name)
            if op.get_rna_type() is not None:
                found.append((cls.bl_idname, op))
    return sorted(set(found), key=lambda item: item[0])


def _arguments(op, names: dict, path: str | None) -> dict:
    """Keyword arguments: the context's model and take names, and ``path`` for every path property."""
    properties = op.get_rna_type().properties
    kwargs = {key: value for key, value in names.items() if key in properties and value is not None}
    if path is not None:
        for key in ("filepath", "directory", "mapping_path"):
            if key in properties:
                kwargs[key] = path
    return kwargs


def _call(capfd, op, kwargs) -> str | None:
    """The traceback text if calling ``op`` raised one (or printed one), else None."""
    sys.stdout.flush()
    capfd.readouterr()
    problem = None
    try:
        op('EXEC_DEFAULT', **kwargs)
    except RuntimeError as error:
        if "Traceback" in str(error):
            problem = str(error)
    except Exception as error:  # noqa: BLE001 -- anything but RuntimeError escaping bpy.ops is a failure too
        problem = f"{type(error).__name__}: {error}"
    sys.stdout.flush()
    captured = capfd.readouterr()
    printed = captured.out + captured.err
    if problem is None and "Traceback" in printed:
        problem = printed
    live = addon_module("operators.live")
    if live.is_live(bpy.context.scene):
        live.stop_live(bpy.context.scene)
    return problem


def _projected(run_op, core, tmp_path):
    take = core.synth.demo_take(seconds=0.5, rate=30.0, seed=4)
    path = tmp_path / "walk.csv"
    core.mocap.write(take, str(path))
    return import_and_project(run_op, path)


def _no_model(run_op, core, tmp_path):
    take = core.synth.demo_take(seconds=0.5, rate=30.0, seed=4)
    path = tmp_path / "walk.csv"
    core.mocap.write(take, str(path))
    assert run_op(bpy.ops.import_anim.facial_mocap, filepath=str(path)).finished
    return {"take": "walk", "model": "walk Model"}


def _deleted_shape_key(run_op, core, tmp_path):
    coll, obj = _projected(run_op, core, tmp_path)
    model = addon_module("operators.model").get_model(obj)
    obj.shape_key_remove(obj.data.shape_keys.key_blocks[model.names[0]])
    return {"take": coll.name, "model": obj.name}


def _renamed_take(run_op, core, tmp_path):
    coll, obj = _projected(run_op, core, tmp_path)
    coll.name = "renamed take"
    return {"take": None, "model": obj.name}


def _projected_names(run_op, core, tmp_path):
    coll, obj = _projected(run_op, core, tmp_path)
    return {"take": coll.name, "model": obj.name}


# (name, set-up, path given to every path property: None keeps the defaults, e.g. '//orthoface_preview.png')
CONTEXTS = [
    ("empty file", lambda run_op, core, tmp_path: {}, None),
    ("no model", _no_model, None),
    ("deleted shape key", _deleted_shape_key, None),
    ("renamed take", _renamed_take, None),
    ("unwritable path", _projected_names, "UNWRITABLE"),
    ("unsaved file", _projected_names, None),
]

# Tracebacks known and owned elsewhere, as (operator, context): none since the faces merge (Render Preview in an
# unsaved file, Bind after a deleted shape key). Add one only with an issue that owns it.
KNOWN: set = set()


@pytest.mark.parametrize(("context_name", "setup", "path"), CONTEXTS, ids=[c[0] for c in CONTEXTS])
def test_no_operator_gives_a_traceback(scene, addon, run_op, core, tmp_path, capfd, monkeypatch, context_name, setup,
                                       path):
    monkeypatch.chdir(tmp_path)        # whatever an unsaved file's relative defaults write lands here, not in the repo
    names = setup(run_op, core, tmp_path)
    if path == "UNWRITABLE":
        blocker = tmp_path / "a file"
        blocker.write_text("not a folder")
        path = str(blocker / "out.c3d")            # a path under a regular file: no one can write there
    operators = _operators(addon)
    assert len(operators) >= 20
    saved = None
    if context_name != "unsaved file":
        saved = str(tmp_path / "context.blend")
        bpy.ops.wm.save_as_mainfile(filepath=saved, copy=True)
    failures = {}
    for idname, op in operators:
        if saved is not None:
            bpy.ops.wm.open_mainfile(filepath=saved)
        problem = _call(capfd, op, _arguments(op, names, path))
        if problem is not None:
            failures[idname] = problem
    unexpected = {idname: text for idname, text in failures.items() if (idname, context_name) not in KNOWN}
    assert not unexpected, "\n\n".join(f"{idname}:\n{text}" for idname, text in unexpected.items())
