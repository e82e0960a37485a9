"""The only bpy <-> numpy adapters of OrthoFace: F-curves, actions, slots and channelbags, in bulk.

Every read and write of animation data in the add-on goes through this module, so there is one place that
knows the two action APIs Blender has had since 4.2:

* **legacy** (Blender 4.2 / 4.3): ``action.fcurves`` and ``action.groups``; one action per animated ID.
* **layered** (Blender 4.4+, the only one in 5.0): an action holds *slots*; an ID plays one slot
  (``anim_data.action_slot``); the slot's F-curves live in a *channelbag* of the action's first keyframe strip
  (``compat.ensure_channelbag``). Several IDs may share one action, each with its own slot.

Rules kept here:

* Bulk only: keys are written with ``keyframe_points.add(n)`` + ``foreach_set("co")`` (+ ``"interpolation"``)
  and read with ``foreach_get``; never ``keyframe_insert`` or a Python loop over keys.
* Interpolation codes are written as ``uint8`` arrays: that matches Blender's raw storage and takes Blender's
  fast path (an ``int32`` array is ~20x slower there).
* ``fcurve.update()`` (sort + handle recalculation, about twice the cost of writing ``co``) is called only when it
  is needed: when the keys are not strictly increasing in frame, or use BEZIER (or easing) interpolation. Keys that
  are sorted, unique and LINEAR/CONSTANT are evaluated by Blender without looking at their handles (this is what
  Blender's own ``anim_utils`` baking does); their handles are left at Blender's defaults and are recalculated by
  Blender's editors as soon as a key is edited. Pass ``recalc_handles=True`` to force the update.
* Frames and values cross as float64 numpy arrays; Blender stores both as float32.
"""

import contextlib
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import bpy
import numpy as np

from ..core import codec, curves
from . import compat

# ----------------------------------------------------------------------------------------------------------
# Version compatibility

#: True on Blender 4.4+ (slotted, layered actions); False on 4.2/4.3 (``Action.fcurves`` only). 4.4/4.5 also
#: keep ``Action.fcurves`` as a compatibility proxy; we use slots wherever they exist. Version checks: compat.
LAYERED_ACTIONS: bool = compat.LAYERED_ACTIONS

_INTERPOLATION = {item.identifier: item.value
                  for item in bpy.types.Keyframe.bl_rna.properties["interpolation"].enum_items}
_NO_HANDLES = {_INTERPOLATION["CONSTANT"], _INTERPOLATION["LINEAR"]}
# core.curves evaluates keys by Blender's interpolation codes.
assert (_INTERPOLATION["CONSTANT"], _INTERPOLATION["LINEAR"], _INTERPOLATION["BEZIER"]) == \
    (curves.CONSTANT, curves.LINEAR, curves.BEZIER), "Blender's keyframe interpolation codes changed"


def interpolation_code(name: str | int) -> int:
    """Blender's integer code of a keyframe interpolation name ('CONSTANT', 'LINEAR', 'BEZIER', ...)."""
    if isinstance(name, (int, np.integer)):
        return int(name)
    try:
        return _INTERPOLATION[name]
    except KeyError:
        raise ValueError(f"unknown keyframe interpolation {name!r}; one of {sorted(_INTERPOLATION)}") from None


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


# ----------------------------------------------------------------------------------------------------------
# Keys: write and read one F-curve in bulk

