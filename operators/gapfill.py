"""Fill Gaps: key a take's missing marker samples from the rest of the face (:mod:`core.gapfill`).

A gap is a sample frame with no key (see :mod:`operators.take_data`). Filling keys those frames on the marker
empties, in bulk, and marks what it did on each filled marker (``schema.FILL_KEY``): the sample indices it
keyed, and the marker's location keys as they were before its first fill (frames, values and interpolation of
each axis). So:

* *Fill Gaps* again (another method, another ``max_gap``) first takes the previous fill's samples back out, so
  it starts from the real gaps; keys the animator changed on seen frames stay as they are;
* *Restore* (``restore=True``) writes back the keys from before the first fill exactly and forgets the fill;
* *Export* writes filled samples as real samples, or as gaps again with its *Filled Samples as Gaps* option
  (:func:`filled_samples`).

The record also says whether the take was stabilised when it was filled: after *Remove Head Motion* the
backed-up keys are in the other frame, so *Restore* refuses (with the reason) and a refill backs up the real
samples in the new frame instead.

Markers with no key at all cannot be filled from anything: they are left alone and named in a warning.
"""

from dataclasses import dataclass

import bpy
import numpy as np
from bpy.props import BoolProperty, EnumProperty, FloatProperty

from .. import schema
from ..core import codec, gapfill
from . import blend_data
from . import model as model_ops
from .base import OrthoFaceError, OrthoFaceOperator, TakeProperty, find_model_object, find_take, take_poll
from .progress import Progress
from .take_data import read_take_positions, required_markers, take_markers, take_rate, take_sample_frames

METHOD_ITEMS = (
    ("conditional", "Face Statistics",
     "Predict the missing marker from the visible ones (how markers move together in this take), matched to "
     "the samples at both edges of the gap (most accurate on long gaps)"),
    ("pattern", "Pattern", "Copy the motion of the best-correlated marker that is visible throughout the gap"),
    ("spline", "Spline", f"A cubic spline through the samples either side of the gap: for short gaps, up to "
                         f"{gapfill.SPLINE_GAP_LIMIT_S:g} s (longer ones are filled with a warning: Face Statistics "
                         f"is more accurate there)"),
)
#: Reported per-marker lines before "... and N more".
REPORT_LINES = 12


# ----------------------------------------------------------------------------------------------------------
# What a take's markers say about gaps and fills (the panel and export read these too)

def _fill_record(obj) -> dict[str, np.ndarray] | None:
    """The validated fill record of ``obj`` (None if it was never filled); OrthoFaceError if it is damaged."""
    try:
        record = blend_data.load_arrays(obj, schema.FILL_KEY)
    except codec.CodecError as error:
        raise OrthoFaceError(f"Marker '{obj.name}' has a damaged fill record ({error}); remove its "
                             f"'{schema.FILL_KEY}' property to forget the fill") from None
    if record is None:
        return None
    names = ["samples"] + [f"{part}{axis}" for axis in range(3) for part in ("frames", "values", "codes")]
    problems = [f"no '{name}'" for name in names if name not in record]
    if not problems:
        problems += [f"axis {axis} has keys of unequal lengths" for axis in range(3)
                     if not record[f"frames{axis}"].shape == record[f"values{axis}"].shape
                     == record[f"codes{axis}"].shape]
        if record["samples"].ndim != 1:
            problems.append("'samples' is not a list")
    if problems:
        raise OrthoFaceError(f"Marker '{obj.name}' has a damaged fill record ({', '.join(problems)}); remove its "
                             f"'{schema.FILL_KEY}' property to forget the fill")
    return record


def filled_samples(markers, n_frames: int) -> np.ndarray:
    """(n_frames, M) bool: the samples the last fill keyed on each of ``markers``."""
    mask = np.zeros((n_frames, len(markers)), bool)
    for m, obj in enumerate(markers):
        record = _fill_record(obj)
        if record is not None:
            samples = record["samples"].astype(int)
            mask[samples[(samples >= 0) & (samples < n_frames)], m] = True
    return mask


