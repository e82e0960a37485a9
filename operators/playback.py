"""What plays: the one definition of a model's weights as Blender plays them, for every reader.

Bake Markers, Export (through the bake), propagation (the button and live mode), the face comparison and
retargeting read a model's weights here, never from the F-curves directly. Blender plays more than the active
action's keys; each thing that changes what plays is either **evaluated** here or **refused** with a sentence that
names it and says how to proceed (checked against the evaluated mesh in ``tests/blender/test_trust.py``):

============================================  =====================  ========================================
what changes playback                          reading (bake)          editing (propagation, live)
============================================  =====================  ========================================
F-curve modifiers (Generator, Noise, ...)      evaluated               refused: edits move keys, the modifier
                                               (``fcurve.evaluate``)   changes what they play
a muted F-curve                                evaluated: the slider   refused
                                               holds its value
a muted shape key                              evaluated: weight 0     refused
slider range                                   evaluated: clamped      (edits past ±10 σ refused elsewhere)
NLA strips that play (push-down, layering),    refused: make it the active action, or bake the NLA first
NLA tweak mode, action influence/blend with
NLA tracks
a driver on a weight                           refused: the driver plays, not the keys
a shape key limited to a vertex group, not     refused: the model's reconstruction assumes neither
relative to the basis, absolute shape keys
no weights action at all                       the sliders' values     refused: live mode never creates an action
                                               (constant)              (it would hide an animation elsewhere)
a NaN or Inf value                             refused, naming the curve and the frame
============================================  =====================  ========================================

Action influence and blend type without NLA tracks change nothing in Blender (checked), nor does muting an
F-curve channel group on 5.0, so they are neither evaluated nor refused.
"""

from dataclasses import dataclass

import numpy as np

from ..core import planning, validation
from . import blend_data, compat
from .base import ModelError

HOW_TO_BAKE_NLA = ("make the weights action the active action (NLA editor: select its strip, Tab), or bake the "
                   "NLA first (Object > Animation > Bake Action on the model), or mute the NLA tracks")


@dataclass
class PlayedValues:
    """A model's slider values as the viewport plays them on ``frames``."""

    values: np.ndarray        # (F, K) what the shape keys contribute: clamped to their sliders, 0 when muted
    n_clamped: int            # curve values past their slider range (shown clamped)
    muted: list               # names of muted shape keys (played as 0)


def _playing_strips(anim_data) -> list[str]:
    """Names of the NLA strips Blender plays under ``anim_data`` (mute and solo honoured)."""
    if anim_data is None or not anim_data.use_nla:
        return []
    tracks = list(anim_data.nla_tracks)
    solo = [track for track in tracks if getattr(track, "is_solo", False)]
    return [f"{track.name}/{strip.name}" for track in (solo or tracks) if not track.mute
            for strip in track.strips if not strip.mute]


def refusal(obj, key, names, *, editing: bool) -> str | None:
    """Why the weights of model object ``obj`` (shape keys ``names`` of Key ``key``) cannot be read as they play
    (``editing``: or edited through their keys), or None. See the module docstring for what is refused."""
    if key is None:
        return f"Model '{obj.name}' has no shape keys; rebuild it"
    if not key.use_relative:
        return f"The shape keys of '{obj.name}' are absolute (not relative): turn Relative back on"
    wanted, reference, muted = set(names), key.reference_key, []
    for block in key.key_blocks:          # one pass over the blocks: this runs on every live update
        name = block.name
        if name not in wanted:
            continue
        wanted.discard(name)
        if block.vertex_group:
            return (f"Shape key '{name}' of '{obj.name}' is limited to vertex group '{block.vertex_group}': the "
                    f"model's weights move every marker; clear its Vertex Group")
        if block.relative_key != reference:
            return f"Shape key '{name}' of '{obj.name}' is relative to '{block.relative_key.name}', not the basis"
        if block.mute:
            muted.append(name)
    if wanted:
        missing = [name for name in names if name in wanted]
        return f"Model '{obj.name}' lost shape keys {', '.join(missing)}; rebuild it"
    anim_data = key.animation_data
    paths = {blend_data.shape_key_data_path(name): name for name in names}
    if anim_data is not None:
        driven = [paths[d.data_path] for d in anim_data.drivers if d.data_path in paths and not d.mute]
        if driven:
            return (f"Shape key '{driven[0]}' of '{obj.name}' is driven by a driver: Blender plays the driver, not "
                    f"the keys; remove the driver (right-click the value > Delete Driver)")
        if anim_data.use_tweak_mode:
            return (f"The NLA of '{obj.name}' is in tweak mode: leave it first (NLA editor: Tab), then "
                    f"{HOW_TO_BAKE_NLA.split(', or ', 1)[1]}")
        strips = _playing_strips(anim_data)
        if strips:
            where = "under its active action" if anim_data.action is not None else "and no action is active"
            return (f"The weights of '{obj.name}' play from NLA strip(s) {', '.join(strips)} {where}: "
                    f"{HOW_TO_BAKE_NLA}")
        if anim_data.use_nla and len(anim_data.nla_tracks) and (
                anim_data.action_influence != 1.0 or anim_data.action_blend_type != 'REPLACE'):
            return (f"The weights action of '{obj.name}' plays with influence {anim_data.action_influence:g} "
                    f"({anim_data.action_blend_type}) over NLA tracks: set its influence to 1 and blending to "
                    f"Replace, or bake the NLA first")
        if compat.LAYERED_ACTIONS and anim_data.action is not None and anim_data.action_slot is None:
            return (f"The weights action '{anim_data.action.name}' of '{obj.name}' has no slot assigned to its "
                    f"shape keys, so nothing of it plays: assign the slot (Action editor)")
    if not editing:
        return None
    if anim_data is None or anim_data.action is None:
        return (f"Model '{obj.name}' has no weights action (its shape keys are not animated): Restore Weights "
                f"Backup or Project Take again; OrthoFace will not create an action over whatever you moved")
    if muted:
        return (f"Shape key '{muted[0]}' of '{obj.name}' is muted: the viewport shows it at 0, and propagating "
                f"would edit a curve you do not see; unmute it")
    fcurves = blend_data.fcurve_collection(key)
    for fcurve in (fcurves or ()):
        name = paths.get(fcurve.data_path)
        if name is None:
            continue
        if fcurve.mute:
            return f"The F-curve of '{name}' on '{obj.name}' is muted: unmute it to edit it"
        if any(not modifier.mute for modifier in fcurve.modifiers):
            kinds = ", ".join(sorted({modifier.type.title() for modifier in fcurve.modifiers if not modifier.mute}))
            return (f"The F-curve of '{name}' on '{obj.name}' has F-curve modifiers ({kinds}): edits move its keys, "
                    f"and the modifier changes what they play; bake the curve (Graph Editor: Channel > Bake "
                    f"Channels) or remove the modifier")
    return None


