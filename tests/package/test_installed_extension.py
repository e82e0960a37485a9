"""The shipped zip, installed the way a user installs it, in a Blender whose Python has no scipy and no py-c3d:
the bundled wheels must carry the add-on through the whole job.

Run by ``make test-package`` (its own venv: bpy and pytest only); skipped elsewhere.
"""

import importlib
import os
import re
import sys
import tempfile
import tomllib
import zipfile
from pathlib import Path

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
    # The wheel Blender picked is the one built for this Python (cp311 on 4.2-5.0, cp313 on 5.1+).
    qhull = sys.modules["scipy.spatial._qhull"].__file__
    assert f"cpython-{sys.version_info.major}{sys.version_info.minor}" in Path(qhull).name, qhull


# Blender's platform names in the zip names -> the platform tag of the wheels that zip must carry.
PLATFORM_WHEEL_TAGS = {"linux_x64": "manylinux", "macos_arm64": "macosx_12_0_arm64",
                       "macos_x64": "macosx_10_14_x86_64", "windows_x64": "win_amd64"}


def _platform(zip_path: Path) -> str:
    return re.search(r"-([a-z]+_[a-z0-9]+)\.zip$", zip_path.name).group(1)


def test_every_platform_zip_carries_scipy_for_python_311_and_313():
    """One zip per platform serves Blender 4.2-5.3: each holds py-c3d and its platform's cp311 and cp313 scipy,
    and lists exactly those wheels (the zips we cannot install here are checked by their contents)."""
    zips = sorted(Path(ZIP).parent.glob(Path(ZIP).name.replace("linux_x64", "*")))
    assert {_platform(path) for path in zips} == set(PLATFORM_WHEEL_TAGS)
    for path in zips:
        with zipfile.ZipFile(path) as archive:
            names = archive.namelist()
            manifest = tomllib.loads(archive.read("blender_manifest.toml").decode())
        listed = manifest["build"]["generated"]["wheels"]            # what Blender's build kept for this zip
        wheels = sorted(name for name in names if name.endswith(".whl"))
        assert sorted(wheel.removeprefix("./") for wheel in listed) == wheels, path.name
        scipy = [wheel for wheel in wheels if wheel.startswith("wheels/scipy-")]
        assert all(PLATFORM_WHEEL_TAGS[_platform(path)] in wheel for wheel in scipy), (path.name, scipy)
        assert sorted(re.search(r"-(cp3\d+)-", wheel).group(1) for wheel in scipy) == ["cp311", "cp313"], path.name
        assert any(wheel.startswith("wheels/c3d-") for wheel in wheels), path.name
        assert not [n for n in names if n.startswith((".venv", ".ruff_cache", "tests/", "bench/"))], path.name