def write_keys(fcurve, frames, values, interpolation="LINEAR", *, replace: bool = True,
               recalc_handles: bool | None = None) -> int:
    """Write keys ``(frames[i], values[i])`` on ``fcurve`` in bulk; returns the number of keys written.

    ``interpolation`` is one name/code for all keys or a per-key array of codes (``uint8``).
    ``replace`` clears the curve's existing keys first; otherwise the new keys are merged in (a new key on the
    frame of an existing key replaces it; the merge is done in numpy and written back in one go).
    ``recalc_handles``: None = only when needed (see the module docstring), True/False to force.
    """
    frames = np.asarray(frames, dtype=np.float64).ravel()
    values = np.asarray(values, dtype=np.float64).ravel()
    if frames.shape != values.shape:
        raise ValueError(f"write_keys: {frames.size} frames but {values.size} values")
    if np.isscalar(interpolation) or isinstance(interpolation, str):
        codes = np.full(frames.size, interpolation_code(interpolation), dtype=np.uint8)
    else:
        codes = np.asarray(interpolation, dtype=np.uint8).ravel()
        if codes.size != frames.size:
            raise ValueError(f"write_keys: {codes.size} interpolation codes for {frames.size} keys")
    points = fcurve.keyframe_points
    if not replace and len(points):
        # Merge in numpy: new keys replace old keys on the same frame; the result is sorted.
        old_co, old_codes = _read_co(points), _read_codes(points)
        keep = ~np.isin(np.round(old_co[:, 0], 4), np.round(frames, 4))
        frames = np.concatenate([old_co[keep, 0], frames])
        values = np.concatenate([old_co[keep, 1], values])
        codes = np.concatenate([old_codes[keep], codes])
        order = np.argsort(frames, kind="stable")
        frames, values, codes = frames[order], values[order], codes[order]
    if len(points):
        points.clear()
    if frames.size == 0:
        return 0
    co = np.empty((frames.size, 2), dtype=np.float32)
    co[:, 0] = frames
    co[:, 1] = values
    points.add(frames.size)
    points.foreach_set("co", co.ravel())
    points.foreach_set("interpolation", codes)
    if recalc_handles is None:
        increasing = bool(np.all(np.diff(co[:, 0]) > 0))
        recalc_handles = not increasing or not set(np.unique(codes).tolist()) <= _NO_HANDLES
    if recalc_handles:
        fcurve.update()
    return int(frames.size)


def _read_co(points) -> np.ndarray:
    buffer = np.empty(2 * len(points), dtype=np.float32)
    points.foreach_get("co", buffer)
    return buffer.reshape(-1, 2).astype(np.float64)


def _read_codes(points) -> np.ndarray:
    buffer = np.empty(len(points), dtype=np.uint8)
    points.foreach_get("interpolation", buffer)
    return buffer


def _read_handles(points, attribute: str) -> np.ndarray:
    """(N, 2) float64 ``handle_left`` or ``handle_right`` of keyframe ``points``, in bulk."""
    buffer = np.empty(2 * len(points), dtype=np.float32)
    points.foreach_get(attribute, buffer)
    return buffer.reshape(-1, 2).astype(np.float64)


def read_fcurve_keys(fcurve) -> tuple[np.ndarray, np.ndarray]:
    """``(frames, values)`` of all keys of ``fcurve`` (float64 arrays, in the curve's order), in bulk."""
    co = _read_co(fcurve.keyframe_points)
    return co[:, 0].copy(), co[:, 1].copy()


def read_fcurve_interpolation(fcurve) -> np.ndarray:
    """Per-key interpolation codes (``uint8``) of ``fcurve``; compare with :func:`interpolation_code`."""
    return _read_codes(fcurve.keyframe_points)


_HANDLE_TYPES = {item.identifier: item.value
                 for item in bpy.types.Keyframe.bl_rna.properties["handle_left_type"].enum_items}


def write_bezier_keys(fcurve, frames, values, handle_left, handle_right) -> int:
    """Replace ``fcurve``'s keys by BEZIER keys with explicit FREE handles (each ``(N, 2)`` frame, value), in bulk.

    FREE handles are never recalculated by Blender (AUTO/AUTO_CLAMPED would be, and ALIGNED re-aligns them), so
    the curve evaluates exactly from the handles given. The keys must be strictly increasing in frame; no
    ``fcurve.update()`` is needed (nothing to sort, no handle to compute). Returns the number of keys.
    """
    frames = np.asarray(frames, dtype=np.float64).ravel()
    values = np.asarray(values, dtype=np.float64).ravel()
    handle_left = np.asarray(handle_left, dtype=np.float64).reshape(-1, 2)
    handle_right = np.asarray(handle_right, dtype=np.float64).reshape(-1, 2)
    if not (frames.size == values.size == len(handle_left) == len(handle_right)):
        raise ValueError(f"write_bezier_keys: {frames.size} frames, {values.size} values, {len(handle_left)} left "
                         f"and {len(handle_right)} right handles")
    if np.any(np.diff(frames) <= 0):
        raise ValueError("write_bezier_keys: key frames must be strictly increasing")
    points = fcurve.keyframe_points
    if len(points):
        points.clear()
    if frames.size == 0:
        return 0
    points.add(frames.size)
    points.foreach_set("co", np.column_stack([frames, values]).astype(np.float32).ravel())
    points.foreach_set("interpolation", np.full(frames.size, _INTERPOLATION["BEZIER"], dtype=np.uint8))
    set_free_handles(fcurve)
    set_fcurve_handles(fcurve, handle_left, handle_right)
    return int(frames.size)


