"""The blendshape face model in Blender: build it from a take and project takes onto it (baking it back to markers:
:mod:`operators.bake`).

Conventions
-----------
**Model object.** A mesh object with one vertex per modelled marker (``model.model_labels`` order) at the model's
mean, triangulated by a Delaunay skin of the frontal projection, and shape keys ``Basis`` + one per component,
named exactly ``model.names`` (``"region.k"``). Key ``k`` holds ``mean + σ_k · basis_k``.

**Weight ↔ value.** A shape-key value is the component's weight divided by σ_k (its standard deviation in the
training take): slider 1.0 is one standard deviation. ``OrthoBlendshapeModel.weights_to_values`` /
``values_to_weights`` are the one place that converts.
Sliders span at least ±5 σ (wider, up to Blender's ±10 limit, when a projected take needs it).

**Model storage.** ``model.to_dict()`` is stored as plain arrays in the object's ID property
``orthoface_model`` (:mod:`core.codec`, through ``blend_data.store_arrays``; never pickle), with a fresh build
token and the take's name (the keys are :mod:`schema`'s). Decoded models are cached in memory keyed by
``(obj.session_uid, token)`` (:func:`get_model`). A rebuild in place removes every OrthoFace property first.

**Projection and residuals** (the numpy side is :mod:`core.planning`). ``project_take`` keys every shape key
on every sample frame of the take (Key datablock action, data path ``key_blocks["<name>"].value``, F-curve
groups named by region) and stores in ``orthoface_projection``: the sample ``frames``, the per-frame
``residual`` (F, Mm, 3) = original − reconstruct(weights as written, float32-rounded) (on a frame with a gap,
which gets no keys: the original markers, NaN where missing, and ``valid`` False), the take's markers the model
does not use (``extra``, e.g. the reference markers) and the take's axes/rate. Bake Markers (:mod:`operators.bake`)
samples the shape-key F-curves, converts values to weights and writes ``reconstruct(weights) + residual``
(:func:`core.planning.reconstruct_take`): unedited weights give back the original take, edits move only what
the weights move.
"""

import uuid
from dataclasses import dataclass, field

import bpy
import numpy as np
from bpy.app.handlers import persistent
from bpy.props import StringProperty

from .. import props, schema
from ..core import axes, planning, skin, sliders, validation
from ..core.labels import label_list, unique_labels
from ..core.model import OrthoBlendshapeModel, component_region, markers_needed, too_few_markers
from . import backups, blend_data, provenance
from . import regions as regions_ops
from .base import (
    ModelError,
    ModelProperty,
    OrthoFaceError,
    OrthoFaceOperator,
    TakeProperty,
    find_model_object,
    find_take,
    model_poll,
    take_poll,
)

# The model-data lookups live in model_data (the hub every model operator imports); re-exported here for the
# callers that reach them as ``model_ops.get_model`` and friends (``component_region`` is core.model's).
from .model_data import (  # noqa: F401
    check_displayable,
    checked_stored,
    damaged,
    forget_all_models,
    forget_model,
    get_model,
    has_projection,
    load_stored,
    model_key,
    remember_model,
    slider_ranges,
    widen_sliders,
)
from .progress import Progress
from .take_data import (
    read_take_positions,
    take_markers,
    take_rate,
    take_sample_frames,
)

# ----------------------------------------------------------------------------------------------------------
# Build

@dataclass
class BuildPlan:
    """A fitted model and what the build reports, before anything is written."""

    take: object                  # the take collection
    markers: list
    labels: list
    model: OrthoBlendshapeModel
    n_gaps: int                   # gap frames skipped by the fit
    n_frames: int
    unassigned: list = field(default_factory=list)    # labels in no region (not modelled)


