"""The blendshape face model in Blender: build it from a take, project takes onto it, bake it back to markers.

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
does not use (``extra``, e.g. the reference markers) and the take's axes/rate. ``bake_markers`` samples the
shape-key F-curves, converts values to weights and writes ``reconstruct(weights) + residual``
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
from ..core import axes, mocap, planning, skin, storage, validation
from ..core.labels import label_list, unique_labels
from ..core.model import OrthoBlendshapeModel
from . import backups, blend_data, playback, provenance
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
    object_mode_poll,
    projected_model_poll,
    take_poll,
)
from .take_data import (
    ImportPlan,
    build_take,
    read_take_positions,
    take_head,
    take_markers,
    take_rate,
    take_sample_frames,
)

_CACHE: dict[int, tuple[str, OrthoBlendshapeModel]] = {}


# ----------------------------------------------------------------------------------------------------------
# Model objects, storage and cache

def damaged(obj, error) -> ModelError:
    """The one message for damaged stored data, whatever the damage (named after it)."""
    detail = str(error).removeprefix("stored model is damaged: ")
    return ModelError(f"'{obj.name}': the stored model is damaged: rebuild it ({detail})")


def load_stored(obj, key: str) -> dict | None:
    """The arrays stored under ``obj[key]`` (None if absent); damaged data is a ModelError naming it."""
    try:
        return blend_data.load_arrays(obj, key)
    except ValueError as error:
        raise damaged(obj, f"{key}: {error}") from error


def get_model(obj) -> OrthoBlendshapeModel:
    """The fitted model stored in ``obj``, decoded once and cached by session UID and build token."""
    token = str(obj.get(schema.TOKEN_KEY, ""))
    cached = _CACHE.get(obj.session_uid)
    if cached is not None and cached[0] == token:
        return cached[1]
    data = load_stored(obj, schema.MODEL_KEY)
    if data is None:
        raise ModelError(f"Object '{obj.name}' holds no stored model")
    try:
        model = OrthoBlendshapeModel.from_dict(data)
    except ValueError as error:
        raise damaged(obj, error) from error
    _remember(obj, token, model)
    return model


def _remember(obj, token: str, model: OrthoBlendshapeModel) -> None:
    """Cache ``model`` for ``obj``, dropping the entries of objects that are gone (another file was loaded, the
    object was deleted): the cache never holds more than the file's models."""
    alive = {other.session_uid for other in bpy.data.objects if schema.is_model_object(other)}
    for uid in [uid for uid in _CACHE if uid not in alive]:
        del _CACHE[uid]
    _CACHE[obj.session_uid] = (token, model)


def checked_stored(obj, key: str, check, model) -> dict | None:
    """``load_stored`` followed by a ``core.storage`` check of the arrays against ``model``."""
    data = load_stored(obj, key)
    if data is not None:
        try:
            check(data, model)
        except ValueError as error:
            raise damaged(obj, f"{key}: {error}") from error
    return data


def forget_model(obj) -> None:
    _CACHE.pop(obj.session_uid, None)


def component_region(name: str) -> str:
    """'left_eye.2' -> 'left_eye'."""
    return name.rsplit(".", 1)[0]


def model_key(obj):
    """The Key datablock holding the model's shape keys (None if missing)."""
    return obj.data.shape_keys if obj is not None and obj.type == 'MESH' else None


def slider_ranges(key, names) -> tuple[np.ndarray, np.ndarray]:
    """(K,) ``slider_min``, ``slider_max`` of the shape keys ``names``."""
    low, high = blend_data.key_block_ranges(key)
    index = [key.key_blocks.find(name) for name in names]
    return low[index], high[index]


def check_displayable(values, names, frames) -> None:
    """ModelError (naming the blendshape, frame and value) if (F, K) slider ``values`` of shape keys ``names``
    reach past what a slider can show (:func:`core.planning.check_displayable`); call it before writing."""
    try:
        planning.check_displayable(values, names, frames)
    except ValueError as error:
        raise ModelError(f"Refused: {error}; nothing was changed") from None