@dataclass
class GapCounts:
    missing: int              # sample frames without a key, over all markers
    markers_with_gaps: int
    filled: int               # samples keyed by the last fill
    markers_filled: int


def gap_counts(collection) -> GapCounts:
    """Cheap counts for the panel: keys per marker against the take's sample count (no key data is read)."""
    markers = take_markers(collection)
    n_frames = take_sample_frames(collection, markers).size
    missing = markers_with_gaps = filled = markers_filled = 0
    for obj in markers:
        fcurve = blend_data.find_fcurve(obj, "location", 0)
        gaps = n_frames - (len(fcurve.keyframe_points) if fcurve is not None else 0)
        if gaps > 0:
            missing += gaps
            markers_with_gaps += 1
        group = obj.get(schema.FILL_KEY)
        if group is not None and "samples" in group:
            count = str(group["samples"].get("shape", "0") or "0")
            if count.isdigit() and int(count):
                filled += int(count)
                markers_filled += 1
    return GapCounts(missing, markers_with_gaps, filled, markers_filled)


# ----------------------------------------------------------------------------------------------------------
# Keys: back up, restore

def _location_keys(obj) -> dict[str, np.ndarray]:
    """The marker's location keys per axis, as a fill record's backup part."""
    out = {}
    for axis in range(3):
        fcurve = blend_data.find_fcurve(obj, "location", axis)
        if fcurve is None:
            frames = values = np.zeros(0)
            codes = np.zeros(0, np.int32)
        else:
            frames, values = blend_data.read_fcurve_keys(fcurve)
            codes = blend_data.read_fcurve_interpolation(fcurve).astype(np.int32)
        out[f"frames{axis}"], out[f"values{axis}"], out[f"codes{axis}"] = frames, values, codes
    return out


def _restore_keys(obj, record) -> None:
    for axis in range(3):
        fcurve = blend_data.ensure_fcurve(obj, "location", axis, "Object Transforms")
        blend_data.write_keys(fcurve, record[f"frames{axis}"], record[f"values{axis}"],
                              record[f"codes{axis}"].astype(np.uint8), replace=True)


def _gap_keys(frames, values) -> dict[str, np.ndarray]:
    """The keys an import would make of ``values`` (F, 3) on ``frames``: none in a gap, CONSTANT before one."""
    out = {}
    for axis in range(3):
        valid = ~np.isnan(values[:, axis])
        out[f"frames{axis}"], out[f"values{axis}"] = frames[valid], values[valid, axis]
        out[f"codes{axis}"] = blend_data.gap_interpolation(valid).astype(np.int32)
    return out


def _stale(record, info) -> bool:
    """The take was stabilised (or not) differently when it was filled: the backed-up keys are in the other
    frame."""
    return "stabilized" in record and bool(record["stabilized"]) != bool(info.stabilized)


def _forget_fill(obj) -> None:
    if schema.FILL_KEY in obj:
        del obj[schema.FILL_KEY]


def restore_gaps(coll, markers, records) -> tuple[int, int]:
    """Put back every filled marker's keys from before its first fill; returns (markers, samples removed)."""
    filled = [(obj, record) for obj, record in zip(markers, records, strict=True) if record is not None]
    info = schema.read_take_info(coll)
    if any(_stale(record, info) for _, record in filled):
        raise OrthoFaceError(f"Take '{coll.name}' was stabilised after its gaps were filled, so the keys from "
                             "before the fill are in the other frame; run Fill Gaps again instead (it starts "
                             "from the real gaps)")
    for obj, record in filled:
        _restore_keys(obj, record)
        _forget_fill(obj)
    return len(filled), sum(int(record["samples"].size) for _, record in filled)


def report_restored(operator, coll, counts: tuple[int, int]) -> None:
    n_markers, removed = counts
    if not n_markers:
        operator.report({'INFO'}, f"Take '{coll.name}' has no filled gaps to restore")
    else:
        operator.report({'INFO'}, f"Restored the keys of {n_markers} markers of '{coll.name}' from before the "
                                  f"fill ({removed} filled samples removed)")