def plan_build(context, take_name: str, leaf: int, mid: int, root: int, skip_gaps: bool) -> BuildPlan:
    """Read and validate everything a build needs and fit the model; changes nothing. Raises ModelError."""
    coll = find_take(context, take_name)
    markers, by_region, unassigned = regions_ops.take_regions(coll)
    if not markers:
        raise ModelError(f"Take '{coll.name}' has no marker empties")
    if not by_region:
        raise ModelError(f"No marker of take '{coll.name}' is assigned to a region: run Auto Assign Regions or "
                         f"assign the markers by hand")
    too_few = too_few_markers(by_region, leaf)
    if too_few:
        listed = ", ".join(f"{region} ({n} marker{'s' if n != 1 else ''})" for region, n in too_few.items())
        raise ModelError(f"Too few markers for {leaf} components per region in: {listed} (a region needs at "
                         f"least {markers_needed(leaf)}); assign more markers or lower Per Region")
    labels = [schema.marker_label(obj) for obj in markers]
    frames = take_sample_frames(coll, markers)
    if frames.size == 0:
        raise ModelError(f"Take '{coll.name}' has no frames")
    positions = read_take_positions(coll, markers, frames)
    modelled = [labels.index(label) for members in by_region.values() for label in members]
    unseen = validation.never_seen(positions, labels, modelled)
    if unseen:
        raise ModelError(f"Marker(s) {label_list(unseen)} of take '{coll.name}' have no sample in any frame: "
                         f"take them out of their region (Regions panel: None) or fill them, then build again")
    fit = planning.fit_frames(positions, modelled)
    n_gaps = fit.n_gaps
    if n_gaps and not skip_gaps:
        raise ModelError(f"Take '{coll.name}' has gaps (missing markers) in {n_gaps} of {frames.size} frames, "
                         f"first at frame {frames[fit.first_gap]:g}; fill them or enable Skip Gap Frames")
    fit_positions = positions[fit.use] if n_gaps else positions
    take_starts = fit.take_starts
    if fit_positions.shape[0] < 2:
        raise ModelError(f"Take '{coll.name}' has {fit_positions.shape[0]} frame(s) without gaps; a model needs "
                         f"at least 2")
    try:
        model = OrthoBlendshapeModel.fit(fit_positions, labels, by_region, leaf_components=leaf,
                                         mid_components=mid, root_components=root, take_starts=take_starts,
                                         rate=take_rate(schema.read_take_info(coll), context.scene))
    except ValueError as error:
        raise ModelError(f"Cannot fit a model to '{coll.name}': {error}") from error
    sliders.orient(model, axes.BLENDER_UP, axes.BLENDER_FORWARD)    # positive = open, raise, ... (core.sliders)
    return BuildPlan(take=coll, markers=markers, labels=labels, model=model, n_gaps=n_gaps,
                     n_frames=int(frames.size), unassigned=unassigned)


def write_model_object(context, name: str, model: OrthoBlendshapeModel, take, parent=None):
    """Create (or rebuild in place) the model object ``name`` for ``model``. Returns the object."""
    points = model.mean.reshape(-1, 3)
    triangles = skin.frontal_triangles(points, model.model_labels, axes.BLENDER_UP, axes.BLENDER_FORWARD)
    mesh = bpy.data.meshes.new(name)
    blend_data.set_mesh_geometry(mesh, points, triangles)
    obj = bpy.data.objects.get(name)
    if obj is not None and schema.is_model_object(obj):
        old_mesh = obj.data
        old_key = model_key(obj)
        old_action = old_key.animation_data.action if old_key is not None and old_key.animation_data else None
        obj.data = mesh
        if old_action is not None and old_action.users <= 1:
            bpy.data.actions.remove(old_action)
        if old_mesh.users == 0:
            bpy.data.meshes.remove(old_mesh)
        forget_model(obj)
        schema.clear_model_data(obj)        # what the last build, projection and bake stored
        mesh.name = name
    else:
        obj = bpy.data.objects.new(name, mesh)
        context.scene.collection.objects.link(obj)
    coordinates = model.mean[None] + model.standard_deviations[:, None] * model.basis
    blend_data.add_shape_keys(obj, model.names, coordinates.reshape(len(model.names), -1, 3),
                              slider_min=-planning.SLIDER_RANGE, slider_max=planning.SLIDER_RANGE)
    blend_data.store_arrays(obj, schema.MODEL_KEY, model.to_dict())
    obj[schema.TOKEN_KEY] = uuid.uuid4().hex
    schema.model_ref(obj)                   # its identity: kept by rebuilds and renames
    obj[schema.MODEL_TAKE_KEY] = take.name
    if parent is not None:
        obj.parent = parent
        obj.matrix_parent_inverse.identity()
    remember_model(obj, str(obj[schema.TOKEN_KEY]), model)
    settings = getattr(context.scene, "orthoface", None)
    if settings is not None:
        settings.model = obj
    return obj


def _variance_text(model) -> str:
    return ", ".join(f"{node} {100 * model.variance_retained[node]:.0f}%" for node in model.hierarchy.internal)


