"""Live propagation (``orthoface.live_propagation``): the face follows as the animator edits, propagating each
edit as it is made (the work is :func:`operators.propagation.sync_model`).

In the UI, ``invoke`` runs a modal operator: the header reads "Live propagation: on — Esc to stop" (set only
when its text changes). Esc stops it, unless another modal tool is running (a transform after G, a box select:
that Esc cancels the tool, :func:`esc_stops_live`); so do the panel toggle (drawn depressed while on) and a second
call. Every other event, right-click included, passes through: right-click opens Blender's context menus
(Insert Keyframe on a slider, the Graph Editor's key menu). ``execute`` toggles the same mode for scripts and
headless Blender (no modal there). The work is plain functions that the ``depsgraph_update_post`` handler calls
(:func:`live_update`), so tests call them too.

* *Refused edits*: an edit of a locked region is left as made and reported (panel and header), with *Unlock* and
  *Revert* offered (``orthoface.resolve_refused_edit``); edits of other regions still propagate.
* *Never*: reacting to playback or frame changes (the handler skips updates where the frame moved), to its own
  writes (a guard, and the caches already hold what it wrote), touching a locked region, a traceback from a
  handler (errors become the status message), or a handler or modal left behind (stop, file load, unregister).
* *Undo*: ``undo_post`` / ``redo_post`` re-sync the snapshot with the curves as the undo left them, so nothing
  propagates again; a refused edit the undo or redo left in a locked region stays refused (and revertable).
"""

import contextlib

import bpy
import numpy as np
from bpy.app.handlers import persistent
from bpy.props import EnumProperty, StringProperty

from .. import props
from ..core import live_edits
from . import blend_data, model_data, propagation, snapshot
from .base import ModelError, ModelProperty, OrthoFaceOperator, find_model_object, model_objects, projected_model_poll
from .propagation import SyncOptions, sync_model

# The same list as propagation's: the face comparison (operators/comparison.py) registers its listener here.
PROPAGATION_LISTENERS = propagation.PROPAGATION_LISTENERS
HEADER_ON = "Live propagation: on — Esc to stop"

_status: dict[str, dict] = {}   # model object name -> {"message", "refused", "warning"}
_running = False
_last_frame: dict[str, float] = {}
_generation = 0                  # bumped on every stop: a modal from an older generation ends itself
last_live_message = ""           # what live mode last did or refused, for the panel and for tests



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
        model = model_data.get_model(obj)
    except ModelError:
        return None
    key = model_data.model_key(obj)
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
        key = model_data.model_key(obj)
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
            threshold = model_data.get_model(obj).naturalness_threshold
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
def _live_update_handler(scene, depsgraph) -> None:
    live_update(scene, depsgraph)


@persistent
def _frame_change_handler(scene, *_args) -> None:
    # The frame the sliders were last evaluated at: a depsgraph update on another frame is playback or
    # scrubbing (the sliders follow the curves), never an edit.
    _last_frame[scene.name] = scene.frame_current + scene.frame_subframe


@persistent
def _undo_redo_handler(scene, *_args) -> None:
    undo_redo_resync(scene)


def undo_redo_resync(scene) -> None:
    """``undo_post`` / ``redo_post``: the curves are what the undo restored; make the snapshot match them, but for
    the locked regions (see :func:`_resync_keeping_refusals`)."""
    global last_live_message
    snapshot.states.clear()
    if not is_live(scene):
        return
    try:
        for obj in model_objects():
            if model_data.has_projection(obj):
                _resync_keeping_refusals(obj)
        _last_frame[scene.name] = scene.frame_current + scene.frame_subframe
    except Exception as error:  # noqa: BLE001 -- never raise into Blender from a handler
        last_live_message = f"Live propagation could not re-sync after undo: {error}"
        print(f"OrthoFace: {last_live_message}")


def _resync_keeping_refusals(obj) -> None:
    """After an undo or redo: the snapshot takes the curves as they are, so nothing propagates again, except in
    the locked regions. Propagation never writes a locked region, so where its curves differ from the snapshot the
    undo or redo restored, that is a refused edit (a redo can bring one back): it stays refused, and *Revert to
    Snapshot* reverts it. The status follows: a refusal the undo took back is no longer offered."""
    model = model_data.get_model(obj)
    key = model_data.model_key(obj)
    if key is None:
        snapshot.states.pop(obj.session_uid, None)
        return
    state = snapshot.build_state(obj, model, key)
    locked = props.locked_regions(obj)
    columns = live_edits.locked_columns(model, locked)
    baseline = state.current.copy()
    baseline[:, columns] = state.snapshot[:, columns]
    state.snapshot = baseline
    snapshot.store_snapshot(obj, model, state)
    snapshot.states[obj.session_uid] = state
    refused = live_edits.pending_refusals(model, state.snapshot, state.current, locked)
    entry = _status.get(obj.name)
    if refused or entry is not None:
        _status[obj.name] = {"message": entry["message"] if entry else "", "refused": refused,
                             "warning": entry["warning"] if entry else ""}