def read_fcurve_handles(fcurve) -> tuple[np.ndarray, np.ndarray]:
    """``(handle_left, handle_right)`` of every key of ``fcurve``, each (N, 2) float64 (frame, value), in bulk."""
    points = fcurve.keyframe_points
    return _read_handles(points, "handle_left"), _read_handles(points, "handle_right")


def set_fcurve_handles(fcurve, handle_left, handle_right) -> None:
    """Write every key's handles (each (N, 2) frame, value) of ``fcurve`` in bulk; handle types are unchanged."""
    points = fcurve.keyframe_points
    points.foreach_set("handle_left", np.asarray(handle_left, dtype=np.float32).ravel())
    points.foreach_set("handle_right", np.asarray(handle_right, dtype=np.float32).ravel())


def set_free_handles(fcurve) -> None:
    """Make every key's handles FREE (Blender then never recalculates them), in bulk."""
    points = fcurve.keyframe_points
    free = np.full(len(points), _HANDLE_TYPES["FREE"], dtype=np.uint8)
    points.foreach_set("handle_left_type", free)
    points.foreach_set("handle_right_type", free)


def read_fcurve_handle_types(fcurve) -> tuple[np.ndarray, np.ndarray]:
    """Per-key ``(handle_left_type, handle_right_type)`` codes (``uint8``); compare with :func:`handle_type_code`."""
    points = fcurve.keyframe_points
    left, right = np.empty(len(points), dtype=np.uint8), np.empty(len(points), dtype=np.uint8)
    points.foreach_get("handle_left_type", left)
    points.foreach_get("handle_right_type", right)
    return left, right


def handle_type_code(name: str) -> int:
    """Blender's code of keyframe handle type ``name`` ('FREE', 'ALIGNED', 'VECTOR', 'AUTO', 'AUTO_CLAMPED')."""
    return _HANDLE_TYPES[name]


@dataclass
class FCurveSpec:
    """One F-curve to write: ``data_path[index]`` with keys ``(frames, values)`` in channel group ``group``.
    ``interpolation``: a name/code for all keys or a per-key ``uint8`` array of codes."""

    data_path: str
    index: int
    frames: Sequence[float] | np.ndarray
    values: Sequence[float] | np.ndarray
    group: str = ""
    interpolation: str | int | np.ndarray = "LINEAR"


def write_fcurves(id_data, specs: Iterable[FCurveSpec], *, action_name: str | None = None, action=None,
                  replace: bool = True, recalc_handles: bool | None = None) -> list:
    """Create (or reuse) ``id_data``'s F-curves for each spec and write their keys in bulk.

    The action is made with :func:`ensure_action` (``action_name`` / shared ``action``); returns the
    F-curves in spec order. A spec with no keys still creates its (empty) F-curve.
    """
    if id_data.animation_data is None or id_data.animation_data.action is None:
        ensure_action(id_data, action_name, action=action)
    curves = []
    for spec in specs:
        fcurve = ensure_fcurve(id_data, spec.data_path, spec.index, spec.group)
        write_keys(fcurve, spec.frames, spec.values, spec.interpolation, replace=replace,
                   recalc_handles=recalc_handles)
        curves.append(fcurve)
    return curves


# ----------------------------------------------------------------------------------------------------------
# Sampling

