"""`make package`'s check of the bundled wheels: each one must install on the oldest OS that Blender runs on for its
platform, and every platform needs a wheel for both Pythons (3.11 for Blender 4.2-5.0, 3.13 for 5.1+).

A wheel that needs a newer OS than that is a failure, unless no wheel of that release covers the older OS. Then
the gap is listed in NOT_COVERED, and the README must say so (the sentence is checked). Usage:
``python .ci/check_wheels.py blender_manifest.toml``; the exit status is 1 with a message per problem.
"""

import re
import sys
import tomllib
from pathlib import Path

# The oldest OS each platform's supported Blender runs on: the platform tags of the PyPI bpy wheels, which are built
# like Blender itself (pip, checked for bpy 4.2.23, 4.5.17, 5.0.1, 5.2.4: macosx_11_0 on arm64 and x86_64,
# manylinux_2_28 on Linux; 5.3.1 needs macOS 13). Windows wheels carry no OS version.
OLDEST = {("macosx", "arm64"): (11, 0), ("macosx", "x86_64"): (11, 0), ("manylinux", "x86_64"): (2, 28)}
# Gaps no wheel can close: (project, OS, arch) -> (the oldest wheel's minimum, a sentence the README must hold).
NOT_COVERED = {
    ("scipy", "macosx", "arm64"): ((12, 0), "On Apple Silicon the zip needs macOS 12 or later"),
}
PYTHONS = ("cp311", "cp313")
MANIFEST_PLATFORM = {("macosx", "arm64"): "macos-arm64", ("macosx", "x86_64"): "macos-x64",
                     ("manylinux", "x86_64"): "linux-x64", ("win", "amd64"): "windows-x64"}
_TAG = re.compile(r"^(macosx|manylinux)_(\d+)_(\d+)_(\w+)$")


def platform_minimums(platform_tag: str) -> dict:
    """{(os, arch): (major, minor)} of a wheel's platform tag ('win_amd64': {('win', 'amd64'): None})."""
    found = {}
    for tag in platform_tag.split("."):
        match = _TAG.match(tag)
        if match:
            key, version = (match[1], match[4]), (int(match[2]), int(match[3]))
            found[key] = min(found.get(key, version), version)   # any tag installs: the oldest one counts
        elif tag.startswith("win_"):
            found[("win", tag[4:])] = None
    return found


def problems(manifest_path: Path, readme: str) -> list[str]:
    manifest = tomllib.loads(manifest_path.read_text(encoding="utf-8"))
    readme = " ".join(readme.split())            # a sentence may wrap over lines
    out, pythons = [], {}
    for wheel in manifest.get("wheels", []):
        name = Path(wheel).name.removesuffix(".whl")
        project, _version, python, _abi, platform_tag = name.split("-")[:5]
        if platform_tag == "any":
            continue
        for (os_name, arch), minimum in platform_minimums(platform_tag).items():
            pythons.setdefault((project, os_name, arch), set()).add(python)
            oldest = OLDEST.get((os_name, arch))
            if minimum is None or oldest is None or minimum <= oldest:
                continue
            gap = NOT_COVERED.get((project, os_name, arch))
            if gap is None or minimum > gap[0]:
                out.append(f"{name}.whl needs {os_name} {minimum[0]}.{minimum[1]}, but Blender runs on "
                           f"{oldest[0]}.{oldest[1]}: bundle a wheel for the older OS (Makefile WHEEL_PLATFORMS)")
            elif gap[1] not in readme:
                out.append(f"{name}.whl leaves {os_name} {arch} {oldest[0]}.{oldest[1]} uncovered, and the README "
                           f"does not say so ({gap[1]!r})")
    for (project, os_name, arch), found in sorted(pythons.items()):
        missing = [python for python in PYTHONS if python not in found]
        if missing:
            out.append(f"no {project} wheel for {', '.join(missing)} on {os_name} {arch}")
    for key, platform in MANIFEST_PLATFORM.items():
        if platform in manifest.get("platforms", []) and not any(k[1:] == key for k in pythons):
            out.append(f"platform {platform} has no platform wheel")
    return out


def main(argv: list[str]) -> int:
    manifest = Path(argv[1] if len(argv) > 1 else "blender_manifest.toml")
    readme = (manifest.parent / "README.md").read_text(encoding="utf-8")
    found = problems(manifest, readme)
    for problem in found:
        print(f"check_wheels: {problem}", file=sys.stderr)
    if not found:
        print("check_wheels: every bundled wheel installs on the oldest OS Blender runs on, or the README names "
              "the gap")
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
