"""Propagation of the animator's edits: the Propagate Edits button, and live propagation.

The model object keeps a snapshot of the weights as last written to its shape-key curves (``schema.SNAPSHOT_KEY``).
An edit is what differs from it by more than ``core.propagate.EDIT_TOLERANCE`` σ (float32 round trips and a key
moved and moved back are not edits). Propagation (:func:`core.live_edits.propagate_edits`) runs on the edited
frames only, with the model's locks, method, strength and edit falloff, and writes only the keys whose values
change: the animator's own keys on the edited regions are never rewritten, locked regions never touched.

**Live propagation** (``orthoface.live_propagation``). In the UI, ``invoke`` runs a modal operator: the header
reads "Live propagation: on — Esc to stop"; Esc, right-click, the panel toggle (drawn depressed while on) or a
second call stop it. ``execute`` toggles the same mode for scripts and headless Blender (no modal there). The
work is plain functions that the ``depsgraph_update_post`` handler calls (:func:`live_update`):

* *Incremental path*: each model keeps a :class:`snapshot.LiveState` in memory: the snapshot and the curves' values per
  frame, and each per-frame curve's key buffer. An update reads the 30 curves' keys into preallocated buffers
  (one ``foreach_get`` each), diffs them against the cached buffers, propagates only the edited rows and sets
  only the changed keys; the snapshot's rows are updated in place (memory and the .blend). Curves with sparse
  control keys (Bézier, Catmull-Rom fits) are compared key by key and resampled at the take's frames when they
  change. A changed key count or key frame (keys inserted, deleted, moved in time), a rebuilt or re-projected
  model, or a snapshot rewritten by another tool falls back to the full path (resample everything).
* *Fitted curves* (Fit Curves, :mod:`operators.curves`): before diffing, live mode recomputes the handles of moved
  control keys (``curves.fix_control_curves``), so the curve stays the Catmull-Rom spline through its keys and
  exactly the frames it changed on (from two keys before a moved key to two after) propagate. Propagation (live
  and the button alike) writes a fitted free region as control keys (``curves.write_control_keys``: its keys
  outside the written span kept, the span refitted within the fit's tolerance in mm), and the snapshot takes what
  its curves then play, so the next update finds no edit. A slider dragged on a fitted curve is keyed there as
  on any control-key curve; the next update makes that key Catmull-Rom and propagates what that changed.
* *Slider drags*: a shape-key value at the current frame that differs from its curve there (and from the
  snapshot, so a not-yet-re-evaluated value never counts) is an edit at that frame: it propagates, and the
  dragged and propagated values are keyed there, as auto-keying would.
* *Refused edits*: an edit of a locked region is left as the animator made it and reported (panel and header),
  with *Unlock* and *Revert* offered (``orthoface.resolve_refused_edit``); edits of other regions still propagate.
* *Never*: reacting to playback or frame changes (the handler skips updates where the frame moved), to its own
  writes (a guard, and the caches already hold what it wrote), touching a locked region, a traceback from a
  handler (errors become the status message), or a handler or modal left behind (stop, file load, unregister).
* *Undo*: ``undo_post`` / ``redo_post`` re-sync the snapshot with the curves as the undo left them, so nothing
  propagates again.
"""

import contextlib
from dataclasses import dataclass, field

import bpy
import numpy as np
from bpy.app.handlers import persistent
from bpy.props import EnumProperty, StringProperty

from .. import props, schema
from ..core import catmull_rom, live_edits
from . import blend_data, snapshot
from . import curves as curves_ops
from . import model as model_ops
from .base import (
    ModelError,
    ModelProperty,
    OrthoFaceOperator,
    find_model_object,
    model_objects,
    projected_model_poll,
)

HEADER_ON = "Live propagation: on — Esc to stop"


@dataclass
class PropagationResult:
    edited_regions: list
    moved_regions: list
    n_frames: int
    method: str
    locked: list
    refused_regions: list = field(default_factory=list)
    unnatural_frame: float | None = None        # a propagated frame past the naturalness threshold
    naturalness: float = 0.0

    def summary(self, model_name: str) -> str:
        if not self.edited_regions:
            return f"No edits on '{model_name}' since the last propagation"
        locked = f"; locked: {', '.join(self.locked)}" if self.locked else ""
        moved = ", ".join(self.moved_regions) or "no other region"
        return (f"Propagated edits of {', '.join(self.edited_regions)} over {self.n_frames} frame(s) to {moved} "
                f"({self.method}{locked})")

    def warning(self, threshold: float | None) -> str:
        if self.unnatural_frame is None:
            return ""
        return (f"Frame {self.unnatural_frame:g} is outside the training motion after propagation "
                f"(naturalness {self.naturalness:.1f} > {threshold:.1f})")


