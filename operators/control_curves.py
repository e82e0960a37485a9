"""Catmull-Rom control curves on the model's shape-key F-curves: Fit, Bake and Fix (the math is
:mod:`core.catmull_rom`).

**Fit Curves** replaces the one-key-per-frame curves of the chosen regions by a few BEZIER keys with FREE
handles that Blender evaluates exactly as a Catmull-Rom spline (uniform tangents), within a tolerance in mm of
marker displacement on every frame (the region's three curves together, through the model's basis and σ).
Before it writes, it keeps the whole shape-key action as a weights backup
(:func:`operators.backups.keep_backup`: ``"<model> Weights backup"``, fake user; *Restore Weights Backup* puts
it back), so the dense keys are never lost. The comparison baseline of propagation (the weights snapshot) moves
with the fit (:func:`core.catmull_rom.baseline_after_rewrite`): right after a fit, *Propagate Edits* finds no
edit, and an edit not yet propagated stays pending. What was fitted is recorded in ``schema.CURVES_KEY`` on the model
object (regions, tolerance, key counts, backup name, and the projection token, so a new Project Take
invalidates it).

**Bake to Per-Frame Keys** samples the fitted curves on every frame of the projection and writes dense LINEAR keys
again.

**Recalculate Handles** recomputes the handles of fitted curves from their keys (in Blender a moved FREE key drags
its own handles along, and its neighbours keep their old tangents): afterwards the curve is the Catmull-Rom spline
through the keys as they now are, changed only from two keys before a moved key to two keys after.

Propagation (:mod:`operators.propagation`, live mode and Propagate Edits alike) uses these:
:func:`fitted_regions` says which regions hold control keys; :func:`write_control_keys` writes a fitted region's
propagated values as control keys (refitting only the span that changed, in O(span), every key outside it kept
as it is) instead of a dense patch; the full path calls :func:`fix_control_curves` before reading the curves (the
incremental path fixes the handles of the keys it finds moved, :mod:`operators.propagation`).
"""

from __future__ import annotations

from dataclasses import dataclass

import bpy
import numpy as np
from bpy.props import EnumProperty, FloatProperty

from .. import schema
from ..core import catmull_rom, storage
from . import backups, blend_data, model_data, playback
from .base import ModelError, ModelProperty, OrthoFaceOperator, find_model_object, projected_model_poll
from .progress import Progress

PARAMETERISATION = catmull_rom.DEFAULT_PARAMETERISATION


# ----------------------------------------------------------------------------------------------------------
# What is fitted



def curve_record(obj) -> dict:
    """What Fit Curves recorded on model object ``obj`` for its current projection ({} if nothing)."""
    record = obj.get(schema.CURVES_KEY)
    if record is None or str(record.get("projection_token", "")) != str(obj.get(schema.PROJECTION_TOKEN_KEY, "")):
        return {}
    return {"regions": [str(r) for r in record.get("regions", [])], "tolerance": float(record.get("tolerance", 0)),
            "dense_keys": int(record.get("dense_keys", 0)), "control_keys": int(record.get("control_keys", 0)),
            "backup": str(record.get("backup", "")),
            # Records written before the bound existed: the live refit uses the default bound.
            "naturalness": float(record.get("naturalness", catmull_rom.NATURALNESS_DISTANCE))}


def fitted_regions(obj) -> list[str]:
    """Regions of model object ``obj`` whose curves hold control keys (Fit Curves, not baked since)."""
    return curve_record(obj).get("regions", [])


def _write_record(obj, **fields) -> None:
    record = curve_record(obj) or {"regions": [], "tolerance": 0.0, "dense_keys": 0, "control_keys": 0,
                                   "backup": "", "naturalness": catmull_rom.NATURALNESS_DISTANCE}
    record.update(fields)
    record["projection_token"] = str(obj.get(schema.PROJECTION_TOKEN_KEY, ""))
    obj[schema.CURVES_KEY] = record


def key_count(key, names) -> int:
    total = 0
    for name in names:
        fcurve = blend_data.find_fcurve(key, blend_data.shape_key_data_path(name))
        total += len(fcurve.keyframe_points) if fcurve is not None else 0
    return total