def check_editable(obj, key, names) -> None:
    """ModelError when the weights' keys are not what plays (propagation and live mode edit the keys)."""
    message = refusal(obj, key, names, editing=True)
    if message:
        raise ModelError(message)


def _curve_values(fcurve, block, frames) -> np.ndarray:
    if fcurve is None or fcurve.mute or (not len(fcurve.keyframe_points) and not len(fcurve.modifiers)):
        return np.full(frames.size, float(block.value))       # nothing plays: the slider holds its value
    if any(not modifier.mute for modifier in fcurve.modifiers):
        return np.array([fcurve.evaluate(float(frame)) for frame in frames])
    return blend_data.sample_fcurve(fcurve, frames)


def played_values(obj, key, names, frames, *, what: str = "") -> PlayedValues:
    """(F, K) slider values of shape keys ``names`` on ``frames`` as Blender plays them (the module docstring
    says what is evaluated); ModelError for what is refused, and for a NaN or Inf value (naming the curve and the
    frame; ``what`` prefixes that message, e.g. "Bake refused: ")."""
    message = refusal(obj, key, names, editing=False)
    if message:
        raise ModelError(what + message)
    frames = np.asarray(frames, dtype=np.float64).ravel()
    fcurves = blend_data.fcurve_collection(key)
    keyed = np.empty((frames.size, len(names)))
    for k, name in enumerate(names):
        path = blend_data.shape_key_data_path(name)
        fcurve = fcurves.find(path) if fcurves is not None else None
        keyed[:, k] = _curve_values(fcurve, key.key_blocks[name], frames)
    check_finite(keyed, names, frames, what=f"{what}the weights of '{obj.name}': ")
    index = [key.key_blocks.find(name) for name in names]
    low, high = blend_data.key_block_ranges(key)
    shown = planning.displayed_values(keyed, low[index], high[index])
    n_clamped = int((shown != keyed).sum())
    muted = [name for name in names if key.key_blocks[name].mute]
    if muted:
        shown[:, [names.index(name) for name in muted]] = 0.0
    return PlayedValues(values=shown, n_clamped=n_clamped, muted=muted)


def check_finite(values, names, frames, *, what: str = "") -> None:
    """ModelError naming the first NaN/Inf of (F, K) ``values`` (columns ``names``, rows ``frames``)."""
    message = validation.nonfinite_message(values, names, frames, what)
    if message:
        raise ModelError(f"{message}: nothing was changed. Fix that key (Graph Editor) or undo")


def check_location_keys(objects, labels, *, what: str = "") -> None:
    """ModelError naming the object, axis and frame of the first NaN/Inf location key of ``objects`` (marker or
    head empties, named ``labels`` in the message): a gap is a frame without a key, never a NaN key, so a file
    written from such a key would carry a value that is no position."""
    for obj, label in zip(objects, labels, strict=True):
        for fcurve in blend_data.fcurve_collection(obj) or ():
            if fcurve.data_path not in ("location", "rotation_quaternion"):
                continue
            frames, values = blend_data.read_fcurve_keys(fcurve)
            name = f"{label} {fcurve.data_path}[{fcurve.array_index}]"
            message = validation.nonfinite_message(values[:, None], [name], frames, what)
            if message:
                raise ModelError(f"{message}: nothing was written. Fix or delete that key (Graph Editor)")