_status: dict[str, dict] = {}   # model object name -> {"message", "refused", "warning"}
_running = False
_last_frame: dict[str, float] = {}
_generation = 0                  # bumped on every stop: a modal from an older generation ends itself
last_live_message = ""           # what live mode last did or refused, for the panel and for tests


# ----------------------------------------------------------------------------------------------------------
# Reading the curves

def _shape_differs(a, b) -> bool:
    return any(x.shape != y.shape or not np.array_equal(x, y) for x, y in zip(a, b, strict=True))


def _read_changes(state: snapshot.LiveState, model, key) -> np.ndarray | None:
    """Incremental path: rows whose curve values changed since the last update (``state.current`` updated), or
    None when a curve changed shape (keys added, removed or moved in time) and the full path must run."""
    fcurves = blend_data.fcurve_collection(key)
    if fcurves is None:
        return None
    changed = []
    for k, path in enumerate(snapshot.curve_paths(model)):
        fcurve = fcurves.find(path)
        if state.dense[k] is not None:
            if fcurve is None or 2 * len(fcurve.keyframe_points) != state.dense[k].size:
                return None
            buffer = blend_data.read_co_into(fcurve, state.spare[k])
            keys = live_edits.changed_keys(state.dense[k], buffer)
            if keys is None:
                return None
            if keys.size:
                state.current[keys, k] = buffer[2 * keys + 1]
                state.dense[k], state.spare[k] = buffer, state.dense[k]
                changed.append(keys)
        elif state.sparse[k] is not None:
            if fcurve is None or not len(fcurve.keyframe_points):
                return None
            shape = blend_data.read_key_shape(fcurve)
            if _shape_differs(shape, state.sparse[k]):
                values = blend_data.sample_fcurve(fcurve, state.frames)
                changed.append(np.flatnonzero(values != state.current[:, k]))
                state.current[:, k], state.sparse[k] = values, shape
        elif fcurve is not None and len(fcurve.keyframe_points):
            return None                                      # a curve appeared
    return np.unique(np.concatenate(changed)) if changed else np.zeros(0, int)


def _frame_row(state: snapshot.LiveState, frame: float) -> int | None:
    row = int(np.searchsorted(state.frames, frame - 1e-3))
    return row if row < state.frames.size and abs(state.frames[row] - frame) <= 1e-3 else None


def _slider_drag(state: snapshot.LiveState, model, key, frame: float, locked_columns: np.ndarray):
    """``(row, columns, values)`` of shape keys dragged away from their curve at ``frame`` (or None), and the
    (K,) bool mask of locked sliders dragged (refused: never keyed).

    A value counts as dragged when it differs (beyond the tolerance) both from the curve and from the snapshot
    at that frame, each clamped to the slider range as Blender clamps the value: right after a curve edit the
    value may still be the old, not yet re-evaluated one, and that is no drag.
    """
    row = _frame_row(state, frame)
    if row is None:
        return None, np.zeros(model.n_components, bool)
    values = blend_data.key_block_values(key).astype(np.float64)[state.block_index]
    low, high = blend_data.key_block_ranges(key)
    low, high = low[state.block_index], high[state.block_index]
    curve = np.clip(state.current[row], low, high)
    written = np.clip(state.snapshot[row], low, high)
    dragged = live_edits.changed_values(curve, values) & live_edits.changed_values(written, values)
    locked_drag = np.zeros_like(dragged)
    locked_drag[locked_columns] = dragged[locked_columns]
    dragged[locked_columns] = False                          # a locked slider is never keyed: refused
    columns = np.flatnonzero(dragged)
    return (row, columns, values[columns]) if columns.size else None, locked_drag


# ----------------------------------------------------------------------------------------------------------
# Propagating and writing

def _locked_columns(model, locked) -> np.ndarray:
    rows = [model.region_components[r] for r in locked if r in model.region_components]
    return np.concatenate(rows) if rows else np.zeros(0, int)


def _pending_refusals(state: snapshot.LiveState, model, locked) -> list:
    """Locked regions whose curves still differ from the snapshot somewhere (a refused edit left as made)."""
    refused = []
    for region in locked:
        columns = model.region_components.get(region)
        if columns is None:
            continue
        a, b = state.snapshot[:, columns], state.current[:, columns]
        rows = np.flatnonzero((a != b).any(axis=1))
        if rows.size and live_edits.changed_values(a[rows], b[rows]).any():
            refused.append(region)
    return refused