def sample_fcurve(fcurve, frames, default: float = np.nan) -> np.ndarray:
    """Values of ``fcurve`` at ``frames`` (float64), computed in numpy from the keys read in bulk.

    CONSTANT, LINEAR and BEZIER segments (what projection writes and what the Graph Editor makes) are evaluated
    by :func:`core.curves.evaluate_keys`, as Blender does, with constant extrapolation before the first and
    after the last key. Segments with an easing interpolation (sine, bounce, ...) fall back to
    ``fcurve.evaluate`` for the frames inside them. F-curve modifiers and NLA are ignored. A curve with no keys
    gives ``default``.
    """
    frames = np.asarray(frames, dtype=np.float64).ravel()
    points = fcurve.keyframe_points
    co = _read_co(points)
    if co.shape[0] == 0:
        return np.full(frames.shape, default, dtype=np.float64)
    if co.shape[0] == frames.size and np.array_equal(co[:, 0], frames):
        return co[:, 1].copy()           # a key on every sampled frame (what projection writes): read as is
    out, blender_only = curves.evaluate_keys(
        frames, co[:, 0], co[:, 1], read_fcurve_interpolation(fcurve),
        handles=lambda: (_read_handles(points, "handle_right"), _read_handles(points, "handle_left")))
    # Easing curves (sine, bounce, elastic, ...) are rare in mocap edits: Blender evaluates those frames itself.
    for i in np.flatnonzero(blender_only):
        out[i] = fcurve.evaluate(float(frames[i]))
    return out


def sample_fcurves(id_data, channels: Sequence[tuple[str, int]], frames, default: float = np.nan) -> np.ndarray:
    """``(len(frames), len(channels))`` values of ``id_data``'s F-curves ``(data_path, index)`` at ``frames``.

    Each curve is read in bulk and interpolated with :func:`sample_fcurve` (exact for LINEAR/CONSTANT keys,
    per-frame ``fcurve.evaluate`` only inside other segments). A missing curve gives ``default``.
    """
    frames = np.asarray(frames, dtype=np.float64).ravel()
    out = np.full((frames.size, len(channels)), default, dtype=np.float64)
    fcurves = fcurve_collection(id_data)
    if fcurves is None:
        return out
    for column, (data_path, index) in enumerate(channels):
        fcurve = fcurves.find(data_path, index=index)
        if fcurve is not None:
            out[:, column] = sample_fcurve(fcurve, frames, default)
    return out


def keys_on_frames(fcurve, frames, tolerance: float = 1e-3) -> np.ndarray:
    """Values of the keys of ``fcurve`` that sit on ``frames`` (within ``tolerance`` frames), NaN on frames
    without a key (:func:`core.curves.values_on_frames`): a take's gaps come back as NaN."""
    key_frames, key_values = read_fcurve_keys(fcurve)
    return curves.values_on_frames(key_frames, key_values, frames, tolerance)


# ----------------------------------------------------------------------------------------------------------
# Marker empties: (F, M, 3) location arrays <-> location F-curves

def gap_interpolation(valid: np.ndarray, interpolation: str = "LINEAR") -> np.ndarray:
    """Per-key interpolation codes for the valid samples of one channel (:func:`core.curves.gap_codes`): the
    last key before a gap is CONSTANT, so the curve holds its value across the gap."""
    return curves.gap_codes(valid, interpolation_code(interpolation))


def write_locations(objects: Sequence, frames, positions, *, action=None, action_names: Sequence[str] | None = None,
                    group: str = "Object Transforms", interpolation: str = "LINEAR",
                    data_path: str = "location", progress=None) -> int:
    """Key ``objects[m].<data_path>`` to ``positions[:, m]`` at ``frames``, in bulk; returns the key count.

    ``positions`` is (F, M, 3) (or (F, M, k) for a k-vector ``data_path``) with NaN where a sample is
    missing: those frames get no key (each channel's key arrays are split around them) and the key before a
    gap is CONSTANT, so the curve holds its last value across the gap (see :func:`gap_interpolation`).
    ``action``: one shared action for all objects (layered builds, one slot each); otherwise each object gets
    its own action, named ``action_names[m]`` (default the object's name). Existing keys of the channels are
    replaced. ``progress(m)`` is called after each object.
    """
    frames = np.asarray(frames, dtype=np.float64).ravel()
    positions = np.asarray(positions, dtype=np.float64)
    if positions.ndim != 3 or positions.shape[:2] != (frames.size, len(objects)):
        raise ValueError(f"write_locations: positions {positions.shape} do not match "
                         f"{frames.size} frames x {len(objects)} objects")
    total = 0
    for m, obj in enumerate(objects):
        name = action_names[m] if action_names is not None else None
        specs = []
        for axis in range(positions.shape[2]):
            values = positions[:, m, axis]
            valid = ~np.isnan(values)
            specs.append(FCurveSpec(data_path, axis, frames[valid], values[valid], group,
                                    gap_interpolation(valid, interpolation)))
            total += int(valid.sum())
        write_fcurves(obj, specs, action_name=name, action=action)
        if progress is not None:
            progress(m)
    return total


