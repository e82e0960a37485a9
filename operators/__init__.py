"""OrthoFace operators, one module per capability; shared pieces in their own modules.

* ``base``: ``OrthoFaceError`` / ``ModelError``, the :class:`~operators.base.OrthoFaceOperator` mixin,
  ``TakeProperty`` / ``ModelProperty``, the polls and the take/model lookups.
* ``take_data``: a take's markers, head and keys in bulk; creating a take from a plan.
* ``blend_data``: the one bpy <-> numpy adapter (F-curves, actions and slots, ID-property arrays).
* capabilities (:data:`MODULES`): each has a ``classes`` tuple and ``register()`` / ``unregister()`` (usually
  ``bpy.utils.register_classes_factory(classes)``, plus any handlers it owns).

A new capability is one module here and one line in :data:`MODULES`.
"""

from ..registration import import_modules, register_modules, unregister_modules

#: Capability modules, registered in this order and unregistered in reverse.
MODULES = (
    "mocap_files",
    "regions",
    "model",
    "bake",
    "control_curves",
    "propagation",
    "live",
    "backups",
    "gapfill",
    "bind",
    "sample_face",
    "comparison",
    "render",
    "report",
    "retarget",
    "livelink",
    "animator_tools",
    "view_tools",
)


def modules() -> list:
    return import_modules(MODULES, __package__)


def operator_classes() -> list:
    """Every operator class of every capability module (what the register and poll tests iterate)."""
    return [cls for module in modules() for cls in module.classes]


def register():
    register_modules(modules())


def unregister():
    unregister_modules(modules())