def _write(obj, model, key, state: snapshot.LiveState, live: live_edits.LiveEdit, drag) -> None:
    """Key what ``live`` says changed (and the dragged values) and update the caches and the stored snapshot.

    Per-frame curves get their changed keys set. A fitted region (``curves.fitted_regions``) gets control keys:
    :func:`operators.curves.write_control_keys` keeps its keys outside the written span and refits the span within
    the fit's tolerance; the snapshot then takes what its curves now play (:func:`_take_rewritten`). Any other
    control-key curve (the animator's own keys) gets keys added on the written frames, its other keys kept."""
    written = live.written.copy()
    values = live.values.copy()
    dragged_columns = np.zeros(model.n_components, bool)
    if drag is not None:
        row, columns, dragged = drag
        position = int(np.searchsorted(live.rows, row))
        written[position, columns] = True
        values[position, columns] = dragged
        dragged_columns[columns] = True
    fcurves = blend_data.fcurve_collection(key, create=True)
    paths = snapshot.curve_paths(model)
    fitted = _control_key_regions(obj, model, state)
    refit, resampled = {}, []
    for column in np.flatnonzero(written.any(axis=0)):
        rows = live.rows[written[:, column]]
        column_values = values[written[:, column], column]
        path = paths[column]
        fcurve = fcurves.find(path) or blend_data.ensure_fcurve(key, path, 0, model_ops.component_region(
            model.names[column]))
        region = model_ops.component_region(model.names[column])
        if state.dense[column] is not None:
            blend_data.set_key_values(fcurve, state.dense[column], rows, column_values,
                                      recalc_handles=bool(state.bezier[column]))
        elif region in fitted and not dragged_columns[model.region_components[region]].any():
            refit.setdefault(region, []).append(rows)        # written below, the region's curves together
        else:
            # The animator's own control keys (or a slider dragged on a fitted curve: its key): add keys, never
            # rewrite the others.
            blend_data.insert_keys(fcurve, state.frames[rows], column_values)
            resampled.append((column, fcurve))
    state.current[live.rows] = values
    state.snapshot[live.rows] = live.snapshot
    if drag is not None:
        state.snapshot[drag[0], drag[1]] = drag[2]
    stored_rows = [live.rows]
    for region, rows in refit.items():
        span = np.concatenate(rows)
        columns = model.region_components[region]
        try:
            curves_ops.write_control_keys(obj, region, state.frames, state.current[:, columns],
                                          float(state.frames[span.min()]), float(state.frames[span.max()]))
        except ValueError as error:
            raise ModelError(f"Cannot write the {region} curves as control keys: {error}") from error
        stored_rows.append(_take_rewritten(state, fcurves, paths, columns, np.unique(span)))
    full_store = bool(resampled)
    for column, fcurve in resampled:
        # A control-key curve with new keys plays differently between them: what it now plays is ours.
        state.current[:, column] = state.snapshot[:, column] = blend_data.sample_fcurve(fcurve, state.frames)
        state.sparse[column] = blend_data.read_key_shape(fcurve)
    rows = np.unique(np.concatenate(stored_rows))
    sigma = model.standard_deviations
    if full_store or not blend_data.update_stored_rows(obj, schema.SNAPSHOT_KEY, "weights", state.stored_rows[rows],
                                                       state.snapshot[rows] * sigma):
        snapshot.store_snapshot(obj, model, state)


def _control_key_regions(obj, model, state: snapshot.LiveState) -> set:
    """Fitted regions whose curves all hold control keys (not one key per frame): propagation writes those as
    control keys."""
    return {region for region in curves_ops.fitted_regions(obj) if region in model.region_components
            and all(state.dense[c] is None for c in model.region_components[region])}


def _take_rewritten(state: snapshot.LiveState, fcurves, paths, columns, span: np.ndarray) -> np.ndarray:
    """After we rewrote ``columns``' control keys for the values set on rows ``span``: the caches take what the
    curves now play, and the snapshot moves with our rewrite (:func:`core.catmull_rom.baseline_after_rewrite`:
    where the curves held the snapshot, it becomes what they play, so the next update finds no edit). Only the
    span and the frames between the first and the last key that changed (:func:`_rewritten_span`) are resampled.
    Returns the rows that changed."""
    changed = []
    for column in columns:
        fcurve = fcurves.find(paths[column])
        shape = blend_data.read_key_shape(fcurve)
        low, high = _rewritten_span(state.sparse[column], shape)
        window = np.union1d(span, np.arange(np.searchsorted(state.frames, low, side="right"),
                                            np.searchsorted(state.frames, high, side="left")))
        after = blend_data.sample_fcurve(fcurve, state.frames[window])
        rows = window[after != state.current[window, column]]
        after = after[after != state.current[window, column]]
        state.snapshot[rows, column] = catmull_rom.baseline_after_rewrite(
            state.snapshot[rows, column], state.current[rows, column], after)
        state.current[rows, column] = after
        state.sparse[column] = shape
        changed.append(rows)
    return np.concatenate(changed)


