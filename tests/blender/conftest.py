"""Headless-bpy fixtures: enable OrthoFace as Blender enables an extension, once per session.

``BLENDER_USER_RESOURCES`` points at a temporary folder *before* bpy is imported, so the tests never read or
write the developer's own Blender preferences or extension repositories. The add-on is reached through a
temporary extensions repository ``orthoface_dev`` whose folder holds a symlink ``orthoface`` -> the repo root,
and enabled with ``addon_utils.enable('bl_ext.orthoface_dev.orthoface')``.

Fixtures: ``addon`` (the enabled add-on module; ``addon.core`` is its copy of core), ``scene`` (a fresh empty
file per test, add-on still enabled), ``run_op`` (call an operator and collect its reports), and the add-on's
modules ``core``, ``schema``, ``take_data``, ``mocap_files``, ``blend_data``.
"""

import sys

import pytest

from cli.headless import ADDON_MODULE, REPO_ROOT, addon_enabled, bpy, disable_addon, enable_addon  # noqa: F401
from testdata import animface_path  # noqa: F401  (re-exported for this folder's tests)


@pytest.fixture(scope="session")
def addon():
    module = enable_addon()
    yield module
    if addon_enabled():
        disable_addon()


@pytest.fixture
def scene(addon):
    """A fresh empty file (add-ons stay enabled), the add-on enabled; yields the scene."""
    if not addon_enabled():
        enable_addon()
    bpy.ops.wm.read_homefile(use_empty=True)
    yield bpy.context.scene


@pytest.fixture
def core(addon):
    """The add-on's own copy of ``core`` (``bl_ext.orthoface_dev.orthoface.core``)."""
    return sys.modules[addon.__name__ + ".core"]


@pytest.fixture
def take_data(addon):
    """The add-on's ``operators.take_data`` module (a take's markers and keys in bulk)."""
    return sys.modules[addon.__name__ + ".operators.take_data"]


@pytest.fixture
def schema(addon):
    """The add-on's ``schema`` module (the custom-property keys of takes, markers and models)."""
    return sys.modules[addon.__name__ + ".schema"]


@pytest.fixture
def mocap_files(addon):
    return sys.modules[addon.__name__ + ".operators.mocap_files"]


@pytest.fixture
def blend_data(addon):
    return sys.modules[addon.__name__ + ".operators.blend_data"]


def scene_state() -> dict:
    """What a failed operator must leave unchanged."""
    scene = bpy.context.scene
    return {
        "objects": sorted(o.name for o in bpy.data.objects),
        "collections": sorted(c.name for c in bpy.data.collections),
        "actions": sorted(a.name for a in bpy.data.actions),
        "fps": (scene.render.fps, scene.render.fps_base),
        "range": (scene.frame_start, scene.frame_end),
        "scene_children": sorted(c.name for c in scene.collection.children),
    }


class OpResult:
    """What an operator call returned and reported: ``result`` ({'FINISHED'} / {'CANCELLED'}) and ``reports``,
    a list of (type, message) with type in INFO / WARNING / ERROR."""

    def __init__(self, result, reports):
        self.result = result
        self.reports = reports

    def messages(self, kind):
        return [message for report_type, message in self.reports if report_type == kind]

    @property
    def finished(self):
        return self.result == {'FINISHED'}

    def __repr__(self):
        return f"OpResult({self.result}, {self.reports})"


_PREFIXES = {"Info: ": "INFO", "Warning: ": "WARNING", "Error: ": "ERROR"}


@pytest.fixture
def run_op(capfd):
    """``run_op(bpy.ops.x.y, ['INVOKE_DEFAULT',] **props) -> OpResult``. Headless Blender prints an operator's reports
    ("Info: ...", "Warning: ...") and raises RuntimeError("Error: ...") when it reports an ERROR; this
    collects both, so tests can assert on the report types without mocking anything."""

    def run(op, *args, **props):
        sys.stdout.flush()
        capfd.readouterr()
        error = None
        try:
            result = op(*args, **props)
        except RuntimeError as exc:
            result, error = {'CANCELLED'}, str(exc)
        sys.stdout.flush()
        captured = capfd.readouterr()
        reports = []
        for line in (captured.out + captured.err).splitlines():
            for prefix, kind in _PREFIXES.items():
                if line.startswith(prefix):
                    reports.append((kind, line[len(prefix):]))
        if error is not None:
            message = error.split("Error: ", 1)[-1].strip()
            if ("ERROR", message) not in reports:
                reports.append(("ERROR", message))
        return OpResult(result, reports)

    return run


def import_and_project(run_op, path):
    """The animator's first steps on a take file, each asserted: import, auto regions, build, project.
    Returns (take collection, model object)."""
    out = run_op(bpy.ops.import_anim.facial_mocap, filepath=str(path))
    assert out.finished, out
    coll = bpy.data.collections[path.stem]
    assert run_op(bpy.ops.orthoface.auto_regions, take=coll.name).finished
    assert run_op(bpy.ops.orthoface.build_model, take=coll.name).finished
    obj = bpy.data.objects[f"{coll.name} Model"]
    assert run_op(bpy.ops.orthoface.project_take, take=coll.name, model=obj.name).finished
    return coll, obj


def _operators_module(module):
    @pytest.fixture
    def fixture(addon):
        return sys.modules[addon.__name__ + ".operators." + module]
    return fixture


# The face-preview operator modules (tests/blender/test_bind_ops.py, test_comparison_ops.py, test_render_ops.py, ...).
bind_ops = _operators_module("bind")
comparison_ops = _operators_module("comparison")
render_ops = _operators_module("render")
sample_face_ops = _operators_module("sample_face")
model_ops = _operators_module("model")


@pytest.fixture
def projected(scene, run_op, core, tmp_path):
    """(take, model object): the demo take (2 s at 60 Hz) imported, its regions assigned, built and projected."""
    from test_model_ops import build_and_project, import_demo

    take, coll = import_demo(run_op, core, tmp_path, seconds=2.0, rate=60.0)
    assert run_op(bpy.ops.orthoface.auto_regions, take=coll.name).finished
    return take, build_and_project(run_op, coll)


@pytest.fixture
def projected_demo(scene, run_op, core, take_data, tmp_path, schema):
    """A 2 s demo take imported, its model built and projected; Edit Falloff 0."""
    take = core.synth.demo_take(seconds=2.0, rate=60.0, seed=2)
    path = tmp_path / "demo.csv"
    core.mocap.write(take, str(path))
    obj = import_and_project(run_op, path)[1]
    obj.orthoface.edit_falloff = 0          # these tests count the frames an edit changes: no falloff unless set
    return obj
