"""The snapshot: the weights as last written to a model object's shape-key curves (``schema.SNAPSHOT_KEY``),
what an edit is measured against (:mod:`operators.live`). Here: reading the curves against it
(:func:`build_state`, the full path), writing it back, and the two questions other tools ask
(:func:`curves_differ_from_snapshot`, :func:`resync_snapshot`: Restore Weights Backup, Fit Curves, undo).
"""

import uuid
from dataclasses import dataclass, field

import numpy as np

from .. import schema
from ..core import live_edits, storage
from . import blend_data, model_data, playback
from .base import ModelError

# Entry added to the snapshot group while live mode caches it: whoever rewrites the snapshot drops it.
LIVE_TAG = "live_session"


@dataclass
class LiveState:
    """What live mode keeps in memory for one model object between updates (rows: the take's gap-free frames)."""

    build: tuple                 # (model token, projection token): a rebuild or re-projection invalidates it
    tag: str                     # the tag set in the stored snapshot group
    frames: np.ndarray           # (F,) Blender frame of each row
    stored_rows: np.ndarray      # (F,) row of each in the stored snapshot (which also has gap frames)
    snapshot: np.ndarray         # (F, K) slider values as last written
    current: np.ndarray          # (F, K) the curves' values
    dense: list                  # per component: flat float32 co buffer of a key-per-frame curve, else None
    spare: list                  # per component: the buffer the next read goes into (swapped on change)
    sparse: list                 # per component: (co, codes, handles) of a control-key curve, else None
    bezier: np.ndarray           # (K,) a dense curve with Bézier keys (handles recalculated after a write)
    block_index: np.ndarray      # (K,) index of each component's key block in key.key_blocks
    animator_edits: np.ndarray | None = None   # (F, K) weights the animator changed (read when first needed)
    animator_edits_stored: bool = True         # whether the stored record matches it row for row
    sparse_words: dict = field(default_factory=dict)   # component -> raw words of its control keys (quick check)


# model object session UID -> its live state (the live mode's cache; whoever reads the curves fresh refreshes it)
states: dict[int, LiveState] = {}


def curve_paths(model) -> list:
    return [blend_data.shape_key_data_path(name) for name in model.names]


def build_state(obj, model, key) -> LiveState:
    """Full path: the stored snapshot and every curve sampled at the take's frames."""
    stored = model_data.checked_stored(obj, schema.SNAPSHOT_KEY, storage.check_snapshot, model) \
        if model_data.has_projection(obj) else None
    if stored is None:
        raise ModelError(f"Model '{obj.name}' has no projected take: run Project Take first")
    valid = stored["valid"].astype(bool)
    stored_rows = np.flatnonzero(valid)
    frames = np.asarray(stored["frames"], np.float64)[valid]
    snapshot = model.weights_to_values(stored["weights"][valid])
    n_rows, n_components = frames.size, model.n_components
    current = np.empty((n_rows, n_components))
    dense, spare, sparse = [None] * n_components, [None] * n_components, [None] * n_components
    bezier = np.zeros(n_components, bool)
    fcurves = blend_data.fcurve_collection(key)
    frames32 = frames.astype(np.float32)
    names = list(key.key_blocks.keys())
    block_index = np.array([names.index(name) if name in names else -1 for name in model.names])
    if (block_index < 0).any():
        raise ModelError(f"Model '{obj.name}' lost shape keys; rebuild it")
    for k, path in enumerate(curve_paths(model)):
        fcurve = fcurves.find(path) if fcurves is not None else None
        if fcurve is None or not len(fcurve.keyframe_points):
            current[:, k] = key.key_blocks[block_index[k]].value
            continue
        buffer = np.empty(2 * len(fcurve.keyframe_points), np.float32)
        blend_data.read_co_into(fcurve, buffer)
        if buffer.size == 2 * n_rows and np.array_equal(buffer[0::2], frames32):
            dense[k], spare[k] = buffer, np.empty_like(buffer)
            current[:, k] = buffer[1::2]
            bezier[k] = bool(np.any(blend_data.read_fcurve_interpolation(fcurve)
                                    == blend_data.interpolation_code("BEZIER")))
        else:
            sparse[k] = blend_data.read_key_shape(fcurve)
            current[:, k] = blend_data.sample_fcurve(fcurve, frames)
    # A NaN/Inf never enters the snapshot (or a propagation): refused, naming the curve and the frame.
    playback.check_finite(current, model.names, frames, what=f"Refused: the weights of '{obj.name}': ")
    # The stored snapshot is float64 weights; where it agrees with the curves within the tolerance, take the
    # curves' exact values, so the exact first pass of each update finds only real edits.
    agrees = ~live_edits.changed_values(snapshot, current)
    snapshot = np.where(agrees, current, snapshot)
    tag = uuid.uuid4().hex
    blend_data.set_stored_tag(obj, schema.SNAPSHOT_KEY, LIVE_TAG, tag)
    return LiveState((str(obj.get(schema.TOKEN_KEY, "")), str(obj.get(schema.PROJECTION_TOKEN_KEY, ""))), tag,
                     frames, stored_rows, snapshot, current, dense, spare, sparse, bezier, block_index)


def state_is_current(obj, state: LiveState | None) -> bool:
    return (state is not None
            and state.build == (str(obj.get(schema.TOKEN_KEY, "")), str(obj.get(schema.PROJECTION_TOKEN_KEY, "")))
            and blend_data.stored_tag(obj, schema.SNAPSHOT_KEY, LIVE_TAG) == state.tag)


def store_snapshot(obj, model, state: LiveState) -> None:
    stored = model_data.checked_stored(obj, schema.SNAPSHOT_KEY, storage.check_snapshot, model)
    weights = stored["weights"].copy()
    weights[state.stored_rows] = state.snapshot * model.standard_deviations
    blend_data.store_arrays(obj, schema.SNAPSHOT_KEY, {"frames": stored["frames"], "valid": stored["valid"],
                                                       "weights": weights})
    blend_data.set_stored_tag(obj, schema.SNAPSHOT_KEY, LIVE_TAG, state.tag)


def curves_differ_from_snapshot(obj) -> bool:
    """Whether ``obj``'s curves hold edits not propagated yet (the full path's read; changes nothing stored
    but the snapshot tag)."""
    model = model_data.get_model(obj)
    key = model_data.model_key(obj)
    if key is None:
        return False
    state = build_state(obj, model, key)
    states[obj.session_uid] = state
    return bool(live_edits.changed_values(state.snapshot, state.current).any())


def resync_snapshot(obj) -> None:
    """Make the snapshot equal to the curves as they are (after an undo or redo): nothing propagates again."""
    model = model_data.get_model(obj)
    key = model_data.model_key(obj)
    if key is None or not model_data.has_projection(obj):
        states.pop(obj.session_uid, None)
        return
    state = build_state(obj, model, key)
    state.snapshot = state.current.copy()
    store_snapshot(obj, model, state)
    states[obj.session_uid] = state
