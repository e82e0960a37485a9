"""Propagation of the animator's edits: the Propagate Edits button, and the work live mode does on each update.

The model object keeps a snapshot of the weights as last written to its shape-key curves (:mod:`operators.snapshot`).
An edit is what differs from it by more than ``core.propagate.EDIT_TOLERANCE`` σ (float32 round trips and a key
moved and moved back are not edits). Propagation (:func:`core.live_edits.propagate_edits`) runs on the edited
frames only, with the model's locks, method, strength and edit falloff, and writes only the keys whose values
change: the animator's own keys on the edited regions are never rewritten, locked regions never touched.
:func:`sync_model` does it all, for the button (the full path) and for live mode (:mod:`operators.live`):

* *Incremental path*: each model keeps a :class:`operators.snapshot.LiveState` in memory: the snapshot and the
  curves' values per frame, and each per-frame curve's key buffer. An update compares the 30 curves' keys with
  the cached ones straight from Blender's memory (:mod:`operators.blend_data.key_memory`, no copy), so an edit
  made any way (Graph Editor, slider, a script through RNA) is found on the update it causes; it propagates only
  the edited rows, sets only the changed keys and updates the snapshot's rows in place (memory and the .blend).
  Control-key curves (Bézier, Catmull-Rom fits) are compared whole and resampled only between the first and last
  key that changed. A changed key count or key frame on a per-frame curve, a rebuilt or re-projected model, or a
  snapshot rewritten by another tool falls back to the full path (resample everything).
* *Fitted curves* (:mod:`operators.control_curves`): a moved control key and its neighbours get Catmull-Rom
  handles again as the move is found, so exactly the frames the spline changed on propagate. A fitted free region
  is written as control keys (:func:`operators.control_curves.write_control_keys`: refitted on the span alone in
  O(span), its keys outside the span kept exactly, interpolation and handle types included), and the snapshot
  takes what its curves then play, so the next update finds no edit. A slider dragged on a fitted curve is keyed
  there; the next update makes that key Catmull-Rom and propagates what that changed.
* *Slider drags*: a shape-key value at the current frame that differs from its curve there (and from the
  snapshot, so a not-yet-re-evaluated value never counts, :func:`core.live_edits.dragged_sliders`) is an edit at
  that frame: it propagates, and the dragged and propagated values are keyed there, as auto-keying would.
* *Refused edits*: an edit of a locked region is left as the animator made it and reported; edits of other regions
  still propagate. The button refuses the whole propagation instead (nothing changes).
"""

from dataclasses import dataclass, field

import bpy
import numpy as np

from .. import props, schema
from ..core import catmull_rom, live_edits
from ..core.model import component_region
from . import blend_data, curve_changes, model_data, playback, provenance, snapshot
from . import control_curves as curves_ops
from .base import ModelError, ModelProperty, OrthoFaceOperator, find_model_object, projected_model_poll

key_memory = blend_data.key_memory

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
        return (f"Frame {self.unnatural_frame:g} is an unusual pose after propagation, beyond anything captured "
                f"({self.naturalness:.1f} > {threshold:.1f})")



def _frame_row(state: snapshot.LiveState, frame: float) -> int | None:
    row = int(np.searchsorted(state.frames, frame - 1e-3))
    return row if row < state.frames.size and abs(state.frames[row] - frame) <= 1e-3 else None


def _slider_drag(state: snapshot.LiveState, model, key, frame: float,
                 locked_columns: np.ndarray) -> tuple[tuple | None, np.ndarray]:
    """``(row, columns, values)`` of shape keys dragged away from their curve at ``frame`` (or None), and the
    (K,) bool mask of locked sliders dragged (:func:`core.live_edits.dragged_sliders`)."""
    row = _frame_row(state, frame)
    if row is None:
        return None, np.zeros(model.n_components, bool)
    values = blend_data.key_block_values(key).astype(np.float64)[state.block_index]
    playback.check_finite(values[None], model.names, [frame], what="Refused: the slider of ")
    low, high = blend_data.key_block_ranges(key)
    columns, locked_drag = live_edits.dragged_sliders(values, state.current[row], state.snapshot[row],
                                                      low[state.block_index], high[state.block_index],
                                                      locked_columns)
    return (row, columns, values[columns]) if columns.size else None, locked_drag


# ----------------------------------------------------------------------------------------------------------
# Propagating and writing