def _rewritten_span(old, new) -> tuple[float, float]:
    """Frames ``(low, high)`` outside which a curve rewritten from key shape ``old`` to ``new`` (as
    :func:`blend_data.read_key_shape` gives them, or None) plays exactly as before: a Bézier segment depends only on
    its two keys (frame, value, interpolation, handles), so the keys identical from either end bound the change."""
    if old is None or len(old[0]) == 0 or len(new[0]) == 0:
        return -np.inf, np.inf
    (old_co, old_codes, old_handles), (new_co, new_codes, new_handles) = old, new
    n = min(len(old_co), len(new_co))

    def same(a, b):
        return ((a[0] == b[0]).all(axis=1) & (a[1] == b[1]) & (a[2] == b[2]).all(axis=1))

    head = same((old_co[:n], old_codes[:n], old_handles[:n]), (new_co[:n], new_codes[:n], new_handles[:n]))
    tail = same((old_co[-n:], old_codes[-n:], old_handles[-n:]), (new_co[-n:], new_codes[-n:], new_handles[-n:]))
    first = int(np.argmin(head)) if not head.all() else n        # keys [0, first) identical
    last = int(np.argmin(tail[::-1])) if not tail.all() else n   # the last ``last`` keys identical
    if first == n and last == n and len(old_co) == len(new_co):
        return 0.0, 0.0                                          # nothing changed: an empty span
    low = new_co[first - 1, 0] if first >= 1 else -np.inf
    high = new_co[len(new_co) - last, 0] if last >= 1 else np.inf
    return float(low), float(high)


def _show_current_frame(key, state: snapshot.LiveState, frame: float) -> None:
    """Set the sliders to the curves' values at ``frame`` (what re-evaluating the animation would do), so the
    next update does not take the values we just keyed for a drag."""
    row = _frame_row(state, frame)
    if row is None:
        return
    values = blend_data.key_block_values(key).copy()
    low, high = blend_data.key_block_ranges(key)
    wanted = np.clip(state.current[row], low[state.block_index], high[state.block_index]).astype(np.float32)
    if np.array_equal(values[state.block_index], wanted):
        return
    values[state.block_index] = wanted
    key.key_blocks.foreach_set("value", values)


@dataclass(frozen=True)
class SyncOptions:
    """How :func:`sync_model` runs. The defaults are a plain incremental sync (the benchmark's)."""

    incremental: bool = True        # use the cached state when it is still valid (else the full path)
    curves_touched: bool = True     # False: the depsgraph update did not touch the action (a slider drag), so
                                    # the curves are not read
    refuse_raises: bool = False     # a locked region's edit is a ModelError, nothing changed (Propagate Edits),
                                    # instead of a refusal left as made (live mode)
    fix_curves: bool = False        # first recompute the handles of moved control keys (Fix Curves; live mode)


#: The Propagate Edits button: the full path; a locked region's edit refuses the whole propagation.
PROPAGATE_BUTTON = SyncOptions(incremental=False, refuse_raises=True)