def read_locations(objects: Sequence, frames, *, data_path: str = "location", size: int = 3,
                   mode: str = "keys", tolerance: float = 1e-3) -> np.ndarray:
    """(F, M, size) values of ``objects[m].<data_path>`` at ``frames``, read in bulk.

    ``mode='keys'``: the values of keys sitting on each frame, NaN where a channel has no key there (gaps come
    back as NaN; a marker is missing on a frame if any of its channels is). ``mode='sample'``: the curves
    interpolated at ``frames`` (:func:`sample_fcurve`), NaN only where a channel has no curve or no key.
    An object without an F-curve for a channel reads as NaN there (not as its static value).
    """
    frames = np.asarray(frames, dtype=np.float64).ravel()
    out = np.full((frames.size, len(objects), size), np.nan)
    for m, obj in enumerate(objects):
        fcurves = fcurve_collection(obj)
        if fcurves is None:
            continue
        for axis in range(size):
            fcurve = fcurves.find(data_path, index=axis)
            if fcurve is None:
                continue
            if mode == "keys":
                out[:, m, axis] = keys_on_frames(fcurve, frames, tolerance)
            elif mode == "sample":
                out[:, m, axis] = sample_fcurve(fcurve, frames)
            else:
                raise ValueError(f"read_locations: mode must be 'keys' or 'sample', got {mode!r}")
    if mode == "keys":
        out[np.isnan(out).any(axis=2)] = np.nan
    return out


def key_frame_span(objects: Sequence, data_path: str = "location") -> tuple[float, float] | None:
    """(first, last) key frame over the ``data_path`` F-curves of ``objects`` (None if there are no keys)."""
    lo, hi = np.inf, -np.inf
    for obj in objects:
        fcurves = fcurve_collection(obj)
        if fcurves is None:
            continue
        for fcurve in fcurves:
            if fcurve.data_path == data_path and len(fcurve.keyframe_points):
                start, end = fcurve.range()
                lo, hi = min(lo, start), max(hi, end)
    return None if lo > hi else (float(lo), float(hi))


# ----------------------------------------------------------------------------------------------------------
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


# ==========================================================================================================
# Face model section (owned by operators/model.py): shape-key F-curves, mesh and shape-key coordinates in bulk,
# and plain arrays stored in ID properties. Same rules as above: bulk foreach_get/foreach_set only.

def shape_key_data_path(name: str) -> str:
    """``key_blocks["<name>"].value``: the data path of a shape key's value on its Key datablock."""
    return f'key_blocks["{bpy.utils.escape_identifier(name)}"].value'


def write_shape_key_values(key, names: Sequence[str], frames, values, groups: Sequence[str], *,
                           action_name: str | None = None) -> list:
    """Key the shape-key values ``values`` (F, K) at ``frames`` (F,) on the Key datablock ``key``, one F-curve per
    name (channel group ``groups[k]``), in bulk. NaN values get no key. Returns the F-curves."""
    frames = np.asarray(frames, dtype=np.float64).ravel()
    values = np.asarray(values, dtype=np.float64)
    if values.shape != (frames.size, len(names)):
        raise ValueError(f"write_shape_key_values: values {values.shape} do not match "
                         f"{frames.size} frames x {len(names)} shape keys")
    specs = []
    for k, name in enumerate(names):
        column = values[:, k]
        valid = ~np.isnan(column)
        specs.append(FCurveSpec(shape_key_data_path(name), 0, frames[valid], column[valid], groups[k]))
    return write_fcurves(key, specs, action_name=action_name)