def widen_sliders(key, names, values) -> None:
    """Widen the slider ranges of shape keys ``names`` to cover their curves' (F, K) ``values`` (up to Blender's
    ±10 limit), so the viewport shows, and a bake reads, the curves as keyed."""
    low, high = slider_ranges(key, names)
    new_low, new_high = planning.widened_ranges(low, high, values)
    changed = (new_low != low) | (new_high != high)
    if changed.any():
        blend_data.set_key_block_ranges(key, [n for n, c in zip(names, changed, strict=True) if c],
                                        new_low[changed], new_high[changed])


def has_projection(obj) -> bool:
    """Whether ``obj``'s stored projection belongs to its current build."""
    return str(obj.get(schema.PROJECTION_TOKEN_KEY, "")) == str(obj.get(schema.TOKEN_KEY, "")) \
        and schema.PROJECTION_KEY in obj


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
    too_few = [f"{region} ({len(labels)} marker{'s' if len(labels) != 1 else ''})"
               for region, labels in by_region.items() if 3 * len(labels) < leaf]
    if too_few:
        raise ModelError(f"Too few markers for {leaf} components per region in: {', '.join(too_few)} "
                         f"(a region needs at least {int(np.ceil(leaf / 3))}); assign more markers or lower "
                         f"Per Region")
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
                                         mid_components=mid, root_components=root, take_starts=take_starts)
    except ValueError as error:
        raise ModelError(f"Cannot fit a model to '{coll.name}': {error}") from error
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
    _remember(obj, str(obj[schema.TOKEN_KEY]), model)
    settings = getattr(context.scene, "orthoface", None)
    if settings is not None:
        settings.model = obj
    return obj


def _variance_text(model) -> str:
    return ", ".join(f"{node} {100 * model.variance_retained[node]:.0f}%" for node in model.hierarchy.internal)


class ORTHOFACE_OT_build_model(OrthoFaceOperator, TakeProperty, bpy.types.Operator):
    """Fit the orthogonal blendshape model (one PCA per region) to a take's region markers and make the model
    object: a mesh over the markers with one shape key per blendshape"""
    bl_idname = "orthoface.build_model"
    bl_label = "Build Model"
    bl_options = {'REGISTER', 'UNDO'}

    name: StringProperty(name="Model Name", default="",
                         description="Name of the model object (empty: '<take> Model'); an existing model of "
                                     "that name is rebuilt in place")
    # leaf/mid/root_components and skip_gaps: props.build_options(), added below the class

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
        plan = plan_build(context, self.take, self.leaf_components, self.mid_components,
                          self.root_components, self.skip_gaps)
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
    provenance.record_projection(obj, coll)


ORTHOFACE_OT_build_model.__annotations__.update(props.build_options())


class ORTHOFACE_OT_project_take(OrthoFaceOperator, TakeProperty, ModelProperty, bpy.types.Operator):
    """Project a take onto the model: key every blendshape's shape key on every frame (one F-curve per
    blendshape, grouped by region) and keep each frame's residual, so baking gives the take back"""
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
        plan = plan_projection(context, self.take, self.model)
        kept = backups.keep_backup(plan.obj, "before Project Take")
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


# ----------------------------------------------------------------------------------------------------------
# Bake

@dataclass
class BakePlan:
    """The take a bake will create (``take``), from model object ``obj`` projected from take ``source``."""

    obj: object
    model: OrthoBlendshapeModel
    take: ImportPlan
    source: str
    n_clamped: int = 0      # curve values past their slider range: baked as the viewport shows them, clamped


