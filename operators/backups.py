"""Never lose an edit: before *Project Take* or *Build Model* replaces a model's shape-key curves, the previous
shape-key action is kept as a named backup (a copy with a fake user, tagged with the model it belongs to), and
*Restore Weights Backup* (Model panel) puts one back.

A backup is tagged on the action itself (``schema.BACKUP_OF_KEY``), not on the model object, so it survives a
rebuild, which clears the model object's own properties; the tag is the model's id (``schema.model_ref``), so a
renamed model keeps its backups.
"""

import time

import bpy
from bpy.props import StringProperty

from .. import schema
from . import blend_data, model_data, snapshot
from .base import ModelError, ModelProperty, OrthoFaceOperator, find_model_object, model_poll


def weights_action(obj):
    """The action animating model object ``obj``'s shape keys (None if there is none)."""
    key = model_data.model_key(obj)
    anim_data = key.animation_data if key is not None else None
    return anim_data.action if anim_data is not None else None


def backups_of(obj) -> list:
    """Backup actions of model object ``obj``, newest first."""
    found = [action for action in bpy.data.actions if schema.refers_to(action.get(schema.BACKUP_OF_KEY), obj)]
    return sorted(found, key=lambda action: float(action.get(schema.BACKUP_TIME_KEY, 0.0)), reverse=True)


def keep_backup(obj, reason: str) -> str | None:
    """Copy ``obj``'s shape-key action to a backup named '<model> Weights backup' (Blender numbers repeats);
    returns its name, or None when there is no action to keep."""
    action = weights_action(obj)
    if action is None:
        return None
    backup = action.copy()
    backup.name = f"{obj.name} Weights backup"
    backup.use_fake_user = True
    backup[schema.BACKUP_OF_KEY] = schema.model_ref(obj)      # its id: a rename keeps its backups
    backup[schema.BACKUP_REASON_KEY] = reason
    backup[schema.BACKUP_TIME_KEY] = time.time()
    return backup.name


def kept_message(name: str) -> str:
    return f"Kept the previous weight curves as action '{name}' (Model panel: Restore Weights Backup)"


def has_unprojected_edits(obj) -> bool:
    """Whether ``obj``'s weight curves differ from its last projection: propagated edits since, or edits not
    propagated yet (curves that differ from the snapshot)."""
    if obj.get(schema.EDITED_KEY):
        return True
    try:
        return snapshot.curves_differ_from_snapshot(obj)
    except ModelError:
        return weights_action(obj) is not None and not obj.get(schema.PROJECTION_TOKEN_KEY)


def confirm_replacing(operator, context, event, obj, what: str):
    """``invoke`` of an operator that replaces ``obj``'s weight curves: ask first when they hold edits (the
    execute path keeps a backup either way)."""
    if obj is None or weights_action(obj) is None or not has_unprojected_edits(obj):
        return operator.execute(context)
    message = (f"'{obj.name}' has edited weight curves. {what} replaces them; they are kept as a backup action "
               f"you can restore from the Model panel.")
    try:
        return context.window_manager.invoke_confirm(operator, event, title=f"{what}: replace edited curves?",
                                                     message=message, confirm_text=what, icon='WARNING')
    except TypeError:                                    # Blender before 4.1: no title or message
        return context.window_manager.invoke_confirm(operator, event)


def restore_backup(obj, backup) -> str | None:
    """Animate ``obj``'s shape keys with a copy of ``backup`` (the backup itself stays as it is); the current
    action is kept as a backup first. Returns that backup's name."""
    key = model_data.model_key(obj)
    if key is None:
        raise ModelError(f"Model '{obj.name}' has no shape keys; rebuild it")
    kept = keep_backup(obj, f"before restoring '{backup.name}'")
    previous = weights_action(obj)
    restored = backup.copy()
    for name in (schema.BACKUP_OF_KEY, schema.BACKUP_REASON_KEY, schema.BACKUP_TIME_KEY):
        if name in restored:
            del restored[name]
    restored.use_fake_user = False
    restored.name = f"{obj.name} Weights"
    blend_data.assign_action(key, restored)
    if previous is not None and previous.users == 0:
        bpy.data.actions.remove(previous)                 # its copy is the backup just kept
    return kept


class ORTHOFACE_OT_restore_weights_backup(OrthoFaceOperator, ModelProperty, bpy.types.Operator):
    """Put back weight curves kept before Project Take or Build Model replaced them"""
    bl_idname = "orthoface.restore_weights_backup"
    bl_label = "Restore Weights Backup"
    bl_options = {'REGISTER', 'UNDO'}

    backup: StringProperty(name="Backup", default="", description="Backup action (empty: the newest)")

    @classmethod
    def poll(cls, context):
        return model_poll(cls, context)

    def run(self, context):
        obj = find_model_object(context, self.model)
        found = backups_of(obj)
        if self.backup:
            chosen = bpy.data.actions.get(self.backup)
            if chosen is None or chosen not in found:
                raise ModelError(f"'{self.backup}' is not a weights backup of '{obj.name}'")
        elif found:
            chosen = found[0]
        else:
            raise ModelError(f"Model '{obj.name}' has no weights backup")
        kept = restore_backup(obj, chosen)
        if obj.get(schema.PROJECTION_TOKEN_KEY):      # resync the snapshot: the restored curves are the truth
            try:
                snapshot.resync_snapshot(obj)
                obj[schema.EDITED_KEY] = True
            except ModelError:
                pass                                      # a rebuilt model: nothing projected to compare with
        note = f"; the curves it replaced are kept as '{kept}'" if kept else ""
        self.report({'INFO'}, f"Restored '{chosen.name}' onto '{obj.name}'{note}")
        return {'FINISHED'}


classes = (ORTHOFACE_OT_restore_weights_backup,)
register, unregister = bpy.utils.register_classes_factory(classes)
