"""`.ci/check_wheels.py` (run by `make package`): each bundled wheel's minimum OS against the oldest OS Blender runs
on, both Pythons per platform, and the README naming the one accepted gap."""

import importlib.util

import pytest

from testdata import REPO_ROOT

spec = importlib.util.spec_from_file_location("check_wheels", REPO_ROOT / ".ci" / "check_wheels.py")
check_wheels = importlib.util.module_from_spec(spec)
spec.loader.exec_module(check_wheels)

GAP = check_wheels.NOT_COVERED[("scipy", "macosx", "arm64")][1]


def _manifest(tmp_path, mac_arm="macosx_12_0_arm64", pythons=("cp311", "cp313")):
    wheels = ["./wheels/c3d-0.6.0-py3-none-any.whl"]
    for py in pythons:
        for platform in ("manylinux_2_27_x86_64.manylinux_2_28_x86_64", mac_arm, "macosx_10_14_x86_64",
                         "win_amd64"):
            wheels.append(f"./wheels/scipy-1.17.1-{py}-{py}-{platform}.whl")
    path = tmp_path / "blender_manifest.toml"
    path.write_text('platforms = ["linux-x64", "macos-arm64", "macos-x64", "windows-x64"]\nwheels = [\n'
                    + "".join(f'  "{w}",\n' for w in wheels) + "]\n", encoding="utf-8")
    return path


def test_the_shipped_manifest_and_readme_pass():
    assert check_wheels.problems(REPO_ROOT / "blender_manifest.toml",
                                 (REPO_ROOT / "README.md").read_text(encoding="utf-8")) == []


def test_the_macos_14_wheels_the_issue_found_are_refused(tmp_path):
    found = check_wheels.problems(_manifest(tmp_path, "macosx_14_0_arm64"), GAP)
    assert len(found) == 2 and all("needs macosx 14.0, but Blender runs on 11.0" in p for p in found)


def test_the_accepted_gap_must_be_in_the_readme(tmp_path):
    assert check_wheels.problems(_manifest(tmp_path), f"... {GAP} ...") == []
    found = check_wheels.problems(_manifest(tmp_path), "nothing about macOS")
    assert len(found) == 2 and all("the README does not say so" in p for p in found)


def test_a_missing_python_is_named(tmp_path):
    found = check_wheels.problems(_manifest(tmp_path, pythons=("cp311",)), GAP)
    assert "no scipy wheel for cp313 on macosx arm64" in found


@pytest.mark.parametrize(("tag", "expected"), [
    ("manylinux_2_27_x86_64.manylinux_2_28_x86_64", {("manylinux", "x86_64"): (2, 27)}),
    ("macosx_12_0_arm64", {("macosx", "arm64"): (12, 0)}),
    ("win_amd64", {("win", "amd64"): None}),
])
def test_platform_minimums(tag, expected):
    assert check_wheels.platform_minimums(tag) == expected
