"""OrthoFace property groups. Registered first, unregistered last (see ``__init__.py``).

* ``Scene.orthoface`` (:class:`OrthoFaceSceneSettings`): the active take and model, live mode, and the
  build's options (:class:`BuildOptions`, declared once for the operator, these settings and the panel).
* ``Object.orthoface`` (:class:`OrthoFaceModelSettings`) on a model object: one lock per region (locked regions
  are never changed by propagation), the propagation method, its strength and the edit falloff.

Take data itself is kept as plain custom properties on the take collection and its empties, and a marker's
region is a plain string custom property (see :mod:`schema`), so a .blend stays readable without the add-on.
This module imports nothing from ``operators`` or ``ui``.
"""

import bpy
from bpy.props import (
    BoolProperty,
    EnumProperty,
    FloatProperty,
    IntProperty,
    PointerProperty,
    StringProperty,
)

from . import schema
from .core.propagate import DEFAULT_METHOD as _DEFAULT_METHOD
from .core.propagate import METHODS as _METHODS
from .core.regions import REGION_NAMES as _REGION_NAMES

#: What each propagation method is called in the UI, and its one-line tooltip. The measurements behind these
#: (held-out error on the AnimFace takes, how much of the edit each keeps, how far it may move other regions)
#: are in docs/method.md.
METHOD_LABELS = {
    "conditional": ("Learned (default)",
                    "Moves the other regions as they moved together with yours in the captured take; your edit is "
                    "kept exactly. The most accurate of the three"),
    "pinned": ("Exact edit",
               "The paper's hierarchy, with your edit kept exactly: moves the other regions less than Learned"),
    "hierarchical": ("Paper (hierarchical)",
                     "Li & Deng's original method: gentlest, but keeps only part of your edit"),
}

#: Edit Falloff's default (frames): a slider dragged on one frame blends into 12 frames either side. Measured on
#: the AnimFace takes (60 Hz): each region's main blendshape stays half-correlated with itself over 17 to 90 frames
#: (tests/core/test_animator_math.py), so 12 frames (0.2 s) is shorter than any region's own motion there.
DEFAULT_EDIT_FALLOFF = 12

def _is_model_object(self, obj) -> bool:
    return schema.is_model_object(obj)


class BuildOptions:
    """Mixin: the Build Model options, declared once: the operator's properties and the scene settings the Model
    panel shows both inherit them."""

    leaf_components: IntProperty(name="Per Region", default=3, min=1, max=30,
                                 description="Blendshapes (PCA components) kept per region")
    mid_components: IntProperty(name="Per Half", default=10, min=1, max=100,
                                description="Upper- and lower-face components; used only by the Exact edit and "
                                            "Paper propagation methods")
    root_components: IntProperty(name="Whole Face", default=20, min=1, max=200,
                                 description="Whole-face components; used only by the Exact edit and Paper "
                                             "propagation methods")
    skip_gaps: BoolProperty(name="Skip Gap Frames", default=True,
                            description="Fit on the frames where every modelled marker is present (otherwise a "
                                        "take with gaps is refused)")


#: The build options' names, in the order the Model panel shows them.
BUILD_OPTION_NAMES = tuple(BuildOptions.__annotations__)
#: The build options the default propagation method ignores: the Model panel shows them under Advanced.
ADVANCED_BUILD_OPTIONS = ("mid_components", "root_components")


