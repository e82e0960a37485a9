"""Actions, slots and channelbags: the action that animates an ID and its F-curve collection, on both action APIs
(legacy and layered: see :mod:`operators.blend_data`), and the clean-up of half-made data."""

import contextlib
from collections.abc import Iterable

import bpy

from .. import compat

#: True on Blender 4.4+ (slotted, layered actions); False on 4.2/4.3 (``Action.fcurves`` only). 4.4/4.5 also
#: keep ``Action.fcurves`` as a compatibility proxy; we use slots wherever they exist. Version checks: compat.
LAYERED_ACTIONS: bool = compat.LAYERED_ACTIONS



# ----------------------------------------------------------------------------------------------------------
# Actions, slots, channelbags

def ensure_action(id_data, name: str | None = None, *, action=None):
    """The action that animates ``id_data``, created and assigned if there is none.

    ``name`` names a new action (default: the ID's name). ``action`` assigns that existing action instead of
    creating one: on layered builds several IDs can share it, each getting its own slot; on legacy builds an
    action animates one ID, so pass ``action`` there only for a fresh action.
    On layered builds the ID always ends with a slot assigned (a new one, named after the ID, if needed).
    """
    anim_data = id_data.animation_data or id_data.animation_data_create()
    if anim_data.action is None:
        if action is None:
            action = bpy.data.actions.new(name or id_data.name)
            if not LAYERED_ACTIONS and "id_root" in action.bl_rna.properties:
                action.id_root = id_data.id_type
        anim_data.action = action
    action = anim_data.action
    if LAYERED_ACTIONS:
        slot = anim_data.action_slot
        if slot is None or (hasattr(slot, "users") and any(user != id_data for user in slot.users())):
            slot = action.slots.new(id_type=id_data.id_type, name=id_data.name)
            anim_data.action_slot = slot
    return action


def channelbag(id_data, create: bool = False):
    """Layered builds: the channelbag of ``id_data``'s assigned action and slot (None if there is none and
    ``create`` is False). Legacy builds: None."""
    if not LAYERED_ACTIONS:
        return None
    anim_data = id_data.animation_data
    if create:
        ensure_action(id_data)
        anim_data = id_data.animation_data
        return compat.ensure_channelbag(anim_data.action, anim_data.action_slot)
    if anim_data is None or anim_data.action is None or anim_data.action_slot is None:
        return None
    for layer in anim_data.action.layers:
        for strip in layer.strips:
            bag = strip.channelbag(anim_data.action_slot)
            if bag is not None:
                return bag
    return None


def fcurve_collection(id_data, create: bool = False):
    """The F-curve collection that animates ``id_data``: ``action.fcurves`` (legacy) or the channelbag's
    ``fcurves`` (layered). None when the ID has no animation and ``create`` is False."""
    if LAYERED_ACTIONS:
        bag = channelbag(id_data, create=create)
        return None if bag is None else bag.fcurves
    anim_data = id_data.animation_data
    if create:
        ensure_action(id_data)
        anim_data = id_data.animation_data
    if anim_data is None or anim_data.action is None:
        return None
    return anim_data.action.fcurves


def find_fcurve(id_data, data_path: str, index: int = 0):
    """The F-curve of ``data_path[index]`` on ``id_data``, or None."""
    fcurves = fcurve_collection(id_data)
    if fcurves is None:
        return None
    return fcurves.find(data_path, index=index)


def ensure_fcurve(id_data, data_path: str, index: int = 0, group: str = ""):
    """The F-curve of ``data_path[index]`` on ``id_data``, created (in channel group ``group``) if missing."""
    fcurves = fcurve_collection(id_data, create=True)
    fcurve = fcurves.find(data_path, index=index)
    if fcurve is None:
        if LAYERED_ACTIONS:
            fcurve = compat.new_channelbag_fcurve(channelbag(id_data), data_path, index, group)
        else:
            fcurve = fcurves.new(data_path, index=index, action_group=group)
    return fcurve


def remove_fcurves(id_data, data_paths: Iterable[str] | None = None) -> int:
    """Remove ``id_data``'s F-curves of the given data paths (all when None). Returns how many."""
    fcurves = fcurve_collection(id_data)
    if fcurves is None:
        return 0
    wanted = None if data_paths is None else set(data_paths)
    doomed = [fc for fc in fcurves if wanted is None or fc.data_path in wanted]
    for fcurve in doomed:
        fcurves.remove(fcurve)
    return len(doomed)


# Clean-up

def remove_ids(ids: Iterable) -> None:
    """Remove the given data-blocks (objects, collections, actions, ...) that still exist, e.g. to undo a
    half-made import. Missing or already-removed IDs are skipped."""
    for id_data in list(ids)[::-1]:
        try:
            collection = getattr(bpy.data, _BPY_DATA[type(id_data).__name__])
        except (KeyError, ReferenceError):
            continue
        with contextlib.suppress(ReferenceError, RuntimeError):     # already removed
            collection.remove(id_data)


_BPY_DATA = {"Object": "objects", "Collection": "collections", "Action": "actions", "Mesh": "meshes",
             "Text": "texts"}


def assign_action(id_data, action) -> None:
    """Animate ``id_data`` with ``action``; on layered builds with the action's slot for that ID type (its first
    one: a copied weights action has exactly one), so the curves it holds apply."""
    anim_data = id_data.animation_data or id_data.animation_data_create()
    anim_data.action = action
    if LAYERED_ACTIONS and anim_data.action_slot is None:
        slots = [slot for slot in action.slots if slot.target_id_type in (id_data.id_type, 'UNSPECIFIED')]
        if slots:
            anim_data.action_slot = slots[0]


def action_fcurves(action):
    """Every F-curve of ``action``, on either action API (every channelbag of every strip of a layered one)."""
    if not LAYERED_ACTIONS:
        yield from action.fcurves
        return
    for layer in action.layers:
        for strip in layer.strips:
            for bag in strip.channelbags:
                yield from bag.fcurves
