"""What every OrthoFace operator shares: the error that cancels it, the polls, the take/model lookups, and the
:class:`OrthoFaceOperator` mixin (in the spirit of Blender's pose_library operators).

Writing an operator: a sketch of a made-up *Smooth Take* (no such operator exists) showing the shape every
capability's operators share; ``ORTHOFACE_OT_stabilize_head`` in ``mocap_files.py`` is a real one::

    class ORTHOFACE_OT_smooth_take(OrthoFaceOperator, TakeProperty, bpy.types.Operator):
        \"\"\"Tooltip: what it does, for whom\"\"\"
        bl_idname = "orthoface.smooth_take"
        bl_label = "Smooth Take"
        bl_options = {'REGISTER', 'UNDO'}        # UNDO whenever it changes data

        @classmethod
        def poll(cls, context):
            return take_poll(cls, context)       # False with a poll message when there is no take

        def run(self, context):                  # the mixin's execute() calls run()
            coll = find_take(context, self.take)  # raises OrthoFaceError: reported as an ERROR, CANCELLED
            ...                                   # validate everything first, then write
            self.report({'INFO'}, f"Smoothed '{coll.name}'")
            return {'FINISHED'}

``run`` raises :class:`OrthoFaceError` (or a subclass) for every documented failure; the mixin's ``execute``
turns it into ``self.report({'ERROR'}, message)`` and ``{'CANCELLED'}``. Anything else is a bug and is left to
propagate, so tests see it.
"""

import bpy
from bpy.props import StringProperty

from .. import schema


class OrthoFaceError(Exception):
    """A reason to cancel an operator, reported to the user as an ERROR."""


class ModelError(OrthoFaceError):
    """A reason to cancel a model operator (no model, a damaged one, nothing projected, ...)."""


class OrthoFaceOperator:
    """Mixin: ``execute`` runs ``self.run(context)`` and reports an :class:`OrthoFaceError` as an ERROR."""

    def run(self, context) -> set:
        raise NotImplementedError

    def execute(self, context):
        try:
            return self.run(context)
        except OrthoFaceError as error:
            self.report({'ERROR'}, str(error))
            return {'CANCELLED'}


class TakeProperty:
    """Mixin: the ``take`` property (a take collection's name; empty: the active take)."""

    take: StringProperty(name="Take", default="", description="Take collection (empty: the active take)")


class ModelProperty:
    """Mixin: the ``model`` property (a model object's name; empty: the scene's model)."""

    model: StringProperty(name="Model", default="", description="Model object (empty: the scene's model)")


# ----------------------------------------------------------------------------------------------------------
# Lookups

def _the_only(found: list, kind: str, how_to_make: str, error: type):
    """The one item in ``found``; otherwise an ``error`` saying there is none (and ``how_to_make`` one) or that the
    caller must name one."""
    if len(found) == 1:
        return found[0]
    if not found:
        raise error(f"There is no OrthoFace {kind} in this file; {how_to_make}")
    raise error(f"{len(found)} {kind}s in this file; name the one to use")


def takes() -> list:
    """Every take collection in the file."""
    return [coll for coll in bpy.data.collections if schema.is_take(coll)]


def find_take(context, name: str = ""):
    """The take collection called ``name``; with no name, the scene's active take (``scene.orthoface.take``),
    else the take of the active object, else the only take in the file. Raises OrthoFaceError."""
    if name:
        coll = bpy.data.collections.get(name)
        if coll is None:
            raise OrthoFaceError(f"No collection named '{name}'")
        if not schema.is_take(coll):
            raise OrthoFaceError(f"Collection '{name}' is not an OrthoFace take")
        return coll
    settings = getattr(context.scene, "orthoface", None)
    if settings is not None and settings.take:
        coll = bpy.data.collections.get(settings.take)
        if schema.is_take(coll):
            return coll
    obj = context.active_object
    if obj is not None:
        for coll in obj.users_collection:
            if schema.is_take(coll):
                return coll
    return _the_only(takes(), "take", "import one first", OrthoFaceError)


def last_baked_take(obj):
    """The take collection Bake Markers last made from model object ``obj`` (still in the file), or None."""
    if obj is None:
        return None
    coll = bpy.data.collections.get(str(obj.get(schema.LAST_BAKE_KEY, "")))
    return coll if schema.is_take(coll) else None


def active_take(context):
    """The active take collection or None (no error)."""
    try:
        return find_take(context)
    except OrthoFaceError:
        return None


def model_objects() -> list:
    return [obj for obj in bpy.data.objects if schema.is_model_object(obj)]


def find_model_object(context, name: str = ""):
    """The model object called ``name``; else the scene's model, the active object if it is one, or the only
    model in the file. Raises ModelError."""
    if name:
        obj = bpy.data.objects.get(name)
        if obj is None:
            raise ModelError(f"No object named '{name}'")
        if not schema.is_model_object(obj):
            raise ModelError(f"Object '{name}' is not an OrthoFace model (build one with Build Model)")
        return obj
    settings = getattr(context.scene, "orthoface", None)
    if settings is not None and schema.is_model_object(settings.model):
        return settings.model
    if schema.is_model_object(context.active_object):
        return context.active_object
    return _the_only(model_objects(), "model", "build one first", ModelError)


def has_projection(obj) -> bool:
    """Whether model object ``obj``'s stored projection belongs to its current build."""
    return str(obj.get(schema.PROJECTION_TOKEN_KEY, "")) == str(obj.get(schema.TOKEN_KEY, "")) \
        and schema.PROJECTION_KEY in obj


def active_model_object(context):
    """The model object the panels show, or None (no error)."""
    try:
        return find_model_object(context)
    except ModelError:
        return None


# ----------------------------------------------------------------------------------------------------------
# Polls: each says why it refuses (Blender shows the message in the tooltip and the error)

def object_mode_poll(cls, context) -> bool:
    """Our operators create and animate objects, which needs Object Mode."""
    if context.mode != 'OBJECT':
        cls.poll_message_set("Switch to Object Mode first")
        return False
    return True


def take_poll(cls, context) -> bool:
    """Object Mode, and a take to work on."""
    if not object_mode_poll(cls, context):
        return False
    if not takes():
        cls.poll_message_set("Import a facial mocap take first")
        return False
    return True


def projected_model_poll(cls, context) -> bool:
    """A model object in the file with a take projected onto its current build, for operators that work on
    the projected weight curves."""
    if not model_poll(cls, context, "Build a model and project a take first"):
        return False
    if not any(has_projection(obj) for obj in model_objects()):
        cls.poll_message_set("Project a take onto the model first (Model panel: Project Take)")
        return False
    return True


def model_poll(cls, context, message: str = "Build a model first") -> bool:
    """A model object in the file (``message`` says what to do otherwise)."""
    if not model_objects():
        cls.poll_message_set(message)
        return False
    return True