class OrthoFaceSceneSettings(BuildOptions, bpy.types.PropertyGroup):
    take: StringProperty(
        name="Active Take",
        description="Name of the take collection the OrthoFace tools work on (set by import)",
        default="",
    )
    model: PointerProperty(name="Model", type=bpy.types.Object, poll=_is_model_object,
                           description="The OrthoFace blendshape model object the Weights and Output panels use")
    weights_filter: EnumProperty(
        name="Show", default='ALL',
        items=[('UPPER', "Upper", "Only the upper face's regions: forehead, brows, eyes"),
               ('LOWER', "Lower", "Only the lower face's regions: cheeks, lips, jaw"),
               ('ALL', "All", "Every region")],
        description="Which regions' sliders the Weights panel shows")
    live_propagation: BoolProperty(name="Live Propagation", default=False,
                                   description="Whether live propagation is on (toggle it with the Live "
                                               "Propagation operator): edits of sliders or weight curves "
                                               "propagate as you make them, honouring the region locks")
    character: StringProperty(name="Character", default="",
                              description="Mesh object with ARKit shape keys that Retarget drives (Character box)")
    character_mapping: StringProperty(name="Mapping", default="", subtype='FILE_PATH',
                                      description='JSON {"shape key": "ARKit name"} for a character with its own '
                                                  'shape-key names (empty: ARKit, Live Link and ICT-style names)')
    character_eyes: BoolProperty(name="Include Eyes", default=False,
                                 description="Retarget blink, gaze, squint and wide from markers too")
    character_rest: EnumProperty(name="Rest", default='TAKE', items=(
        ('TAKE', "Take", "The actor's neutral face is the take's first complete sample"),
        ('CHARACTER', "Character", "The character's own neutral face (a take made from this face, e.g. a Live "
                                   "Link import through the sample face)")),
        description="Which neutral face Retarget measures the markers' motion from")
    retarget_residual: StringProperty(name="Residual", default="",
                                      description="The last retarget's marker residual per region (mm)")


_MODEL_ANNOTATIONS = {
    f"lock_{region}": BoolProperty(name=f"Lock {region.replace('_', ' ').title()}", default=False,
                                   description=f"Propagation never changes the {region.replace('_', ' ')}; an "
                                               f"edit you make to it is not propagated while it is locked")
    for region in _REGION_NAMES
}
_MODEL_ANNOTATIONS["method"] = EnumProperty(
    name="Propagation", default=_DEFAULT_METHOD,
    items=[(m, *METHOD_LABELS[m]) for m in sorted(_METHODS, key=list(METHOD_LABELS).index)],
    description="How an edit of some regions spreads to the other regions")
_MODEL_ANNOTATIONS["strength"] = FloatProperty(
    name="Strength", default=1.0, min=0.0, max=1.0, subtype='FACTOR',
    description="How much of the propagated change the other (unlocked) regions receive; your edit itself is "
                "always kept")
_MODEL_ANNOTATIONS["edit_falloff"] = IntProperty(
    name="Edit Falloff", default=DEFAULT_EDIT_FALLOFF, min=0, max=240, subtype='TIME',
    description="Frames either side over which a slider drag on one frame blends smoothly into its neighbours, "
                "so it does not pop (0: only the frames you changed). Fitted control curves need none")

_MODEL_ANNOTATIONS["curve_tolerance"] = FloatProperty(
    name="Tolerance (mm)", default=0.5, min=0.01, max=20.0, precision=2, step=5,
    description="Fit Curves: the largest marker displacement, in mm, the control keys may cost on any frame")

OrthoFaceModelSettings = type("OrthoFaceModelSettings", (bpy.types.PropertyGroup,),
                              {"__annotations__": _MODEL_ANNOTATIONS,
                               "__doc__": "Per model object: region locks, propagation method, strength and "
                                          "edit falloff."})


def locked_regions(obj) -> list[str]:
    """Regions locked on model object ``obj`` (for core.model.propagate's ``locked``)."""
    settings = getattr(obj, "orthoface", None)
    if settings is None:
        return []
    return [region for region in _REGION_NAMES if getattr(settings, f"lock_{region}", False)]


classes = (OrthoFaceSceneSettings, OrthoFaceModelSettings)
_register_classes, _unregister_classes = bpy.utils.register_classes_factory(classes)


def register():
    _register_classes()
    bpy.types.Scene.orthoface = PointerProperty(type=OrthoFaceSceneSettings)
    bpy.types.Object.orthoface = PointerProperty(type=OrthoFaceModelSettings)


def unregister():
    del bpy.types.Object.orthoface
    del bpy.types.Scene.orthoface
    _unregister_classes()