def sync_model(obj, scene=None, options: SyncOptions = SyncOptions()) -> PropagationResult:
    """Detect and propagate the edits on model object ``obj`` (see the module docstring), as ``options`` say;
    ``scene`` (its current frame) lets a slider drag there count as an edit."""
    model = model_ops.get_model(obj)
    key = model_ops.model_key(obj)
    if key is None:
        raise ModelError(f"Model '{obj.name}' has no shape keys; rebuild it")
    if options.fix_curves and options.curves_touched:
        # Moved control keys of a fitted curve: make it Catmull-Rom again (its moved key's neighbours get new
        # handles) before diffing, so exactly the frames the spline changed on propagate.
        curves_ops.fix_control_curves(obj)
    state = snapshot.states.get(obj.session_uid) if options.incremental else None
    rows = None
    if snapshot.state_is_current(obj, state):
        rows = _read_changes(state, model, key) if options.curves_touched else np.zeros(0, int)
    if rows is None:
        state = snapshot.build_state(obj, model, key)
    snapshot.states[obj.session_uid] = state
    settings = obj.orthoface
    locked = props.locked_regions(obj)
    locked_columns = _locked_columns(model, locked)
    frame = None if scene is None else scene.frame_current + scene.frame_subframe
    drag, locked_drag = (None, None) if frame is None else _slider_drag(state, model, key, frame, locked_columns)
    if drag is not None:
        state.current[drag[0], drag[1]] = drag[2]
        rows = None if rows is None else np.union1d(rows, [drag[0]])
    dense_columns = np.flatnonzero([buffer is not None for buffer in state.dense])
    live = live_edits.propagate_edits(model, state.snapshot, state.current, locked=locked, method=settings.method,
                                      strength=settings.strength, falloff=settings.edit_falloff,
                                      frames=state.frames, rows=rows, falloff_columns=dense_columns)
    refused = _pending_refusals(state, model, locked)
    if locked_drag is not None and locked_drag.any():
        dragged_regions = {model_ops.component_region(model.names[c]) for c in np.flatnonzero(locked_drag)}
        refused = [r for r in model.region_names if r in dragged_regions or r in refused]
    if refused and options.refuse_raises:
        raise ModelError(f"region '{refused[0]}' is both edited and locked: unlock it or undo its edit")
    sigma = model.standard_deviations
    threshold = model.naturalness_threshold
    touched = live.rows[live.written.any(axis=1)] if live.rows.size else live.rows
    if drag is not None:
        touched = np.union1d(touched, [drag[0]])
    natural_before = None
    if threshold is not None and touched.size:
        natural_before = model.naturalness(state.snapshot[touched] * sigma)
    _refuse_undisplayable(obj, model, state, live)
    if live.written.any() or drag is not None:
        _record_animator_edits(obj, state.frames, live_edits.changed_values(state.snapshot, state.current))
        _write(obj, model, key, state, live, drag)
        obj[schema.EDITED_KEY] = True
    if live.rows.size or drag is not None:
        model_ops.widen_sliders(key, model.names, state.current)    # the viewport shows the curves as keyed
    if live.written.any() or drag is not None:
        if frame is not None:
            _show_current_frame(key, state, frame)
        for listener in PROPAGATION_LISTENERS:
            listener(obj)
    elif live.rows.size:
        state.snapshot[live.rows] = live.snapshot            # sub-tolerance residue learnt
    result = PropagationResult(live.edited_regions, live.moved_regions, live.n_edited_frames, settings.method,
                               locked, refused)
    if natural_before is not None:
        # Warn when the edit and its propagation take a frame past the threshold (or further past it).
        distance = model.naturalness(state.current[touched] * sigma)
        worse = np.where((distance > threshold) & (distance > natural_before), distance, -np.inf)
        worst = int(np.argmax(worse))
        if np.isfinite(worse[worst]):
            result.unnatural_frame, result.naturalness = float(state.frames[touched[worst]]), float(distance[worst])
    return result


def _refuse_undisplayable(obj, model, state: snapshot.LiveState, live: live_edits.LiveEdit) -> None:
    """ModelError, before anything is written, when the edit or its propagation would key a value no slider can
    show (past ±10 σ): the viewport would clamp it and the bake would not be what the animator sees. The cached
    state is dropped, so the edit is found (and refused) again until it is undone or made smaller."""
    if not live.rows.size:
        return
    changed = live.values != state.snapshot[live.rows]
    try:
        model_ops.check_displayable(np.where(changed, live.values, 0.0), model.names, state.frames[live.rows])
    except ModelError:
        snapshot.states.pop(obj.session_uid, None)
        raise


# Called with the model object after every propagation that wrote curves (e.g. the face comparison refreshing
# its "edit only" panel, operators/preview.py). A listener never raises.
PROPAGATION_LISTENERS: list = []


def _record_animator_edits(obj, frames, changed) -> None:
    """Remember which weights the animator changed (``changed`` (F, K) on ``frames``, before propagation moves the
    others) and count the propagations: what the face comparison's "edit only" panel shows (operators/preview.py)."""
    try:
        stored = blend_data.load_arrays(obj, schema.ANIMATOR_EDITS_KEY)
    except ValueError:                      # damaged: start the record afresh rather than refuse to propagate
        stored = None
    edited = np.asarray(changed, dtype=bool).copy()
    if stored is not None and {"edited", "frames"} <= set(stored) and stored["edited"].shape == edited.shape \
            and np.array_equal(stored["frames"], frames):
        edited |= stored["edited"].astype(bool)
    blend_data.store_arrays(obj, schema.ANIMATOR_EDITS_KEY, {"frames": np.asarray(frames), "edited": edited})
    obj[schema.PROPAGATION_COUNT_KEY] = int(obj.get(schema.PROPAGATION_COUNT_KEY, 0)) + 1