def read_shape_key_values(key, names: Sequence[str], frames) -> np.ndarray:
    """(F, K) values of the shape keys ``names`` at ``frames``: the F-curves sampled in bulk
    (:func:`sample_fcurves`); a key without an F-curve (or without keys) holds its current value."""
    frames = np.asarray(frames, dtype=np.float64).ravel()
    out = sample_fcurves(key, [(shape_key_data_path(name), 0) for name in names], frames)
    for k, name in enumerate(names):
        if np.isnan(out[:, k]).all():
            block = key.key_blocks.get(name)
            out[:, k] = block.value if block is not None else np.nan
    return out


def set_mesh_geometry(mesh, positions, triangles=None) -> None:
    """Fill an empty ``mesh`` with vertices ``positions`` (N, 3) and triangle faces ``triangles`` (T, 3), in bulk."""
    positions = np.asarray(positions, dtype=np.float32).reshape(-1, 3)
    triangles = np.zeros((0, 3), dtype=np.int32) if triangles is None else \
        np.asarray(triangles, dtype=np.int32).reshape(-1, 3)
    mesh.vertices.add(positions.shape[0])
    mesh.vertices.foreach_set("co", positions.ravel())
    if triangles.shape[0]:
        mesh.loops.add(triangles.size)
        mesh.loops.foreach_set("vertex_index", triangles.ravel())
        mesh.polygons.add(triangles.shape[0])
        mesh.polygons.foreach_set("loop_start", np.arange(0, triangles.size, 3, dtype=np.int32))
        mesh.polygons.foreach_set("loop_total", np.full(triangles.shape[0], 3, dtype=np.int32))
    mesh.update(calc_edges=True)
    mesh.validate(verbose=False)


def vertex_positions(mesh) -> np.ndarray:
    """(N, 3) float64 vertex coordinates of ``mesh``, in bulk."""
    buffer = np.empty(3 * len(mesh.vertices), dtype=np.float32)
    mesh.vertices.foreach_get("co", buffer)
    return buffer.reshape(-1, 3).astype(np.float64)


def add_shape_keys(obj, names: Sequence[str], coordinates, *, slider_min: float = -5.0,
                   slider_max: float = 5.0) -> list:
    """Give ``obj`` (a mesh object without shape keys) a Basis and one shape key per name, the key's vertex
    coordinates ``coordinates[k]`` (K, N, 3) written in bulk. Returns the new key blocks (Basis excluded)."""
    coordinates = np.asarray(coordinates, dtype=np.float32)
    obj.shape_key_add(name="Basis", from_mix=False)
    blocks = []
    for k, name in enumerate(names):
        block = obj.shape_key_add(name=name, from_mix=False)
        block.data.foreach_set("co", coordinates[k].ravel())
        block.slider_min, block.slider_max = slider_min, slider_max
        block.value = 0.0
        blocks.append(block)
    obj.data.update()
    return blocks


def drive_shape_keys(face_key, model_key, names: Sequence[str], driving: str) -> None:
    """Make ``face_key``'s blocks ``names`` follow ``model_key``'s: one driver each ('DRIVERS': a SUM of one
    variable, no Python expression: the fast path) or the model key's own action and slot ('ACTION'). Drivers and
    a shared action from an earlier call are removed first (a shared action is only ever ours, never the user's).
    'ACTION' needs ``model_key`` to have an action (ValueError otherwise)."""
    if face_key.animation_data is not None:
        for name in names:
            face_key.key_blocks[name].driver_remove("value")
        shared = model_key.animation_data.action if model_key.animation_data is not None else None
        if face_key.animation_data.action is not None and face_key.animation_data.action == shared:
            face_key.animation_data.action = None
    if driving == 'ACTION':
        source = model_key.animation_data
        if source is None or source.action is None:
            raise ValueError(f"'{model_key.user.name}' has no shape-key action to share")
        target = face_key.animation_data or face_key.animation_data_create()
        target.action = source.action
        if LAYERED_ACTIONS:
            target.action_slot = source.action_slot
        return
    for name in names:
        driver = face_key.key_blocks[name].driver_add("value").driver
        driver.type = 'SUM'
        variable = driver.variables.new()
        variable.name, variable.type = "weight", 'SINGLE_PROP'
        variable.targets[0].id_type = 'KEY'
        variable.targets[0].id = model_key
        variable.targets[0].data_path = shape_key_data_path(name)