@dataclass
class CurvesContext:
    """A projected model object read for a curve operation (nothing written yet)."""

    obj: object
    model: object
    key: object
    frames: np.ndarray            # (F,) sample frames of the projection
    valid: np.ndarray             # (F,) frames without gaps
    snapshot: np.ndarray          # (F, K) weights baseline of propagation
    values: np.ndarray            # (F, K) the curves' current values (slider units)
    weights: np.ndarray           # (F, K) the same as weights


def read_curves_context(context, model_name: str) -> CurvesContext:
    obj = find_model_object(context, model_name)
    model = model_data.get_model(obj)
    if not model_data.has_projection(obj):
        raise ModelError(f"Model '{obj.name}' has no projected take: run Project Take first")
    key = model_data.model_key(obj)
    playback.check_editable(obj, key, model.names)     # fitting rewrites keys: only keys that are what plays
    if key.animation_data is None or key.animation_data.action is None:
        raise ModelError(f"Model '{obj.name}' has no shape-key animation: run Project Take first")
    snapshot = model_data.checked_stored(obj, schema.SNAPSHOT_KEY, storage.check_snapshot, model)
    if snapshot is None:
        raise ModelError(f"Model '{obj.name}' has no weights snapshot: run Project Take again")
    missing = [n for n in model.names if blend_data.find_fcurve(key, blend_data.shape_key_data_path(n)) is None]
    if missing:
        raise ModelError(f"Model '{obj.name}' lost the F-curves of {', '.join(missing)}: run Project Take again")
    frames, valid = snapshot["frames"], snapshot["valid"].astype(bool)
    values = blend_data.read_shape_key_values(key, model.names, frames)
    playback.check_finite(values[valid], model.names, frames[valid], what=f"The weights of '{obj.name}': ")
    return CurvesContext(obj, model, key, frames, valid, snapshot["weights"], values, model.values_to_weights(values))


def _store_baseline(ctx: CurvesContext, columns: np.ndarray) -> None:
    """Move propagation's baseline of ``columns`` with the rewrite we just made (read back as propagation
    reads the curves, so an unedited frame compares equal)."""
    after = ctx.model.values_to_weights(blend_data.read_shape_key_values(ctx.key, ctx.model.names, ctx.frames))
    baseline = ctx.snapshot.copy()
    rows = np.flatnonzero(ctx.valid)
    block = np.ix_(rows, columns)
    baseline[block] = catmull_rom.baseline_after_rewrite(ctx.snapshot[block], ctx.weights[block], after[block])
    blend_data.store_arrays(ctx.obj, schema.SNAPSHOT_KEY, {"frames": ctx.frames, "valid": ctx.valid,
                                                          "weights": baseline})


def _columns(model, regions) -> np.ndarray:
    return np.concatenate([model.region_components[r] for r in regions]) if regions else np.zeros(0, dtype=int)


def selected_regions(model, key) -> list[str]:
    """Regions with a selected shape-key F-curve (the Graph Editor's channel selection)."""
    out = []
    for region in model.region_names:
        for c in model.region_components[region]:
            fcurve = blend_data.find_fcurve(key, blend_data.shape_key_data_path(model.names[c]))
            if fcurve is not None and fcurve.select:
                out.append(region)
                break
    return out


# ----------------------------------------------------------------------------------------------------------
# Fit

@dataclass
class FitPlan:
    ctx: CurvesContext
    regions: list
    fits: dict                    # region -> core.catmull_rom.RegionFit
    dense_keys: int
    marker_errors: dict           # region -> largest marker displacement (mm) of its fit
    naturalness: float            # the naturalness bound fitted with (0: none)

    @property
    def control_keys(self) -> int:
        return sum(fit.n_keys for fit in self.fits.values())