class ORTHOFACE_OT_build_model(OrthoFaceOperator, TakeProperty, props.BuildOptions, bpy.types.Operator):
    """Fit the blendshape model to the take: a few sliders (shape keys) for each face region"""
    bl_idname = "orthoface.build_model"
    bl_label = "Build Model"
    bl_options = {'REGISTER', 'UNDO'}

    name: StringProperty(name="Model Name", default="",
                         description="Name of the model object (empty: '<take> Model'); an existing model of "
                                     "that name is rebuilt in place")
    # leaf/mid/root_components and skip_gaps: from props.BuildOptions

    @classmethod
    def poll(cls, context):
        return take_poll(cls, context)

    def invoke(self, context, event):
        try:
            name = self.name or f"{find_take(context, self.take).name} Model"
        except OrthoFaceError:
            return self.execute(context)           # execute reports why
        existing = bpy.data.objects.get(name)
        return backups.confirm_replacing(self, context, event, existing if schema.is_model_object(existing)
                                         else None, "Build Model")

    def run(self, context):
        with Progress(context, "Build Model", 2) as progress:
            progress.step(0, "fitting the regions")
            plan = plan_build(context, self.take, self.leaf_components, self.mid_components,
                              self.root_components, self.skip_gaps)
            progress.step(1, "writing the model object")
            return self._write(context, plan)

    def _write(self, context, plan: BuildPlan):
        take = plan.take
        name = self.name or f"{take.name} Model"
        existing = bpy.data.objects.get(name)
        if existing is not None and not schema.is_model_object(existing):
            raise ModelError(f"Object '{name}' exists and is not an OrthoFace model; choose another name")
        model = plan.model
        parent = plan.markers[0].parent
        kept = backups.keep_backup(existing, "before Build Model") if schema.is_model_object(existing) else None
        obj = write_model_object(context, name, model, take, parent=parent)
        if kept:
            self.report({'INFO'}, backups.kept_message(kept))
        if plan.n_gaps:
            self.report({'WARNING'}, f"Skipped {plan.n_gaps} of {plan.n_frames} frames with gaps")
        if plan.unassigned:
            self.report({'INFO'}, f"{len(plan.unassigned)} marker(s) in no region are not modelled")
        self.report({'INFO'}, f"Built '{obj.name}': {len(model.names)} blendshapes over "
                              f"{len(model.model_labels)} markers in {len(model.regions)} regions from "
                              f"{model.n_frames_fit} frames; variance kept {_variance_text(model)}")
        return {'FINISHED'}


# ----------------------------------------------------------------------------------------------------------
# Project

@dataclass
class ProjectionPlan:
    """A take projected onto a model object's model, before anything is written."""

    obj: object                   # the model object
    model: OrthoBlendshapeModel
    key: object                   # its Key datablock
    take: object                  # the take collection
    frames: np.ndarray            # (F,) the take's sample frames
    projection: planning.Projection


def plan_projection(context, take_name: str, model_name: str) -> ProjectionPlan:
    """Read the take, project it onto the model (:func:`core.planning.plan_projection`); changes nothing.
    Raises ModelError."""
    obj = find_model_object(context, model_name)
    model = get_model(obj)
    key = model_key(obj)
    missing_keys = [name for name in model.names if key is None or key.key_blocks.get(name) is None]
    if missing_keys:
        raise ModelError(f"Model '{obj.name}' lost shape keys {', '.join(missing_keys)}; rebuild it")
    coll = find_take(context, take_name)
    markers = take_markers(coll)
    labels = [schema.marker_label(marker) for marker in markers]
    try:
        unique_labels(labels, f"take '{coll.name}'")
    except ValueError as error:
        raise ModelError(f"Cannot project: {error} (a marker linked into the take twice? Unlink the copy: "
                         f"Object > Collection > Remove from Collection)") from error
    missing = [label for label in model.model_labels if label not in labels]
    if missing:
        raise ModelError(f"Take '{coll.name}' lacks {len(missing)} marker(s) the model '{obj.name}' needs: "
                         f"{', '.join(missing)}")
    frames = take_sample_frames(coll, markers)
    if frames.size == 0:
        raise ModelError(f"Take '{coll.name}' has no frames")
    projection = planning.plan_projection(model, read_take_positions(coll, markers, frames), labels)
    if not projection.valid.any():
        raise ModelError(f"Every frame of '{coll.name}' has a gap in the model's markers: nothing to project")
    return ProjectionPlan(obj=obj, model=model, key=key, take=coll, frames=frames, projection=projection)