def propagate_model_edits(obj) -> PropagationResult:
    """The Propagate Edits button: the full path; raises ModelError, having changed nothing, when there is
    nothing to compare against or a locked region was edited."""
    return sync_model(obj, options=PROPAGATE_BUTTON)


class ORTHOFACE_OT_propagate_edits(OrthoFaceOperator, ModelProperty, bpy.types.Operator):
    """Spread your edits of some regions' blendshape curves to the rest of the face (locked regions never
    move), using the model's propagation method, strength and edit falloff"""
    bl_idname = "orthoface.propagate_edits"
    bl_label = "Propagate Edits"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        return projected_model_poll(cls, context)

    def run(self, context):
        obj = find_model_object(context, self.model)
        result = propagate_model_edits(obj)
        warning = result.warning(model_ops.get_model(obj).naturalness_threshold)
        if warning:
            self.report({'WARNING'}, warning)
        self.report({'INFO'}, result.summary(obj.name))
        return {'FINISHED'}


# ----------------------------------------------------------------------------------------------------------
# Live mode

def is_live(scene) -> bool:
    settings = getattr(scene, "orthoface", None)
    return bool(settings is not None and settings.live_propagation)


def status(obj) -> dict:
    """What live mode last said about model object ``obj``: ``message``, ``refused`` regions, ``warning``."""
    return _status.get(obj.name, {"message": "", "refused": [], "warning": ""})


def header_text(scene) -> str:
    refused = sorted({region for entry in _status.values() for region in entry["refused"]})
    if refused:
        return (f"{HEADER_ON} | refused: edit of locked {', '.join(refused)} (left as made; Unlock or Revert "
                f"in the Weights panel)")
    warnings = [entry["warning"] for entry in _status.values() if entry["warning"]]
    return f"{HEADER_ON} | {warnings[-1]}" if warnings else HEADER_ON


def current_naturalness(obj) -> tuple[float, float | None] | None:
    """``(Mahalanobis distance of the sliders' weights now, the model's threshold)`` for the Weights panel;
    None without a readable model."""
    try:
        model = model_ops.get_model(obj)
    except ModelError:
        return None
    key = model_ops.model_key(obj)
    if key is None:
        return None
    names = list(key.key_blocks.keys())
    if any(name not in names for name in model.names):
        return None
    values = blend_data.key_block_values(key).astype(np.float64)[[names.index(n) for n in model.names]]
    return float(model.naturalness(model.values_to_weights(values))), model.naturalness_threshold


def start_live(scene) -> None:
    global last_live_message
    scene.orthoface.live_propagation = True
    _last_frame[scene.name] = scene.frame_current + scene.frame_subframe
    last_live_message = "Live propagation on"


def stop_live(scene) -> None:
    global _generation, last_live_message
    if getattr(scene, "orthoface", None) is not None:
        scene.orthoface.live_propagation = False
    _generation += 1
    snapshot.states.clear()
    _status.clear()
    last_live_message = "Live propagation off"


def _touched_models(depsgraph) -> list:
    """``(model object, whether its shape-key action was touched)`` for each model whose shape keys or
    shape-key action this depsgraph update touched. A key edit tags the action; a slider drag only the Key."""
    touched = {update.id.original for update in depsgraph.updates}
    found = []
    for obj in model_objects():
        key = model_ops.model_key(obj)
        action = key.animation_data.action if key is not None and key.animation_data else None
        action_touched = action is not None and action in touched
        if key in touched or action_touched:
            found.append((obj, action_touched))
    return found


def _playing() -> bool:
    screen = getattr(bpy.context, "screen", None)
    return bool(screen is not None and screen.is_animation_playing)


def live_update(scene, depsgraph) -> None:
    """``depsgraph_update_post`` handler: propagate as soon as a live model's curves or sliders change. Never
    raises: whatever goes wrong (a damaged or deleted model, scene or update) is reported in the status line."""
    global _running, last_live_message
    if _running:
        return                           # our own writes re-enter the handler
    _running = True
    try:
        _propagate_live_edits(scene, depsgraph)
    except Exception as error:  # noqa: BLE001 -- a handler must never raise into Blender; say what happened
        last_live_message = f"Live propagation failed: {type(error).__name__}: {error}"
        print(f"OrthoFace: {last_live_message}")
    finally:
        _running = False