# ----------------------------------------------------------------------------------------------------------
# The operators

class ORTHOFACE_OT_fill_gaps(OrthoFaceOperator, TakeProperty, bpy.types.Operator):
    """Key the take's missing marker samples from the rest of the face (Restore Gaps undoes it)"""
    bl_idname = "orthoface.fill_gaps"
    bl_label = "Fill Gaps"
    bl_options = {'REGISTER', 'UNDO'}

    method: EnumProperty(name="Method", items=METHOD_ITEMS, default=gapfill.DEFAULT_METHOD,
                         description="How the missing samples are predicted")
    max_gap: FloatProperty(name="Max Gap", default=0.0, min=0.0, soft_max=10.0, unit='TIME_ABSOLUTE',
                           description="Leave gaps longer than this many seconds unfilled (0: fill every gap)")
    use_model: BoolProperty(name="Learn from the Model", default=False,
                            description="Face Statistics method: learn how markers move together from the scene's "
                                        "model (Build Model) instead of from this take")
    restore: BoolProperty(name="Restore", default=False, options={'HIDDEN', 'SKIP_SAVE'},
                          description="For scripts: do what Restore Gaps does instead of filling")

    @classmethod
    def poll(cls, context):
        return take_poll(cls, context)

    def invoke(self, context, event):
        return context.window_manager.invoke_props_dialog(self)

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.prop(self, "method")
        layout.prop(self, "max_gap")
        layout.prop(self, "use_model")

    def run(self, context):
        coll = find_take(context, self.take)
        markers = required_markers(coll)
        records = [_fill_record(obj) for obj in markers]          # validated before anything is written
        if self.restore:
            return self._restore(coll, markers, records)
        return self._fill(context, coll, markers, records)

    def _restore(self, coll, markers, records):
        report_restored(self, coll, restore_gaps(coll, markers, records))
        return {'FINISHED'}

    def _fill(self, context, coll, markers, records):
        info = schema.read_take_info(coll)
        frames = take_sample_frames(coll, markers)
        if frames.size == 0:
            raise OrthoFaceError(f"Take '{coll.name}' has no frames")
        rate = take_rate(info, context.scene)
        positions = read_take_positions(coll, markers, frames)
        previous = filled_samples(markers, frames.size)
        positions[previous] = np.nan                              # a refill starts from the real gaps
        real = positions.copy()
        labels = [schema.marker_label(obj) for obj in markers]
        empty = np.isnan(positions).any(axis=2).all(axis=0)
        use = np.flatnonzero(~empty)
        if use.size == 0:
            raise OrthoFaceError(f"Take '{coll.name}' has no keyed samples to fill from")
        max_gap = max(1, int(round(self.max_gap * rate))) if self.max_gap > 0 else None
        reference = [label for label in info.reference_markers if label in labels] or None
        training = model_ops.get_model(find_model_object(context)) if self.use_model else None
        with Progress(context, "Fill Gaps", 2) as progress:
            progress.step(0, f"filling ({self.method.lower()})")
            try:
                result = gapfill.fill_gaps(positions[:, use], [labels[m] for m in use], training, self.method,
                                           reference=reference, max_gap=max_gap, rate=rate)
            except ValueError as error:
                raise OrthoFaceError(f"Cannot fill the gaps of '{coll.name}': {error}") from error
            progress.step(1, "keying the filled samples")
            return self._key(coll, markers, records, info, frames, real, positions, previous, labels, empty,
                             use, result, rate)

    def _key(self, coll, markers, records, info, frames, real, positions, previous, labels, empty, use, result,
             rate):

        now = np.zeros(previous.shape, bool)
        now[:, use] = result.filled
        positions[:, use] = result.positions
        changed = np.flatnonzero(now.any(axis=0) | previous.any(axis=0))
        stale = [record is not None and _stale(record, info) for record in records]
        self._write(markers, records, stale, frames, real, positions, now, changed, info.stabilized)
        self._report(coll, labels, empty, result)
        self._warn_long_spline_gaps(result, rate)
        return {'FINISHED'}

    @staticmethod
    def _write(markers, records, stale, frames, real, positions, now, changed, stabilized):
        """Key the changed markers in bulk. A marker whose fill went away gets its keys from before the fill back
        exactly (or, if those are stale, the keys of its real samples); a marker filled for the first time keeps
        its current keys as the backup."""
        keyed = [m for m in changed if now[:, m].any()]
        for m in changed:
            if not now[:, m].any():
                _restore_keys(markers[m], _gap_keys(frames, real[:, m]) if stale[m] else records[m])
                _forget_fill(markers[m])
        if not keyed:
            return
        backups = {}
        for m in keyed:
            if records[m] is None:
                backups[m] = _location_keys(markers[m])
            else:
                backups[m] = _gap_keys(frames, real[:, m]) if stale[m] else records[m]
        action = None
        if blend_data.LAYERED_ACTIONS and markers[0].animation_data:
            action = markers[0].animation_data.action
        objects = [markers[m] for m in keyed]
        blend_data.write_locations(objects, frames, positions[:, keyed], action=action,
                                   action_names=[obj.name for obj in objects])
        for m in keyed:
            backup = {name: value for name, value in backups[m].items() if name.startswith(("frames", "values",
                                                                                               "codes"))}
            blend_data.store_arrays(markers[m], schema.FILL_KEY, {
                "samples": np.flatnonzero(now[:, m]).astype(np.int32), "stabilized": np.array(bool(stabilized)),
                **backup})

    def _report(self, coll, labels, empty, result):
        method = {key: name for key, name, _ in METHOD_ITEMS}[result.method]
        if empty.any():
            names = ", ".join(label for label, e in zip(labels, empty, strict=True) if e)
            self.report({'WARNING'}, f"Not filled, no keys at all: {names}")
        lines = result.summary()
        total_markers = sum(1 for count in result.filled_counts.values() if count)
        self.report({'INFO'}, f"Filled {result.n_filled} samples on {total_markers} markers of '{coll.name}' "
                              f"({method})" if result.gaps else f"Take '{coll.name}' has no gaps to fill")
        for line in lines[:REPORT_LINES]:
            self.report({'INFO'}, line)
        if len(lines) > REPORT_LINES:
            self.report({'INFO'}, f"... and {len(lines) - REPORT_LINES} more markers")
        if result.unfilled:
            reasons = {}
            for span in result.unfilled:
                reasons.setdefault(span.reason, set()).add(span.label)
            for reason, names in reasons.items():
                names = sorted(names)
                shown = ", ".join(names[:6]) + (f" and {len(names) - 6} more" if len(names) > 6 else "")
                self.report({'WARNING'}, f"Left unfilled ({reason}): {shown}")


    def _warn_long_spline_gaps(self, result, rate):
        long_gaps = result.long_spline_gaps(rate)
        if not long_gaps:
            return
        longest = max(long_gaps, key=lambda gap: gap.length)
        self.report({'WARNING'}, f"Spline filled {len(long_gaps)} gap(s) longer than "
                                 f"{gapfill.SPLINE_GAP_LIMIT_S:g} s (longest {longest.length / rate:.2f} s, "
                                 f"{longest.length} frames, on '{longest.label}'): the spline is for short gaps; "
                                 f"Face Statistics is more accurate on long ones (or set Max Gap)")


class ORTHOFACE_OT_restore_gaps(OrthoFaceOperator, TakeProperty, bpy.types.Operator):
    """Remove the keys Fill Gaps added: the take's gaps come back as they were before the first fill"""
    bl_idname = "orthoface.restore_gaps"
    bl_label = "Restore Gaps"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        return take_poll(cls, context)

    def run(self, context):
        coll = find_take(context, self.take)
        markers = required_markers(coll)
        records = [_fill_record(obj) for obj in markers]          # validated before anything is written
        report_restored(self, coll, restore_gaps(coll, markers, records))
        return {'FINISHED'}


classes = (ORTHOFACE_OT_fill_gaps, ORTHOFACE_OT_restore_gaps)

register, unregister = bpy.utils.register_classes_factory(classes)