def plan_fit(context, model_name: str, tolerance: float, regions: str = 'ALL',
             naturalness: float = catmull_rom.NATURALNESS_DISTANCE) -> FitPlan:
    """Fit control keys to the chosen regions' current curves (``naturalness``: the bound of
    :func:`core.catmull_rom.naturalness_metric`, 0 for none); changes nothing. Raises ModelError."""
    ctx = read_curves_context(context, model_name)
    model = ctx.model
    chosen = model.region_names if regions == 'ALL' else selected_regions(model, ctx.key)
    if not chosen:
        raise ModelError("No region selected: select a region's shape-key channels in the Graph Editor, or fit "
                         "all regions")
    if not ctx.valid.any():
        raise ModelError(f"Model '{ctx.obj.name}' has no frame without gaps to fit")
    frames = ctx.frames[ctx.valid]
    values = ctx.values[ctx.valid]
    if not np.isfinite(values).all():
        raise ModelError("Some shape-key curves have no value on some frames: run Project Take again")
    fits, marker_errors = {}, {}
    with Progress(context, "Fit Curves", len(chosen)) as progress:
        for i, region in enumerate(chosen):
            progress.step(i, region)
            comps, metric = catmull_rom.region_fit_metric(model, region, tolerance, naturalness or None)
            try:
                fits[region] = fit = catmull_rom.fit_region(frames, values[:, comps], metric, tolerance,
                                                            parameterisation=PARAMETERISATION)
            except ValueError as error:
                raise ModelError(f"Cannot fit the {region} curves: {error}") from error
            # The fit's own max_error counts the naturalness pseudo-markers too: the markers' alone, for the report.
            fitted = np.column_stack([catmull_rom.evaluate(curve.key_frames, curve.key_values, frames, PARAMETERISATION)
                                      for curve in fit.curves])
            marker_errors[region] = float(catmull_rom.marker_error(
                fitted - values[:, comps], catmull_rom.region_fit_metric(model, region, tolerance, None)[1]).max())
    dense = key_count(ctx.key, [model.names[c] for c in _columns(model, chosen)])
    return FitPlan(ctx, chosen, fits, dense, marker_errors, float(naturalness))


def write_fit(plan: FitPlan, tolerance: float) -> str:
    """Back up the action, write the control keys, move the baseline, record the fit; returns the backup's name."""
    ctx, model = plan.ctx, plan.ctx.model
    backup = backups.keep_backup(ctx.obj, "before Fit Curves")
    for region, fit in plan.fits.items():
        for c, curve in zip(model.region_components[region], fit.curves, strict=True):
            write_curve(ctx.key, model.names[c], curve.key_frames, curve.key_values)
    _store_baseline(ctx, _columns(model, plan.regions))
    regions = sorted(set(fitted_regions(ctx.obj)) | set(plan.regions), key=model.region_names.index)
    columns = _columns(model, regions)
    # Dense: what Bake to Per-Frame Keys gives back (one key per frame without a gap on every fitted curve).
    _write_record(ctx.obj, regions=regions, tolerance=float(tolerance), naturalness=plan.naturalness,
                  backup=backup or "",
                  dense_keys=int(columns.size * ctx.valid.sum()),
                  control_keys=key_count(ctx.key, [model.names[c] for c in columns]))
    return backup or ""


def write_curve(key, name: str, key_frames, key_values) -> None:
    """One shape key's curve as control keys: BEZIER, FREE handles of the Catmull-Rom spline."""
    left, right = catmull_rom.bezier_handles(key_frames, key_values, PARAMETERISATION)
    fcurve = blend_data.find_fcurve(key, blend_data.shape_key_data_path(name))
    blend_data.write_bezier_keys(fcurve, key_frames, key_values, left, right)
    model_data.widen_sliders(key, [name], np.asarray(key_values, np.float64)[:, None])