def _propagate_live_edits(scene, depsgraph) -> None:
    global last_live_message
    if not is_live(scene):
        return
    frame = scene.frame_current + scene.frame_subframe
    moved = scene.name in _last_frame and _last_frame[scene.name] != frame
    _last_frame[scene.name] = frame
    if moved or _playing():
        return                           # a frame change or playback: the sliders follow the curves, no edit
    for obj, curves_touched in _touched_models(depsgraph):
        try:
            result = sync_model(obj, scene, SyncOptions(curves_touched=curves_touched, fix_curves=True))
            threshold = model_ops.get_model(obj).naturalness_threshold
        except ModelError as error:
            last_live_message = f"Live propagation skipped '{obj.name}': {error}"
            _status[obj.name] = {"message": last_live_message, "refused": [], "warning": ""}
            continue
        entry = {"message": result.summary(obj.name) if result.edited_regions else status(obj)["message"],
                 "refused": result.refused_regions, "warning": result.warning(threshold)}
        _status[obj.name] = entry
        if result.edited_regions:
            last_live_message = entry["message"]
        elif result.refused_regions:
            last_live_message = (f"Refused on '{obj.name}': edit of locked {', '.join(result.refused_regions)} "
                                 f"left as made")


@persistent
def _live_update_handler(scene, depsgraph):
    live_update(scene, depsgraph)


@persistent
def _frame_change_handler(scene, *_args):
    # The frame the sliders were last evaluated at: a depsgraph update on another frame is playback or
    # scrubbing (the sliders follow the curves), never an edit.
    _last_frame[scene.name] = scene.frame_current + scene.frame_subframe


@persistent
def _undo_redo_handler(scene, *_args):
    undo_redo_resync(scene)


def undo_redo_resync(scene) -> None:
    """``undo_post`` / ``redo_post``: the curves are what the undo restored; make the snapshot match them."""
    global last_live_message
    snapshot.states.clear()
    if not is_live(scene):
        return
    try:
        for obj in model_objects():
            if model_ops.has_projection(obj):
                snapshot.resync_snapshot(obj)
        _last_frame[scene.name] = scene.frame_current + scene.frame_subframe
    except Exception as error:  # noqa: BLE001 -- never raise into Blender from a handler
        last_live_message = f"Live propagation could not re-sync after undo: {error}"
        print(f"OrthoFace: {last_live_message}")


@persistent
def _load_post_handler(*_args):
    file_loaded()


def file_loaded() -> None:
    """``load_post``: a file opens with live mode off and no state from the previous file."""
    global _generation
    _generation += 1
    snapshot.states.clear()
    _status.clear()
    _last_frame.clear()
    for scene in bpy.data.scenes:
        settings = getattr(scene, "orthoface", None)
        if settings is not None and settings.live_propagation:
            settings.live_propagation = False


class ORTHOFACE_OT_live_propagation(OrthoFaceOperator, bpy.types.Operator):
    """Propagate edits as you make them: drag a slider or edit the weight curves and the rest of the face
    follows (locked regions never move). Esc, right-click or this button again stops it"""
    bl_idname = "orthoface.live_propagation"
    bl_label = "Live Propagation"
    bl_options = {'REGISTER'}            # a mode switch: changes no data, nothing to undo

    @classmethod
    def poll(cls, context):
        return projected_model_poll(cls, context)

    def run(self, context):
        """Scripts and headless: toggle live mode (no modal loop runs there)."""
        scene = context.scene
        if is_live(scene):
            stop_live(scene)
            self.report({'INFO'}, "Live propagation off")
        else:
            start_live(scene)
            self.report({'INFO'}, "Live propagation on")
        return {'FINISHED'}

    def invoke(self, context, event):
        scene = context.scene
        if is_live(scene) or context.window_manager is None or context.area is None:
            return self.execute(context)          # a second call stops it; no area: as a script would
        start_live(scene)
        self._generation = _generation
        self._area = context.area
        self._area.header_text_set(header_text(scene))
        context.window_manager.modal_handler_add(self)
        return {'RUNNING_MODAL'}

    def _finish(self, context):
        with contextlib.suppress(ReferenceError):     # the area was closed meanwhile
            self._area.header_text_set(None)
        for area in getattr(context.screen, "areas", ()):
            area.tag_redraw()

    def modal(self, context, event):
        scene = context.scene
        if self._generation != _generation or not is_live(scene):
            self._finish(context)                # stopped elsewhere: panel toggle, second call, file load
            return {'CANCELLED'}
        if event.type in {'ESC', 'RIGHTMOUSE'} and event.value == 'PRESS':
            stop_live(scene)
            self._finish(context)
            self.report({'INFO'}, "Live propagation off")
            return {'CANCELLED'}
        with contextlib.suppress(ReferenceError):
            self._area.header_text_set(header_text(scene))
        return {'PASS_THROUGH'}


