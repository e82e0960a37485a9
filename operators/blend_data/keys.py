"""Keys of one F-curve, read and written in bulk (``foreach_get``/``foreach_set``), their handles, sampling
curves at frames, and the marker empties' location curves as (F, M, 3) arrays."""

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import bpy
import numpy as np

from ...core import curves
from .actions import ensure_action, ensure_fcurve, fcurve_collection

# Interpolation codes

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
        old_co = _read_co(points)
        frames, values, codes = curves.merge_keys(old_co[:, 0], old_co[:, 1], _read_codes(points), frames, values,
                                                  codes)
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


# Live propagation: the incremental read/write of a few keys, in bulk where the data is large and key by key
# only where a handful changed.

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


def map_fcurve_values(fcurve, scale: float, offset: float) -> None:
    """``value -> scale * value + offset`` for every key of ``fcurve``, its handles with it, in bulk: the curve's
    shape (handle types, interpolation) is kept, only its values move."""
    points = fcurve.keyframe_points
    buffer = np.empty(2 * len(points), dtype=np.float32)
    for attribute in ("co", "handle_left", "handle_right"):
        points.foreach_get(attribute, buffer)
        buffer[1::2] = scale * buffer[1::2].astype(np.float64) + offset
        points.foreach_set(attribute, buffer)


def sort_keys(fcurve) -> None:
    """Put ``fcurve``'s keys back in frame order (a key dragged past another), as Blender's editors do after a
    transform; FREE handles are kept, automatic ones recalculated."""
    fcurve.update()
