"""The shipped zip, installed the way a user installs it, in a Blender whose Python has no scipy and no py-c3d:
the bundled wheels must carry the add-on through the whole job.

Run by ``make test-package`` (its own venv: bpy and pytest only); skipped elsewhere.
"""

import importlib
import os
import sys
import tempfile

import pytest

ZIP = os.environ.get("ORTHOFACE_PACKAGE_ZIP", "")
pytestmark = pytest.mark.skipif(not ZIP, reason="set ORTHOFACE_PACKAGE_ZIP (make test-package) to run")


@pytest.fixture(scope="module")
def installed():
    os.environ["BLENDER_USER_RESOURCES"] = tempfile.mkdtemp(prefix="orthoface_package_user_")
    for name in ("scipy", "c3d"):
        assert importlib.util.find_spec(name) is None, f"{name} must not be installed beside bpy for this test"
    import bpy
    result = bpy.ops.extensions.package_install_files(filepath=ZIP, repo="user_default", enable_on_install=True)
    assert result == {'FINISHED'}
    assert "bl_ext.user_default.orthoface" in bpy.context.preferences.addons
    return bpy, sys.modules["bl_ext.user_default.orthoface.core"]


def test_bundled_wheels_carry_the_whole_job(installed, tmp_path):
    bpy, core = installed
    bpy.ops.wm.read_homefile(use_empty=True)
    take = core.synth.demo_take(seconds=2.0, rate=60.0)
    source = tmp_path / "demo.c3d"
    core.mocap.write(take, str(source))                       # py-c3d, from the bundled wheel
    assert bpy.ops.import_anim.facial_mocap(filepath=str(source), stabilize=True,
                                            reference_markers=",".join(take.reference_labels)) == {'FINISHED'}
    assert bpy.ops.orthoface.auto_regions(take="demo") == {'FINISHED'}
    assert bpy.ops.orthoface.build_model(take="demo") == {'FINISHED'}   # scipy's Delaunay skin
    model = bpy.data.objects["demo Model"]
    assert len(model.data.polygons) > 0 and len(model.data.shape_keys.key_blocks) == 31
    assert bpy.ops.orthoface.project_take(take="demo", model=model.name) == {'FINISHED'}
    assert bpy.ops.orthoface.propagate_edits(model=model.name) == {'FINISHED'}
    assert bpy.ops.orthoface.bake_markers(model=model.name, name="baked") == {'FINISHED'}
    out = tmp_path / "baked.trc"
    assert bpy.ops.export_anim.facial_mocap(filepath=str(out), take="baked", restore_head_motion=True) == {'FINISHED'}
    back = core.mocap.read(str(out))
    assert back.labels == take.labels
    assert abs(back.positions - take.positions).max() < 1e-5
    assert "scipy" in sys.modules and "extensions" in sys.modules["scipy"].__file__