class ORTHOFACE_OT_resolve_refused_edit(OrthoFaceOperator, ModelProperty, bpy.types.Operator):
    """A refused edit of a locked region: unlock the region (its edit then propagates), or revert its curves to
    the snapshot (the values before the edit)"""
    bl_idname = "orthoface.resolve_refused_edit"
    bl_label = "Resolve Refused Edit"
    bl_options = {'REGISTER', 'UNDO'}

    region: StringProperty(name="Region", default="", description="The locked region whose edit was refused")
    action: EnumProperty(name="Action", default='UNLOCK',
                         items=[('UNLOCK', "Unlock Region", "Unlock the region: its edit propagates now"),
                                ('REVERT', "Revert to Snapshot", "Put the region's curves back as they were "
                                                                 "before the refused edit")])

    @classmethod
    def poll(cls, context):
        return projected_model_poll(cls, context)

    def run(self, context):
        obj = find_model_object(context, self.model)
        model = model_ops.get_model(obj)
        if self.region not in model.region_components:
            raise ModelError(f"Model '{obj.name}' has no region '{self.region}'")
        if self.action == 'UNLOCK':
            setattr(obj.orthoface, f"lock_{self.region}", False)
            result = sync_model(obj, context.scene, SyncOptions(incremental=False))  # a held drag counts too
            self.report({'INFO'}, f"Unlocked {self.region}; {result.summary(obj.name)}")
        else:
            reverted = revert_region(obj, self.region, context.scene)
            self.report({'INFO'}, f"Reverted {self.region} on {reverted} frame(s) to the snapshot")
        entry = _status.get(obj.name)
        if entry is not None:
            entry["refused"] = [r for r in entry["refused"] if r != self.region]
        return {'FINISHED'}


def revert_region(obj, region: str, scene=None) -> int:
    """Write the snapshot's values back into ``region``'s curves where they differ, and the sliders back to the
    curves at ``scene``'s frame (a refused slider drag); returns the frames reverted."""
    model = model_ops.get_model(obj)
    key = model_ops.model_key(obj)
    state = snapshot.build_state(obj, model, key)
    columns = model.region_components[region]
    differs = live_edits.changed_values(state.snapshot[:, columns], state.current[:, columns])
    rows = np.flatnonzero(differs.any(axis=1))
    if rows.size:
        written = np.zeros((rows.size, model.n_components), bool)
        written[:, columns] = differs[rows]
        values = state.current[rows].copy()
        values[:, columns] = state.snapshot[rows][:, columns]
        revert = live_edits.LiveEdit(rows, values, written, state.snapshot[rows].copy())
        _write(obj, model, key, state, revert, None)
    if scene is not None:
        _show_current_frame(key, state, scene.frame_current + scene.frame_subframe)
    snapshot.states[obj.session_uid] = state
    return int(rows.size)


classes = (ORTHOFACE_OT_propagate_edits, ORTHOFACE_OT_live_propagation, ORTHOFACE_OT_resolve_refused_edit)
_register_classes, _unregister_classes = bpy.utils.register_classes_factory(classes)
_HANDLERS = (
    (bpy.app.handlers.depsgraph_update_post, _live_update_handler),
    (bpy.app.handlers.undo_post, _undo_redo_handler),
    (bpy.app.handlers.redo_post, _undo_redo_handler),
    (bpy.app.handlers.load_post, _load_post_handler),
    (bpy.app.handlers.frame_change_post, _frame_change_handler),
)


def _remove_handlers() -> None:
    for handlers, handler in _HANDLERS:
        # By name too: a re-registered add-on brings new function objects for the same handlers.
        for existing in [h for h in handlers if h is handler or getattr(h, "__name__", "") == handler.__name__
                         and getattr(h, "__module__", "") == handler.__module__]:
            handlers.remove(existing)


def register():
    _register_classes()
    _remove_handlers()
    for handlers, handler in _HANDLERS:
        handlers.append(handler)


def unregister():
    global _generation
    _remove_handlers()
    _generation += 1                     # a running modal ends at its next event
    snapshot.states.clear()
    _status.clear()
    _unregister_classes()
