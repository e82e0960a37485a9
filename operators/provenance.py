"""Derived data knows where it came from: a projection records the state of its take (stabilisation, marker set,
frame range; :func:`core.validation.take_state`), and what would mix a projection with a later state of its take
refuses (Bake Markers: its residuals and head motion are the take's as projected). Also the one check for linked
duplicates: objects sharing a model's shape keys with different locks.
"""

import bpy

from .. import props, schema
from ..core import validation
from .base import ModelError
from .take_data import take_head, take_markers, take_sample_frames


def take_state(coll) -> dict:
    """The current state of take ``coll`` that a projection depends on."""
    info = schema.read_take_info(coll)
    markers = take_markers(coll)
    frames = take_sample_frames(coll, markers)
    return validation.take_state(
        stabilized=bool(info.stabilized or any(schema.is_head(obj) for obj in coll.objects)),
        reference_markers=info.reference_markers, reference_frame=info.reference_frame,
        labels=[schema.marker_label(marker) for marker in markers], frame_start=info.frame_start,
        frame_step=info.frame_step, n_frames=int(frames.size))


def projected_take(obj):
    """The take collection model object ``obj`` was projected from: by its stored id (a renamed take is still
    it), else by name (files from before ids); None when it is gone."""
    wanted, name = str(obj.get(schema.PROJECTION_TAKE_ID_KEY, "")), str(obj.get(schema.PROJECTION_TAKE_KEY, ""))
    if wanted:
        found = [coll for coll in bpy.data.collections if schema.take_id(coll) == wanted and schema.is_take(coll)]
        if found:                              # a copied take shares the id: the one with the stored name first
            return next((coll for coll in found if coll.name == name), found[0])
    coll = bpy.data.collections.get(name)
    return coll if schema.is_take(coll) else None


def record_projection(obj, coll) -> None:
    """Project Take: remember the state of ``coll`` the projection on model object ``obj`` comes from."""
    schema.write_projection_state(obj, take_state(coll))


def projection_changes(obj) -> list[str]:
    """How the projected take changed since Project Take (empty when it did not, when no state was recorded, or
    when the take is gone: then there is nothing to mix)."""
    recorded = schema.read_projection_state(obj)
    coll = projected_take(obj)
    if recorded is None or coll is None:
        return []
    return validation.state_changes(recorded, take_state(coll))


def check_current(obj, what: str) -> None:
    """ModelError when the take projected onto ``obj`` changed since (``what`` names the refusing operator)."""
    changes = projection_changes(obj)
    if changes:
        take = projected_take(obj).name
        raise ModelError(f"{what} refused: take '{take}' changed since it was projected onto '{obj.name}' "
                         f"({'; '.join(changes)}), so the stored projection no longer matches it. Project the take "
                         f"again (Project Take), then {what}")


def projected_stabilized(obj, source) -> bool:
    """Whether the projection on ``obj`` was made from the stabilised take (its bake then shares the source's
    head); without a record, whether the source has a head now."""
    recorded = schema.read_projection_state(obj)
    if recorded is not None and "stabilized" in recorded:
        return bool(recorded["stabilized"])
    return source is not None and take_head(source) is not None


def _played_curves(key):
    """What identifies the curves a Key plays: (action, slot handle) on layered builds, the action on legacy ones."""
    anim_data = key.animation_data
    if anim_data is None or anim_data.action is None:
        return None
    slot = getattr(anim_data, "action_slot", None)
    return anim_data.action, (slot.handle if slot is not None else None)


def sharing_objects(obj) -> list:
    """Other model objects that play the same shape keys as ``obj`` (a linked duplicate, Alt+D), or the same
    weights curves (a duplicate whose shape keys play the same action and slot)."""
    key = obj.data.shape_keys if obj.type == 'MESH' else None
    if key is None:
        return []
    curves = _played_curves(key)
    found = []
    for other in bpy.data.objects:
        if other == obj or other.type != 'MESH' or not schema.is_model_object(other):
            continue
        other_key = other.data.shape_keys
        if other_key == key or (other_key is not None and curves is not None and _played_curves(other_key) == curves):
            found.append(other)
    return found


def check_shared_locks(obj) -> None:
    """ModelError when objects sharing ``obj``'s shape keys lock different regions (live edits refused)."""
    others = sharing_objects(obj)
    if not others:
        return
    message = validation.conflicting_locks({o.name: props.locked_regions(o) for o in [obj, *others]})
    if message:
        raise ModelError(message)
