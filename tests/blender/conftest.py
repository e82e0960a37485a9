"""Headless-bpy fixtures: enable OrthoFace as Blender enables an extension, once per session.

``BLENDER_USER_RESOURCES`` points at a temporary folder *before* bpy is imported, so the tests never read or
write the developer's own Blender preferences or extension repositories. The add-on is reached through a
temporary extensions repository ``orthoface_dev`` whose folder holds a symlink ``orthoface`` -> the repo root,
and enabled with ``addon_utils.enable('bl_ext.orthoface_dev.orthoface')``.

Fixtures: ``addon`` (the enabled add-on module; ``addon.core`` is its copy of core), ``scene`` (a fresh empty
file per test, add-on still enabled), ``run_op`` (call an operator and collect its reports).
"""

import os
import sys
import tempfile
from pathlib import Path

_RESOURCES = tempfile.mkdtemp(prefix="orthoface_blender_user_")
os.environ["BLENDER_USER_RESOURCES"] = _RESOURCES

import bpy  # noqa: E402  (must come after BLENDER_USER_RESOURCES)
import addon_utils  # noqa: E402
import pytest  # noqa: E402

REPO_ROOT = Path(__file__).resolve().parents[2]


def _load_root_conftest():
    """tests/conftest.py, whose module name ``conftest`` this file shadows for the tests in this folder."""
    import importlib.util
    spec = importlib.util.spec_from_file_location("orthoface_tests_conftest", REPO_ROOT / "tests" / "conftest.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


#: ``animface_path(name)``: a shared AnimFace take, or skip (the one of tests/conftest.py).
animface_path = _load_root_conftest().animface_path
REPO_NAME = "orthoface_dev"
ADDON_MODULE = f"bl_ext.{REPO_NAME}.orthoface"

_repo_dir = Path(tempfile.mkdtemp(prefix="orthoface_ext_repo_"))
(_repo_dir / "orthoface").symlink_to(REPO_ROOT, target_is_directory=True)


def _raise(error):
    raise error


def ensure_repo():
    repos = bpy.context.preferences.extensions.repos
    if not any(repo.module == REPO_NAME for repo in repos):
        repos.new(name=REPO_NAME, module=REPO_NAME, custom_directory=str(_repo_dir), source='USER')


def enable_addon():
    """Enable the add-on (raising on any error) and return its module."""
    ensure_repo()
    module = addon_utils.enable(ADDON_MODULE, default_set=True, handle_error=_raise)
    if module is None:
        raise RuntimeError(f"addon_utils.enable({ADDON_MODULE!r}) returned None")
    return module


def disable_addon():
    addon_utils.disable(ADDON_MODULE, default_set=True, handle_error=_raise)


def addon_enabled() -> bool:
    return ADDON_MODULE in bpy.context.preferences.addons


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
def io_ops(addon):
    """The add-on's ``operators.io`` module (conventions, helpers)."""
    return sys.modules[addon.__name__ + ".operators.io"]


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