def _write(obj, model, key, state: snapshot.LiveState, live: live_edits.LiveEdit, drag) -> None:
    """Key what ``live`` says changed (and the dragged values) and update the caches and the stored snapshot.

    Per-frame curves get their changed keys set. A fitted region (``control_curves.fitted_regions``) gets control
    keys: :func:`operators.control_curves.write_control_keys` keeps its keys outside the written span and refits
    the span within the fit's tolerance; the snapshot then takes what its curves now play
    (:func:`_take_rewritten`). Any other control-key curve (the animator's own keys) gets keys added on the written
    frames, its other keys kept. Returns the rows whose snapshot changed."""
    written, values = (live.written, live.values) if drag is None else live_edits.with_drag(live, *drag)
    dragged_columns = np.zeros(model.n_components, bool)
    if drag is not None:
        dragged_columns[drag[1]] = True
    fcurves = blend_data.fcurve_collection(key, create=True)
    paths = snapshot.curve_paths(model)
    fitted = _control_key_regions(obj, model, state)
    refit, resampled = {}, []
    for column in np.flatnonzero(written.any(axis=0)):
        rows = live.rows[written[:, column]]
        column_values = values[written[:, column], column]
        path = paths[column]
        fcurve = fcurves.find(path) or blend_data.ensure_fcurve(key, path, 0, component_region(
            model.names[column]))
        region = component_region(model.names[column])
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
            _, spans = curves_ops.write_control_keys(obj, region, state.frames, _column_block(state.current, columns),
                                                     float(state.frames[span.min()]), float(state.frames[span.max()]),
                                                     shapes=[state.sparse[c] for c in columns])
        except ValueError as error:
            raise ModelError(f"Cannot write the {region} curves as control keys: {error}") from error
        stored_rows.append(_take_rewritten(state, fcurves, paths, columns, np.unique(span), spans))
    full_store = bool(resampled)
    for column, fcurve in resampled:
        # A control-key curve with new keys plays differently between them: what it now plays is ours. On a
        # fitted curve the cached keys stay as they were, so the next update finds the new key and makes it
        # Catmull-Rom (with its neighbours), and propagates what that changes.
        state.current[:, column] = state.snapshot[:, column] = blend_data.sample_fcurve(fcurve, state.frames)
        if component_region(model.names[column]) not in fitted:
            state.sparse[column] = curve_changes.read_shape(fcurve)
    rows = np.unique(np.concatenate(stored_rows))
    sigma = model.standard_deviations
    if full_store or not blend_data.update_stored_rows(obj, schema.SNAPSHOT_KEY, "weights", state.stored_rows[rows],
                                                       state.snapshot[rows] * sigma):
        snapshot.store_snapshot(obj, model, state)
        return np.arange(state.frames.size)
    return rows


def _column_block(values: np.ndarray, columns: np.ndarray) -> np.ndarray:
    """``values[:, columns]``, as a view (no copy of the whole take) when the columns are consecutive."""
    columns = np.asarray(columns)
    if columns.size and np.array_equal(columns, np.arange(columns[0], columns[0] + columns.size)):
        return values[:, columns[0]:columns[0] + columns.size]
    return values[:, columns]


def _fitted_columns(obj, model) -> np.ndarray:
    regions = [r for r in curves_ops.fitted_regions(obj) if r in model.region_components]
    return np.concatenate([model.region_components[r] for r in regions]) if regions else np.zeros(0, int)


def _control_key_regions(obj, model, state: snapshot.LiveState) -> set:
    """Fitted regions whose curves all hold control keys (not one key per frame): propagation writes those as
    control keys."""
    return {region for region in curves_ops.fitted_regions(obj) if region in model.region_components
            and all(state.dense[c] is None for c in model.region_components[region])}


def _take_rewritten(state: snapshot.LiveState, fcurves, paths, columns, span: np.ndarray, spans) -> np.ndarray:
    """After we rewrote ``columns``' control keys for the values set on rows ``span``: the caches take what the
    curves now play, and the snapshot moves with our rewrite (:func:`core.catmull_rom.baseline_after_rewrite`:
    where the curves held the snapshot, it becomes what they play, so the next update finds no edit). Only the
    span and the frames each curve changed on (``spans``, as the splice reports them) are resampled. Returns the
    rows that changed."""
    changed = []
    for column, (low, high) in zip(columns, spans, strict=True):
        fcurve = fcurves.find(paths[column])
        shape = curve_changes.read_shape(fcurve)
        window = np.union1d(span, np.arange(np.searchsorted(state.frames, low, side="right"),
                                            np.searchsorted(state.frames, high, side="left")))
        after = key_memory.sample_shape(fcurve, shape, state.frames[window])
        rows = window[after != state.current[window, column]]
        after = after[after != state.current[window, column]]
        state.snapshot[rows, column] = catmull_rom.baseline_after_rewrite(
            state.snapshot[rows, column], state.current[rows, column], after)
        state.current[rows, column] = after
        curve_changes.remember_shape(state, column, fcurve, shape)
        changed.append(rows)
    return np.concatenate(changed)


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
    fix_curves: bool = False        # moved control keys of fitted curves get Catmull-Rom handles (live mode)


