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
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty, PointerProperty, StringProperty

from . import schema
from .core.propagate import DEFAULT_METHOD as _DEFAULT_METHOD
from .core.propagate import METHODS as _METHODS
from .core.regions import REGION_NAMES as _REGION_NAMES

# Trade-offs measured on the AnimFace takes (README, "Propagation methods"): held-out error against no
# propagation at 0.5 s / 2 s lags, the share of your edit kept, and the largest free-weight move per σ of edit.
_METHOD_DESCRIPTIONS = {
    "hierarchical": "Li & Deng's Figure 7: project the edit onto each node's PCA. Keeps only about 40% of your "
                    "edit; 3-4% better than no propagation on held-out AnimFace frames; gentlest (at most 0.5σ "
                    "per σ of edit)",
    "pinned": "Figure 7 with your edit kept exactly (regularised least squares at each node): 7-17% better than "
              "no propagation on held-out AnimFace frames; at most 0.9σ per σ of edit",
    "conditional": "Default. The most likely change of the other regions given your edit (Gaussian conditioning "
                   "on how regions move together), edit kept exactly: 11-19% better than no propagation on "
                   "held-out AnimFace frames, the best of the three; up to 2.4σ per σ of edit",
}


def _is_model_object(self, obj) -> bool:
    return schema.is_model_object(obj)


class BuildOptions:
    """Mixin: the Build Model options, declared once: the operator's properties and the scene settings the Model
    panel shows both inherit them."""

    leaf_components: IntProperty(name="Per Region", default=3, min=1, max=30,
                                 description="Blendshapes (PCA components) kept per region")
    mid_components: IntProperty(name="Per Half", default=10, min=1, max=100,
                                description="Components of the upper-face and lower-face node PCAs (propagation)")
    root_components: IntProperty(name="Whole Face", default=20, min=1, max=200,
                                 description="Components of the whole-face node PCA (propagation)")
    skip_gaps: BoolProperty(name="Skip Gap Frames", default=True,
                            description="Fit on the frames where every modelled marker is present (otherwise a "
                                        "take with gaps is refused)")


#: The build options' names, in the order the Model panel shows them.
BUILD_OPTION_NAMES = tuple(BuildOptions.__annotations__)


class OrthoFaceSceneSettings(BuildOptions, bpy.types.PropertyGroup):
    take: StringProperty(
        name="Active Take",
        description="Name of the take collection the OrthoFace tools work on (set by import)",
        default="",
    )
    model: PointerProperty(name="Model", type=bpy.types.Object, poll=_is_model_object,
                           description="The OrthoFace blendshape model object the Weights and Output panels use")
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
                                   description=f"Propagation never changes the {region.replace('_', ' ')} weights")
    for region in _REGION_NAMES
}
_MODEL_ANNOTATIONS["method"] = EnumProperty(
    name="Propagation", default=_DEFAULT_METHOD,
    items=[(m, m.title(), _METHOD_DESCRIPTIONS.get(m, m)) for m in _METHODS],
    description="How an edit of some regions' weights spreads to the other regions")
_MODEL_ANNOTATIONS["strength"] = FloatProperty(
    name="Strength", default=1.0, min=0.0, max=1.0, subtype='FACTOR',
    description="How much of the propagated change the other (unlocked) regions receive; your edit itself is "
                "always kept")
_MODEL_ANNOTATIONS["edit_falloff"] = IntProperty(
    name="Edit Falloff", default=0, min=0, max=240, subtype='TIME',
    description="Frames over which an edit of per-frame keys blends smoothly into its neighbours, so one keyed "
                "frame does not pop (0: only the frames you changed). Sparse control keys need none")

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