class ORTHOFACE_OT_fit_curves(OrthoFaceOperator, ModelProperty, bpy.types.Operator):
    """Replace the per-frame keys by a few smooth control keys, within a tolerance in mm"""
    bl_idname = "orthoface.fit_curves"
    bl_label = "Fit Curves"
    bl_options = {'REGISTER', 'UNDO'}

    tolerance: FloatProperty(name="Tolerance (mm)", default=0.5, min=0.01, max=20.0,
                             description="Largest marker displacement, in mm, the control keys may cost on any "
                                         "frame")
    regions: EnumProperty(name="Regions", default='ALL', items=[
        ('ALL', "All", "Fit every region's curves"),
        ('SELECTED', "Selected", "Fit the regions with a selected shape-key channel in the Graph Editor")],
        description="Which regions' curves to fit")
    naturalness: FloatProperty(name="Naturalness Bound", default=catmull_rom.NATURALNESS_DISTANCE, min=0.0,
                               max=100.0, description="The most the control keys may change a frame's "
                               "naturalness (the distance live mode warns by) through one region's curves. 0: no "
                               "bound, fewer keys, but on a face whose regions move in lockstep frames can leave "
                               "the training motion")

    @classmethod
    def poll(cls, context):
        return projected_model_poll(cls, context)

    def run(self, context):
        plan = plan_fit(context, self.model, self.tolerance, self.regions, self.naturalness)
        refitted = [r for r in plan.regions if r in fitted_regions(plan.ctx.obj)]
        backup = write_fit(plan, self.tolerance)
        if refitted:
            self.report({'WARNING'}, f"{', '.join(refitted)} already held control keys: fitted again as they are, "
                                     f"so the two fits' errors can add up (Bake to Per-Frame Keys or Restore Weights "
                                     f"Backup first to fit the dense keys)")
        short = [r for r, fit in plan.fits.items() if not fit.within_tolerance]
        if short:
            self.report({'WARNING'}, f"{', '.join(short)}: float32 keys cannot hold the curves within the "
                                     f"tolerance; every sample keyed where it could not")
        worst = max(plan.marker_errors.values())
        ratio = plan.dense_keys / max(plan.control_keys, 1)
        self.report({'INFO'}, f"Fitted {len(plan.regions)} region(s) of '{plan.ctx.obj.name}': {plan.dense_keys:,} "
                              f"keys -> {plan.control_keys:,} ({ratio:.1f}x fewer), largest marker error "
                              f"{worst:.3f} mm (tolerance {self.tolerance:g} mm). "
                              f"{backups.kept_message(backup)}")
        return {'FINISHED'}


# ----------------------------------------------------------------------------------------------------------
# Bake

class ORTHOFACE_OT_bake_curves(OrthoFaceOperator, ModelProperty, bpy.types.Operator):
    """Turn the control curves back into one key per frame, with the curves' own values"""
    bl_idname = "orthoface.bake_curves"
    bl_label = "Bake to Per-Frame Keys"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        return projected_model_poll(cls, context)

    def run(self, context):
        ctx = read_curves_context(context, self.model)
        model = ctx.model
        columns = _columns(model, model.region_names)
        before = key_count(ctx.key, model.names)
        frames, values = ctx.frames[ctx.valid], ctx.values[ctx.valid]
        for c in columns:
            fcurve = blend_data.find_fcurve(ctx.key, blend_data.shape_key_data_path(model.names[c]))
            blend_data.write_keys(fcurve, frames, values[:, c], "LINEAR")
        _store_baseline(ctx, columns)
        _write_record(ctx.obj, regions=[], control_keys=0, dense_keys=0)
        self.report({'INFO'}, f"Baked the curves of '{ctx.obj.name}': {before:,} keys -> "
                              f"{columns.size * frames.size:,}, one per frame")
        return {'FINISHED'}


# ----------------------------------------------------------------------------------------------------------
# Fix (local control)

def fix_control_curves(obj, regions=None) -> dict:
    """Recompute the handles of ``obj``'s fitted curves (``regions``: default all fitted) from their keys, so
    each is again the Catmull-Rom spline through its keys. Returns {shape key name: number of keys whose
    handles changed} for the curves that changed. Only handles are written, in bulk."""
    model = model_data.get_model(obj)
    key = model_data.model_key(obj)
    changed = {}
    for region in (fitted_regions(obj) if regions is None else regions):
        for c in model.region_components[region]:
            fcurve = blend_data.find_fcurve(key, blend_data.shape_key_data_path(model.names[c]))
            if fcurve is None or len(fcurve.keyframe_points) < 2:
                continue
            key_frames, key_values = blend_data.read_fcurve_keys(fcurve)
            if np.any(np.diff(key_frames) <= 0):
                blend_data.sort_keys(fcurve)              # a key dragged past another: sort first
                key_frames, key_values = blend_data.read_fcurve_keys(fcurve)
                if np.any(np.diff(key_frames) <= 0):
                    raise ModelError(f"Curve '{model.names[c]}' has two keys on frame "
                                     f"{key_frames[np.flatnonzero(np.diff(key_frames) <= 0)[0]]:g}: remove one")
            left, right = blend_data.read_fcurve_handles(fcurve)
            stale, new_left, new_right = catmull_rom.handles_to_fix(key_frames, key_values, left, right,
                                                                    PARAMETERISATION)
            free = blend_data.handle_type_code("FREE")
            types = blend_data.read_fcurve_handle_types(fcurve)
            not_free = np.flatnonzero((types[0] != free) | (types[1] != free))
            stale = np.union1d(stale, not_free)        # e.g. set to Auto: Blender would recalculate them
            if stale.size:
                blend_data.set_free_handles(fcurve)
                blend_data.set_fcurve_handles(fcurve, new_left, new_right)
                changed[model.names[c]] = int(stale.size)
    return changed