def clear_shape_key_animation(key, names: Sequence[str]) -> None:
    """Remove the drivers of ``key``'s blocks ``names`` and unassign its action (before a comparison panel's own
    keys are written)."""
    if key.animation_data is not None:
        for name in names:
            key.key_blocks[name].driver_remove("value")
        key.animation_data.action = None


def shape_key_coordinates(block) -> np.ndarray:
    """(N, 3) float64 coordinates of a shape key block, in bulk."""
    buffer = np.empty(3 * len(block.data), dtype=np.float32)
    block.data.foreach_get("co", buffer)
    return buffer.reshape(-1, 3).astype(np.float64)


# Arrays in ID properties: the plain encoding of core.codec (never pickle), validated when read back.

def store_arrays(id_data, key: str, arrays) -> None:
    """Store a mapping of plain numpy arrays (numbers or strings, any shape) under ``id_data[key]``
    (:func:`core.codec.encode_arrays`), replacing whatever was there."""
    group = codec.encode_arrays(arrays)
    if key in id_data:
        del id_data[key]
    id_data[key] = group


def load_arrays(id_data, key: str) -> dict[str, np.ndarray] | None:
    """The arrays stored by :func:`store_arrays` under ``id_data[key]`` (None if there are none); raises
    :class:`core.codec.CodecError` (a ValueError) when the stored data is damaged."""
    group = id_data.get(key)
    if group is None:
        return None
    if not hasattr(group, "keys"):
        raise codec.CodecError(f"'{key}' on '{id_data.name}' is not a group of arrays")
    # Entries are passed as they are: numeric IDPropertyArrays convert to numpy in bulk, without Python lists.
    return codec.decode_arrays({name: group[name] for name in group.keys()})  # noqa: SIM118 -- IDPropertyGroup


# ==========================================================================================================
# Live propagation section (owned by operators/live.py): the incremental read/write of a few keys, in bulk
# where the data is large and key by key only where a handful changed.

def read_co_into(fcurve, buffer: np.ndarray) -> np.ndarray:
    """Fill the preallocated float32 ``buffer`` (2 × number of keys) with ``fcurve``'s key ``co`` (frame, value,
    frame, value, ...) in one ``foreach_get``; returns it."""
    fcurve.keyframe_points.foreach_get("co", buffer)
    return buffer


