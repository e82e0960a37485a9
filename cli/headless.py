"""Headless Blender (the PyPI ``bpy``) with OrthoFace enabled the way Blender enables an extension: used by
``python -m cli`` and by the tests, benchmarks and the demo.

Importing this module points ``BLENDER_USER_RESOURCES`` at a private temporary folder *before* bpy loads (unless
the caller set it already), so nothing reads or writes the developer's own Blender preferences. The add-on is
reached through a temporary extensions repository ``orthoface_dev`` whose folder holds a symlink
``orthoface`` → the repo root, and enabled as ``bl_ext.orthoface_dev.orthoface``.
"""

from __future__ import annotations

import atexit
import os
import shutil
import sys
import tempfile
from pathlib import Path

if "bpy" not in sys.modules and "BLENDER_USER_RESOURCES" not in os.environ:
    _user_dir = tempfile.mkdtemp(prefix="orthoface_blender_user_")
    os.environ["BLENDER_USER_RESOURCES"] = _user_dir
    atexit.register(shutil.rmtree, _user_dir, ignore_errors=True)     # a farm runs this thousands of times

import bpy  # noqa: E402  (after BLENDER_USER_RESOURCES)

# isort: split
import addon_utils  # noqa: E402  (importable once bpy has set up Blender's script paths)

REPO_ROOT = Path(__file__).resolve().parents[1]
REPO_NAME = "orthoface_dev"
ADDON_MODULE = f"bl_ext.{REPO_NAME}.orthoface"
_repo_dir: Path | None = None


def _raise(error):
    raise error


def ensure_repo() -> None:
    global _repo_dir
    repos = bpy.context.preferences.extensions.repos
    if any(repo.module == REPO_NAME for repo in repos):
        return
    if _repo_dir is None:
        _repo_dir = Path(tempfile.mkdtemp(prefix="orthoface_ext_repo_"))
        atexit.register(shutil.rmtree, _repo_dir, ignore_errors=True)   # removes the symlink, not the repo
        (_repo_dir / "orthoface").symlink_to(REPO_ROOT, target_is_directory=True)
    repos.new(name=REPO_NAME, module=REPO_NAME, custom_directory=str(_repo_dir), source='USER')


def enable_addon():
    """Enable the add-on (raising on any error) and return its module."""
    ensure_repo()
    module = addon_utils.enable(ADDON_MODULE, default_set=True, handle_error=_raise)
    if module is None:
        raise RuntimeError(f"addon_utils.enable({ADDON_MODULE!r}) returned None")
    return module


def disable_addon() -> None:
    addon_utils.disable(ADDON_MODULE, default_set=True, handle_error=_raise)


def addon_enabled() -> bool:
    return ADDON_MODULE in bpy.context.preferences.addons


def addon_module(name: str):
    """A submodule of the enabled add-on, e.g. ``addon_module("core")`` or ``addon_module("operators.mocap_files")``."""
    return sys.modules[f"{ADDON_MODULE}.{name}"]