class ORTHOFACE_OT_fix_curves(OrthoFaceOperator, ModelProperty, bpy.types.Operator):
    """Recalculate the handles of moved control keys, so the curve is smooth through its keys again"""
    bl_idname = "orthoface.fix_curves"
    bl_label = "Recalculate Handles"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        return projected_model_poll(cls, context)

    def run(self, context):
        obj = read_curves_context(context, self.model).obj
        if not fitted_regions(obj):
            raise ModelError(f"Model '{obj.name}' has no fitted curves: run Fit Curves first")
        changed = fix_control_curves(obj)
        if not changed:
            self.report({'INFO'}, f"The control curves of '{obj.name}' are already Catmull-Rom splines")
        else:
            self.report({'INFO'}, f"Recomputed the handles of {sum(changed.values())} key(s) on "
                                  f"{', '.join(sorted(changed))}")
        return {'FINISHED'}


# ----------------------------------------------------------------------------------------------------------
# Propagation into fitted regions

def write_control_keys(obj, region: str, frames, values, start: float, end: float, tolerance: float | None = None,
                       shapes=None):
    """Write new ``values`` (F, C) at ``frames`` of fitted ``region``, changed only between frames ``start`` and
    ``end``, as control keys: keys outside the span stay exactly as they are (interpolation, handle types and
    all), the span is refitted within ``tolerance`` mm (default: the fit's) in O(span)
    (:func:`core.catmull_rom.refit_span`), and only the keys that differ are written
    (:func:`operators.blend_data.key_memory.splice_control_keys`). ``shapes``: the region's curves' key shapes as
    read this update (default: read now). Returns the region's :class:`core.catmull_rom.RegionFit` and, per curve,
    the frames ``(low, high)`` outside which it plays as before. For propagation writing into a fitted region; the
    caller stores its snapshot from the curves read back afterwards."""
    model = model_data.get_model(obj)
    key = model_data.model_key(obj)
    record = curve_record(obj)
    tolerance = float(tolerance or record.get("tolerance") or 0.5)
    bound = record.get("naturalness", catmull_rom.NATURALNESS_DISTANCE)
    comps, metric = catmull_rom.region_fit_metric(model, region, tolerance, bound or None)
    frames = np.asarray(frames, np.float64)
    span = slice(int(np.searchsorted(frames, start, side="left")), int(np.searchsorted(frames, end, side="right")))
    names = [model.names[c] for c in comps]
    model_data.check_displayable(np.asarray(values)[span], names, frames[span])
    fcurves = [blend_data.find_fcurve(key, blend_data.shape_key_data_path(name)) for name in names]
    if shapes is None:
        shapes = [_key_shape(fcurve) for fcurve in fcurves]
    curves = [catmull_rom.ControlCurve(shape[0][:, 0].copy(), shape[0][:, 1].copy()) for shape in shapes]
    fit = catmull_rom.refit_span(frames, values, curves, start, end, metric, tolerance,
                                 parameterisation=PARAMETERISATION)
    spans = []
    for name, fcurve, shape, curve in zip(names, fcurves, shapes, fit.curves, strict=True):
        spans.append(blend_data.key_memory.splice_control_keys(fcurve, shape, curve.key_frames, curve.key_values,
                                                                PARAMETERISATION))
        low, high = np.searchsorted(curve.key_frames, spans[-1])
        model_data.widen_sliders(key, [name], np.asarray(curve.key_values[low:high + 1], np.float64)[:, None])
    return fit, spans


def _key_shape(fcurve):
    view = blend_data.key_memory.records(fcurve)
    return blend_data.read_key_shape(fcurve) if view is None else blend_data.key_memory.key_shape(view)


classes = (
    ORTHOFACE_OT_fit_curves,
    ORTHOFACE_OT_bake_curves,
    ORTHOFACE_OT_fix_curves,
)

register, unregister = bpy.utils.register_classes_factory(classes)