def plan_bake(context, model_name: str, name: str) -> BakePlan:
    """Evaluate the model's animation into marker positions; changes nothing. Raises ModelError."""
    obj = find_model_object(context, model_name)
    model = get_model(obj)
    data = checked_stored(obj, schema.PROJECTION_KEY, storage.check_projection, model) \
        if has_projection(obj) else None
    if data is None:
        raise ModelError(f"Model '{obj.name}' has no projected take to bake: run Project Take first")
    provenance.check_current(obj, "Bake Markers")
    frames = data["frames"]
    # What Blender plays (operators/playback.py): modifiers, mutes and slider ranges evaluated; NLA, drivers and
    # non-finite values refused.
    played = playback.played_values(obj, model_key(obj), model.names, frames[data["valid"].astype(bool)],
                                    what="Bake refused: ")
    shown = np.zeros((frames.size, model.n_components))
    shown[data["valid"].astype(bool)] = played.values
    n_clamped = played.n_clamped
    weights = model.values_to_weights(shown)
    labels = [str(s) for s in data["labels"]]
    try:
        positions = planning.reconstruct_take(model, weights, data["valid"], data["residual"], labels,
                                              [str(s) for s in data["extra_labels"]], data["extra"])
    except ValueError as error:
        raise ModelError(f"The projection stored in '{obj.name}' does not match its model: {error}") from error
    up_axis, scale = str(data["up_axis"]), float(data["scale"])
    source = str(obj.get(schema.PROJECTION_TAKE_KEY, obj.name))
    take = mocap.Take(labels=labels, positions=axes.to_file(positions, up_axis, scale),
                      rate=float(data["rate"]), first_frame=int(data["first_frame"]), source_units="m",
                      source_path="")
    plan = ImportPlan(name=name or f"{source} Baked", take=take, positions=positions, frames=frames,
                      frame_step=float(data["frame_step"]), up_axis=up_axis, scale=scale, scene_fps=None)
    return BakePlan(obj=obj, model=model, take=plan, source=source, n_clamped=n_clamped)


class ORTHOFACE_OT_bake_markers(OrthoFaceOperator, ModelProperty, bpy.types.Operator):
    """Bake the model's current animation (its shape-key keys, edits included) into a new take of marker
    empties, ready to export"""
    bl_idname = "orthoface.bake_markers"
    bl_label = "Bake Markers"
    bl_options = {'REGISTER', 'UNDO'}

    name: StringProperty(name="Take Name", default="", description="Name of the new take (empty: '<take> Baked')")

    @classmethod
    def poll(cls, context):
        return object_mode_poll(cls, context) and projected_model_poll(cls, context)

    def run(self, context):
        bake = plan_bake(context, self.model, self.name)
        settings = getattr(context.scene, "orthoface", None)
        active = settings.take if settings is not None else ""
        coll = build_take(context, bake.take)
        if settings is not None:
            settings.take = active          # keep working on the source take; the bake is for export
        source = bpy.data.collections.get(bake.source)
        if source is not None:
            regions = {schema.marker_label(m): schema.marker_region(m) for m in take_markers(source)}
            for marker in take_markers(coll):
                regions_ops.set_marker_region(marker, regions.get(schema.marker_label(marker), ""))
        schema.set_take_fields(coll, baked_from=bake.obj.name)
        if source is not None and take_head(source) is not None and provenance.projected_stabilized(bake.obj, source):
            schema.set_take_fields(coll, head_take=source.name)  # in the source's stabilised frame: share its head
        bake.obj[schema.LAST_BAKE_KEY] = coll.name
        take = bake.take.take
        if bake.n_clamped:
            self.report({'WARNING'}, f"{bake.n_clamped} curve value(s) of '{bake.obj.name}' are past their "
                                     f"shape key's slider range: baked clamped, as the viewport shows them")
        self.report({'INFO'}, f"Baked '{bake.obj.name}' into take '{coll.name}': {take.n_markers} markers, "
                              f"{take.n_frames} frames")
        return {'FINISHED'}


classes = (
    ORTHOFACE_OT_build_model,
    ORTHOFACE_OT_project_take,
    ORTHOFACE_OT_bake_markers,
)

_register_classes, _unregister_classes = bpy.utils.register_classes_factory(classes)


@persistent
def _forget_all_models(*_args):
    """load_post: a loaded file's models are decoded (and checked) afresh, never taken from the last file's."""
    _CACHE.clear()


def register():
    _register_classes()
    bpy.app.handlers.load_post.append(_forget_all_models)


def unregister():
    _unregister_classes()
    if _forget_all_models in bpy.app.handlers.load_post:
        bpy.app.handlers.load_post.remove(_forget_all_models)
    _CACHE.clear()