@persistent
def _load_post_handler(*_args) -> None:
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
    """Propagate edits as you make them (sliders or curves); Esc or this button again stops it"""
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
        self._header = None
        self._set_header(header_text(scene))
        context.window_manager.modal_handler_add(self)
        return {'RUNNING_MODAL'}

    def _set_header(self, text: str | None) -> None:
        """Set the header text only when it changes (the modal sees every mouse move)."""
        if text == self._header:
            return
        with contextlib.suppress(ReferenceError):     # the area was closed meanwhile
            self._area.header_text_set(text)
        self._header = text

    def _finish(self, context):
        self._set_header(None)
        for area in getattr(context.screen, "areas", ()) or ():
            area.tag_redraw()

    def modal(self, context, event):
        scene = context.scene
        if self._generation != _generation or not is_live(scene):
            self._finish(context)                # stopped elsewhere: panel toggle, second call, file load
            return {'CANCELLED'}
        if esc_stops_live(event, _other_modal_running(context, self)):
            stop_live(scene)
            self._finish(context)
            self.report({'INFO'}, "Live propagation off")
            return {'CANCELLED'}
        self._set_header(header_text(scene))
        return {'PASS_THROUGH'}                  # every event, right-click included, goes on to Blender


def esc_stops_live(event, other_modal: bool) -> bool:
    """Whether ``event`` stops live mode: an Esc press, unless another modal operator is running in the window
    (a transform after G, a box select: that Esc cancels it). Blender hands events to the newest modal handler
    first, and a transform takes its Esc, so this only guards the rest. Right-click never stops it: it opens
    Blender's context menus (Insert Keyframe on a slider, the Graph Editor's key menu)."""
    return event.type == 'ESC' and event.value == 'PRESS' and not other_modal


def _other_modal_running(context, operator) -> bool:
    window = getattr(context, "window", None)
    running = getattr(window, "modal_operators", None) or ()
    # A running operator's bl_idname may read either way ("orthoface.x" or "ORTHOFACE_OT_x").
    own = {operator.bl_idname, type(operator).__name__}
    return any(getattr(other, "bl_idname", "") not in own for other in running)


class ORTHOFACE_OT_resolve_refused_edit(OrthoFaceOperator, ModelProperty, bpy.types.Operator):
    """Deal with a refused edit of a locked region: unlock the region, or revert its curves"""
    bl_idname = "orthoface.resolve_refused_edit"
    bl_label = "Resolve Refused Edit"
    bl_options = {'REGISTER', 'UNDO'}

    region: StringProperty(name="Region", default="", description="The locked region whose edit was refused")
    action: EnumProperty(name="Action", default='UNLOCK',
                         items=[('UNLOCK', "Unlock Region", "Unlock the region: its edit propagates now"),
                                ('REVERT', "Revert to Snapshot", "Put the region's curves back as they were "
                                                                 "before the refused edit")],
                         description="What to do with the refused edit")

    @classmethod
    def poll(cls, context):
        return projected_model_poll(cls, context)

    def run(self, context):
        obj = find_model_object(context, self.model)
        model = model_data.get_model(obj)
        if self.region not in model.region_components:
            raise ModelError(f"Model '{obj.name}' has no region '{self.region}'")
        if self.action == 'UNLOCK':
            setattr(obj.orthoface, f"lock_{self.region}", False)
            result = sync_model(obj, context.scene, SyncOptions(incremental=False))  # a held drag counts too
            self.report({'INFO'}, f"Unlocked {self.region}; {result.summary(obj.name)}")
        else:
            reverted = propagation.revert_region(obj, self.region, context.scene)
            self.report({'INFO'}, f"Reverted {self.region} on {reverted} frame(s) to the snapshot")
        entry = _status.get(obj.name)
        if entry is not None:
            entry["refused"] = [r for r in entry["refused"] if r != self.region]
        return {'FINISHED'}


classes = (ORTHOFACE_OT_live_propagation, ORTHOFACE_OT_resolve_refused_edit)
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


def register() -> None:
    _register_classes()
    _remove_handlers()
    for handlers, handler in _HANDLERS:
        handlers.append(handler)


def unregister() -> None:
    global _generation
    _remove_handlers()
    _generation += 1                     # a running modal ends at its next event
    snapshot.states.clear()
    _status.clear()
    _unregister_classes()

