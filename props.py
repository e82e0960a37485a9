"""OrthoFace property groups. Registered first, unregistered last (see ``__init__.py``).

``Scene.orthoface`` (:class:`OrthoFaceSceneSettings`) holds the scene-wide settings. Take data itself is kept
as plain custom properties on the take collection and its empties (see ``operators/io.py``), so a .blend stays
readable without the add-on.
"""

import bpy
from bpy.props import PointerProperty, StringProperty


class OrthoFaceSceneSettings(bpy.types.PropertyGroup):
    take: StringProperty(
        name="Active Take",
        description="Name of the take collection the OrthoFace tools work on (set by import)",
        default="",
    )


classes = (
    OrthoFaceSceneSettings,
)

_register_classes, _unregister_classes = bpy.utils.register_classes_factory(classes)


def register():
    _register_classes()
    bpy.types.Scene.orthoface = PointerProperty(type=OrthoFaceSceneSettings)


def unregister():
    del bpy.types.Scene.orthoface
    _unregister_classes()