#: The Propagate Edits button: the full path; a locked region's edit refuses the whole propagation.
PROPAGATE_BUTTON = SyncOptions(incremental=False, refuse_raises=True)


def sync_model(obj, scene=None, options: SyncOptions = SyncOptions()) -> PropagationResult:
    """Detect and propagate the edits on model object ``obj`` (see the module docstring), as ``options`` say;
    ``scene`` (its current frame) lets a slider drag there count as an edit."""
    model = model_data.get_model(obj)
    key = model_data.model_key(obj)
    # Edit only what plays (no NLA, modifier, mute or driver in the way; never a new action over an animation
    # elsewhere) and only with one set of locks on the shape keys (operators/playback.py, provenance.py).
    playback.check_editable(obj, key, model.names)
    provenance.check_shared_locks(obj)
    state = snapshot.states.get(obj.session_uid) if options.incremental else None
    rows = None
    if snapshot.state_is_current(obj, state):
        # Moved control keys of a fitted curve are made Catmull-Rom again (the moved key and its neighbours get
        # new handles) as they are found, so exactly the frames the spline changed on propagate.
        fitted = _fitted_columns(obj, model) if options.fix_curves else np.zeros(0, int)
        rows = curve_changes.read_changes(state, model, key, fitted) if options.curves_touched else np.zeros(0, int)
        if rows is not None and rows.size:
            try:
                playback.check_finite(state.current[rows], model.names, state.frames[rows],
                                      what=f"Refused: the weights of '{obj.name}': ")
            except ModelError:
                snapshot.states.pop(obj.session_uid, None)    # found (and refused) again until the value is fixed
                raise
    if rows is None:
        if options.fix_curves:
            curves_ops.fix_control_curves(obj)
        state = snapshot.build_state(obj, model, key)
    snapshot.states[obj.session_uid] = state
    settings = obj.orthoface
    locked = props.locked_regions(obj)
    locked_columns = live_edits.locked_columns(model, locked)
    frame = None if scene is None else scene.frame_current + scene.frame_subframe
    drag, locked_drag = (None, None) if frame is None else _slider_drag(state, model, key, frame, locked_columns)
    if drag is not None:
        state.current[drag[0], drag[1]] = drag[2]
        rows = None if rows is None else np.union1d(rows, [drag[0]])
    dense_columns = np.flatnonzero([buffer is not None for buffer in state.dense])
    live = live_edits.propagate_edits(model, state.snapshot, state.current, locked=locked, method=settings.method,
                                      strength=settings.strength, falloff=settings.edit_falloff,
                                      frames=state.frames, rows=rows, falloff_columns=dense_columns)
    refused = live_edits.pending_refusals(model, state.snapshot, state.current, locked, locked_drag)
    if refused and options.refuse_raises:
        raise ModelError(f"region '{refused[0]}' is both edited and locked: unlock it or undo its edit")
    touched = live.rows[live.written.any(axis=1)] if live.rows.size else live.rows
    if drag is not None:
        touched = np.union1d(touched, [drag[0]])
    before_touched = state.snapshot[touched].copy() if model.naturalness_threshold is not None else None
    _refuse_undisplayable(obj, model, state, live)
    written_rows = live.rows
    if live.written.any() or drag is not None:
        _record_animator_edits(obj, state, live.rows if drag is None else np.union1d(live.rows, [drag[0]]))
        written_rows = _write(obj, model, key, state, live, drag)
        obj[schema.EDITED_KEY] = True
    if live.rows.size or drag is not None:
        # The viewport shows the curves as keyed (only the rows written can need wider sliders).
        model_data.widen_sliders(key, model.names, state.current[written_rows])
    if live.written.any() or drag is not None:
        if frame is not None:
            _show_current_frame(key, state, frame)
        for listener in PROPAGATION_LISTENERS:
            listener(obj)
    elif live.rows.size:
        state.snapshot[live.rows] = live.snapshot            # sub-tolerance residue learnt
    result = PropagationResult(live.edited_regions, live.moved_regions, live.n_edited_frames, settings.method,
                               locked, refused)
    if before_touched is not None:
        # Warn when the edit and its propagation take a frame past the threshold (or further past it).
        worst = live_edits.naturalness_warning(model, before_touched, state.current[touched], state.frames[touched])
        if worst is not None:
            result.unnatural_frame, result.naturalness = worst
    return result


