"""OrthoFace user interface, draw only (no data changes, no math).

:data:`MODULES` lists the UI modules (``menus``: File menu entries and the drag-and-drop FileHandler;
``panels``: the 3D Viewport sidebar tab). Each has ``register()`` / ``unregister()``; a new panel module is one
module and one line here.
"""

from ..registration import import_modules, register_modules, unregister_modules

#: UI modules, registered in this order and unregistered in reverse.
MODULES = (
    "menus",
    "panels",
    "curves",
    "gapfill",
    "preview",
    "retarget",
)


def modules() -> list:
    return import_modules(MODULES, __package__)


def register():
    register_modules(modules())


def unregister():
    unregister_modules(modules())