def write_projection(plan: ProjectionPlan) -> None:
    obj, model, key, coll, projection = plan.obj, plan.model, plan.key, plan.take, plan.projection
    frames, values, valid = plan.frames, projection.values, projection.valid
    paths = [blend_data.shape_key_data_path(name) for name in model.names]
    blend_data.remove_fcurves(key, paths)
    blend_data.write_shape_key_values(key, model.names, frames, values,
                                      [component_region(name) for name in model.names],
                                      action_name=f"{obj.name} Weights")
    spans = np.array([planning.slider_span(values[:, k]) for k in range(len(model.names))])
    blend_data.set_key_block_ranges(key, model.names, -spans, spans)
    info = schema.read_take_info(coll)
    blend_data.store_arrays(obj, schema.PROJECTION_KEY, {
        "frames": frames,
        # float32: residuals are millimetres (and gap frames' markers metres), far inside float32's precision
        # for the 1e-6 m round trip, at half the .blend size.
        "residual": projection.residual.astype(np.float32),
        "valid": valid,
        "labels": np.array(projection.labels, dtype=str),
        "extra_labels": np.array(projection.extra_labels or [""], dtype=str)[:len(projection.extra_labels)],
        "extra": projection.extra.astype(np.float32),
        "rate": np.array(take_rate(info, bpy.context.scene)),
        "first_frame": np.array(info.first_frame),
        "frame_step": np.array(info.frame_step),
        "scale": np.array(info.scale),
        "up_axis": np.array(info.up_axis),
    })
    blend_data.store_arrays(obj, schema.SNAPSHOT_KEY, {
        "frames": frames, "valid": valid, "weights": np.where(valid[:, None], projection.written, 0.0)})
    obj[schema.PROJECTION_TOKEN_KEY] = str(obj[schema.TOKEN_KEY])
    obj[schema.PROJECTION_TAKE_KEY] = coll.name
    obj[schema.PROJECTION_TAKE_ID_KEY] = schema.take_ref(coll)     # found again after a rename
    provenance.record_projection(obj, coll)



class ORTHOFACE_OT_project_take(OrthoFaceOperator, TakeProperty, ModelProperty, bpy.types.Operator):
    """Key the model's sliders on every frame of the take, so the curves can be edited"""
    bl_idname = "orthoface.project_take"
    bl_label = "Project Take"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        return take_poll(cls, context) and model_poll(cls, context)

    def invoke(self, context, event):
        try:
            obj = find_model_object(context, self.model)
        except OrthoFaceError:
            return self.execute(context)
        return backups.confirm_replacing(self, context, event, obj, "Project Take")

    def run(self, context):
        with Progress(context, "Project Take", 3) as progress:
            progress.step(0, "projecting")
            plan = plan_projection(context, self.take, self.model)
            progress.step(1, "keeping a backup")
            kept = backups.keep_backup(plan.obj, "before Project Take")
            progress.step(2, "keying the weights")
            write_projection(plan)
        if schema.EDITED_KEY in plan.obj:
            del plan.obj[schema.EDITED_KEY]
        if kept:
            self.report({'INFO'}, backups.kept_message(kept))
        projection = plan.projection
        if projection.n_gaps:
            self.report({'WARNING'}, f"{projection.n_gaps} frame(s) with gaps got no keys (they stay gaps when "
                                     f"baked)")
        if projection.n_clamped:
            self.report({'WARNING'}, f"{projection.n_clamped} weight(s) reach past Blender's "
                                     f"±{planning.BLENDER_SLIDER_LIMIT:g} σ slider limit: keyed at the limit (as "
                                     f"the viewport shows them); their residual keeps the rest, so baking still "
                                     f"gives the take back")
        self.report({'INFO'}, f"Projected '{plan.take.name}' onto '{plan.obj.name}': "
                              f"{len(plan.model.names)} F-curves x {int(projection.valid.sum())} frames")
        return {'FINISHED'}


classes = (
    ORTHOFACE_OT_build_model,
    ORTHOFACE_OT_project_take,
)

_register_classes, _unregister_classes = bpy.utils.register_classes_factory(classes)


@persistent
def _forget_all_models(*_args):
    """load_post: a loaded file's models are decoded (and checked) afresh, never taken from the last file's."""
    forget_all_models()


def register():
    _register_classes()
    bpy.app.handlers.load_post.append(_forget_all_models)


def unregister():
    _unregister_classes()
    if _forget_all_models in bpy.app.handlers.load_post:
        bpy.app.handlers.load_post.remove(_forget_all_models)
    forget_all_models()
