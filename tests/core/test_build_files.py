"""The build files agree with the one place each fact is set: the bundled wheels' pins (requirements-bundled.txt)
and the Blender version (the bpy in the venv), read from the files themselves (no bpy, no network)."""

import re
import tomllib
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def bundled_pins() -> dict[str, str]:
    lines = (REPO / "requirements-bundled.txt").read_text(encoding="utf-8").splitlines()
    return dict(line.split("==") for line in lines if line and not line.startswith("#"))


def test_bundled_pins_are_scipy_and_c3d():
    assert set(bundled_pins()) == {"scipy", "c3d"}


def test_every_requirements_file_takes_the_bundled_pins_and_sets_none_of_its_own():
    for path in sorted(REPO.glob("requirements*.txt")):
        if path.name == "requirements-bundled.txt":
            continue
        lines = path.read_text(encoding="utf-8").splitlines()
        assert "-r requirements-bundled.txt" in lines, path.name
        own = {line.split("==")[0] for line in lines if "==" in line}
        assert not own & set(bundled_pins()), f"{path.name} pins {sorted(own & set(bundled_pins()))} itself"


def test_the_manifest_lists_wheels_of_the_pinned_versions():
    wheels = tomllib.loads((REPO / "blender_manifest.toml").read_text(encoding="utf-8"))["wheels"]
    pins = bundled_pins()
    listed = {}
    for wheel in wheels:
        name, version = Path(wheel).name.split("-")[:2]
        listed.setdefault(name, set()).add(version)
    assert listed == {name: {version} for name, version in pins.items()}


def test_the_makefile_hard_codes_no_pin_and_no_blender_or_python_version_path():
    text = (REPO / "Makefile").read_text(encoding="utf-8")
    for name in bundled_pins():
        assert not re.search(rf"\b{name}==", text), name
    assert not re.search(r"python3\.\d+/site-packages", text)
    assert not re.search(r"bpy/\d+\.\d+/", text)