def _refuse_undisplayable(obj, model, state: snapshot.LiveState, live: live_edits.LiveEdit) -> None:
    """ModelError, before anything is written, when the edit or its propagation would key a value no slider can
    show (past ±10 σ): the viewport would clamp it and the bake would not be what the animator sees. The cached
    state is dropped, so the edit is found (and refused) again until it is undone or made smaller."""
    if not live.rows.size:
        return
    changed = live.values != state.snapshot[live.rows]
    try:
        model_data.check_displayable(np.where(changed, live.values, 0.0), model.names, state.frames[live.rows])
    except ModelError:
        snapshot.states.pop(obj.session_uid, None)
        raise


# Called with the model object after every propagation that wrote curves (e.g. the face comparison refreshing
# its "edit only" panel, operators/comparison.py). A listener never raises.
PROPAGATION_LISTENERS: list = []


def _record_animator_edits(obj, state: snapshot.LiveState, rows: np.ndarray) -> None:
    """Remember which weights the animator changed on ``rows`` (before propagation moves the others) and count the
    propagations: what the face comparison's "edit only" panel shows (operators/comparison.py). Kept in memory per
    live state and written row by row into the stored record (O(rows)), whole only when that record is missing."""
    if state.animator_edits is None:
        try:
            stored = blend_data.load_arrays(obj, schema.ANIMATOR_EDITS_KEY)
        except ValueError:                  # damaged: start the record afresh rather than refuse to propagate
            stored = None
        shape = state.current.shape
        fits = stored is not None and {"edited", "frames"} <= set(stored) and stored["edited"].shape == shape \
            and np.array_equal(stored["frames"], state.frames)
        state.animator_edits = stored["edited"].astype(bool) if fits else np.zeros(shape, bool)
        if not fits:
            state.animator_edits_stored = False
    rows = np.asarray(rows, int)
    state.animator_edits[rows] |= live_edits.changed_values(state.snapshot[rows], state.current[rows])
    if not (state.animator_edits_stored and blend_data.update_stored_rows(
            obj, schema.ANIMATOR_EDITS_KEY, "edited", rows, state.animator_edits[rows])):
        blend_data.store_arrays(obj, schema.ANIMATOR_EDITS_KEY, {"frames": np.asarray(state.frames),
                                                                 "edited": state.animator_edits})
        state.animator_edits_stored = True
    obj[schema.PROPAGATION_COUNT_KEY] = int(obj.get(schema.PROPAGATION_COUNT_KEY, 0)) + 1


def propagate_model_edits(obj) -> PropagationResult:
    """The Propagate Edits button: the full path; raises ModelError, having changed nothing, when there is
    nothing to compare against or a locked region was edited."""
    return sync_model(obj, options=PROPAGATE_BUTTON)


class ORTHOFACE_OT_propagate_edits(OrthoFaceOperator, ModelProperty, bpy.types.Operator):
    """Spread your edits of some regions to the rest of the face; locked regions never move"""
    bl_idname = "orthoface.propagate_edits"
    bl_label = "Propagate Edits"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        return projected_model_poll(cls, context)

    def run(self, context):
        obj = find_model_object(context, self.model)
        result = propagate_model_edits(obj)
        warning = result.warning(model_data.get_model(obj).naturalness_threshold)
        if warning:
            self.report({'WARNING'}, warning)
        self.report({'INFO'}, result.summary(obj.name))
        return {'FINISHED'}


def revert_region(obj, region: str, scene=None) -> int:
    """Write the snapshot's values back into ``region``'s curves where they differ, and the sliders back to the
    curves at ``scene``'s frame (a refused slider drag); returns the frames reverted."""
    model = model_data.get_model(obj)
    key = model_data.model_key(obj)
    state = snapshot.build_state(obj, model, key)
    revert = live_edits.revert_edit(model, state.snapshot, state.current, region)
    if revert is not None:
        _write(obj, model, key, state, revert, None)
    if scene is not None:
        _show_current_frame(key, state, scene.frame_current + scene.frame_subframe)
    snapshot.states[obj.session_uid] = state
    return 0 if revert is None else int(revert.rows.size)



classes = (ORTHOFACE_OT_propagate_edits,)
register, unregister = bpy.utils.register_classes_factory(classes)