def read_key_shape(fcurve) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(co (N, 2) float64, interpolation codes (N,), handles (N, 4) float64: right xy, left xy)`` of a curve,
    in bulk: everything its sampled values depend on (for the few-key curves live mode compares whole)."""
    points = fcurve.keyframe_points
    handles = np.hstack([_read_handles(points, "handle_right"), _read_handles(points, "handle_left")])
    return _read_co(points), _read_codes(points), handles


# Above this many keys of one curve, a whole-curve foreach_set beats setting keys one by one.
KEY_BY_KEY_LIMIT = 256


def set_key_values(fcurve, co: np.ndarray, indices: np.ndarray, values: np.ndarray,
                   recalc_handles: bool = False) -> None:
    """Set the values of keys ``indices`` of ``fcurve`` (whose flat float32 ``co`` buffer the caller holds and
    which is updated here too): key by key for a few, one ``foreach_set`` of the whole buffer for many."""
    indices = np.asarray(indices, dtype=np.int64)
    co[2 * indices + 1] = values
    points = fcurve.keyframe_points
    if indices.size > KEY_BY_KEY_LIMIT:
        points.foreach_set("co", co)
    else:
        for index in indices.tolist():
            points[index].co = (float(co[2 * index]), float(co[2 * index + 1]))
    if recalc_handles:
        fcurve.update()


def insert_keys(fcurve, frames, values) -> None:
    """Key ``values`` at ``frames`` on a control-key curve without touching its other keys or their handles (a
    fitted curve's shape stays as it is between them): ``insert`` per key (a key on an existing frame is replaced),
    then one handle update. For the few keys a live edit adds; bulk writes use :func:`write_keys`."""
    points = fcurve.keyframe_points
    for frame, value in zip(np.asarray(frames, np.float64).tolist(), np.asarray(values, np.float64).tolist(),
                            strict=True):
        points.insert(frame, value, options={'FAST'})
    fcurve.update()


def key_block_values(key, buffer: np.ndarray | None = None) -> np.ndarray:
    """Every key block's current ``value`` (float32, Basis first) in one ``foreach_get``."""
    blocks = key.key_blocks
    if buffer is None or buffer.size != len(blocks):
        buffer = np.empty(len(blocks), dtype=np.float32)
    blocks.foreach_get("value", buffer)
    return buffer


def key_block_ranges(key) -> tuple[np.ndarray, np.ndarray]:
    """``(slider_min, slider_max)`` of every key block (Basis first), in bulk: Blender clamps ``value`` to them."""
    blocks = key.key_blocks
    low, high = np.empty(len(blocks), dtype=np.float32), np.empty(len(blocks), dtype=np.float32)
    blocks.foreach_get("slider_min", low)
    blocks.foreach_get("slider_max", high)
    return low.astype(np.float64), high.astype(np.float64)


def set_key_block_ranges(key, names: Sequence[str], low, high) -> None:
    """Set the ``slider_min``/``slider_max`` of the key blocks ``names`` (only those that differ)."""
    for name, lo, hi in zip(names, np.asarray(low, np.float64).tolist(), np.asarray(high, np.float64).tolist(),
                            strict=True):
        block = key.key_blocks[name]
        if lo < block.slider_max:            # Blender keeps slider_min below slider_max: set the safe one first
            block.slider_min, block.slider_max = lo, hi
        else:
            block.slider_max, block.slider_min = hi, lo


def stored_array_entry(id_data, key: str, name: str):
    """The raw ID-property data array of entry ``name`` stored by :func:`store_arrays` under ``id_data[key]``
    (None if absent): for in-place row updates of a large array (:func:`update_stored_rows`)."""
    group = id_data.get(key)
    if group is None or name not in group:
        return None
    return group[name]["data"]


def update_stored_rows(id_data, key: str, name: str, rows: np.ndarray, values: np.ndarray) -> bool:
    """Overwrite rows ``rows`` of the (F, K) float array ``name`` stored under ``id_data[key]``, in place (slice
    assignments on the ID-property array: O(rows), not O(F)). Returns False (nothing written) when the stored
    entry is missing or not a float array of that width."""
    group = id_data.get(key)
    if group is None or name not in group:
        return False
    entry = group[name]
    shape = [int(d) for d in str(entry["shape"]).split(",") if d != ""]
    values = np.asarray(values, dtype=np.float64)
    if str(entry["kind"]) != "f" or len(shape) != 2 or values.ndim != 2 or values.shape[1] != shape[1]:
        return False
    data, width = entry["data"], shape[1]
    for row, value in zip(np.asarray(rows, dtype=np.int64).tolist(), values, strict=True):
        data[row * width:(row + 1) * width] = value.tolist()
    return True


def set_stored_tag(id_data, key: str, name: str, text: str) -> bool:
    """Add (or replace) a one-string entry ``name`` in the group stored under ``id_data[key]``, in the codec's own
    format, without rewriting the rest. Returns False if there is no such group. Whoever rewrites the group with
    :func:`store_arrays` drops the tag: live mode uses that to notice a snapshot written by someone else."""
    group = id_data.get(key)
    if group is None:
        return False
    group[name] = {"kind": "s", "shape": "1", "data": [text]}
    return True


def stored_tag(id_data, key: str, name: str) -> str | None:
    """The string set by :func:`set_stored_tag` (None if absent)."""
    group = id_data.get(key)
    if group is None or name not in group:
        return None
    data = group[name]["data"]
    return str(data[0]) if len(data) else None


def assign_action(id_data, action) -> None:
    """Animate ``id_data`` with ``action``; on layered builds with the action's slot for that ID type (its first
    one: a copied weights action has exactly one), so the curves it holds apply."""
    anim_data = id_data.animation_data or id_data.animation_data_create()
    anim_data.action = action
    if LAYERED_ACTIONS and anim_data.action_slot is None:
        slots = [slot for slot in action.slots if slot.target_id_type in (id_data.id_type, 'UNSPECIFIED')]
        if slots:
            anim_data.action_slot = slots[0]
