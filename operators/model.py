"""The blendshape face model in Blender: build it from a take, project takes onto it, bake it back to markers.

Conventions
-----------
**Model object.** A mesh object with one vertex per modelled marker (``model.model_labels`` order) at the model's
mean, triangulated by a Delaunay skin of the frontal projection, and shape keys ``Basis`` + one per component,
named exactly ``model.names`` (``"region.k"``). Key ``k`` holds ``mean + σ_k · basis_k``.

**Weight ↔ value.** A shape-key value is the component's weight divided by σ_k (its standard deviation in the
training take): slider 1.0 is one standard deviation. ``OrthoBlendshapeModel.weights_to_values`` / ``values_to_weights`` are the one place that converts.
Sliders span at least ±5 σ (wider, up to Blender's ±10 limit, when a projected take needs it).

**Model storage.** ``model.to_dict()`` is stored as plain arrays in the object's ID property
``obj["orthoface_model"]`` (see ``blend_data.store_arrays``; float64, int32 and string lists, never pickle), with
``obj["orthoface_model_token"]`` (a fresh random id per build) and ``obj["orthoface_model_take"]``. Decoded
models are cached in memory keyed by ``(obj.session_uid, token)`` (:func:`get_model`).

**Projection and residuals.** ``project_take`` keys every shape key on every sample frame of the take (Key
datablock action, data path ``key_blocks["<name>"].value``, F-curve groups named by region) and stores in
``obj["orthoface_projection"]``: the sample ``frames``, the per-frame ``residual`` (F, Mm, 3) = original −
reconstruct(weights as written, float32-rounded) (on a frame with a gap, which gets no keys: the original
markers, NaN where missing, and ``valid`` False), the take's markers the model does not use (``extra``, e.g. the
reference markers) and the take's axes/rate. ``bake_markers`` samples the shape-key F-curves, converts values to
weights and writes ``reconstruct(weights) + residual`` (i.e. ``model.apply_edit`` of the original by the change
in weights): unedited weights give back the original take, edits move only what the weights move.
"""

from __future__ import annotations

import uuid

import bpy
import numpy as np
from bpy.props import StringProperty

from ..core import mocap, skin
from ..core.model import OrthoBlendshapeModel
from .. import props
from . import blend_data, io
from . import regions as regions_ops

MODEL_KEY = "orthoface_model"
TOKEN_KEY = "orthoface_model_token"
MODEL_TAKE_KEY = "orthoface_model_take"
PROJECTION_KEY = "orthoface_projection"
PROJECTION_TOKEN_KEY = "orthoface_projection_token"
PROJECTION_TAKE_KEY = "orthoface_projection_take"
LAST_BAKE_KEY = "orthoface_last_bake"
# The weights as last written to the shape-key curves (frames, valid, weights): what propagation compares the
# curves against to see what the animator changed. Kept apart from the (large) projection.
SNAPSHOT_KEY = "orthoface_weights_snapshot"

SLIDER_RANGE = 5.0            # ± σ at least
BLENDER_SLIDER_LIMIT = 10.0   # Blender's hard limit on slider_min / slider_max

_CACHE: dict[int, tuple[str, OrthoBlendshapeModel]] = {}


class ModelError(io.OrthoFaceError):
    """A reason to cancel a model operator."""


# ----------------------------------------------------------------------------------------------------------
# Model objects, storage and cache

def is_model_object(obj) -> bool:
    return obj is not None and obj.type == 'MESH' and bool(obj.get(TOKEN_KEY)) and MODEL_KEY in obj


def model_objects() -> list:
    return [obj for obj in bpy.data.objects if is_model_object(obj)]


def find_model_object(context, name: str = ""):
    """The model object called ``name``; else the scene's model, the active object if it is one, or the only
    model in the file. Raises ModelError."""
    if name:
        obj = bpy.data.objects.get(name)
        if obj is None:
            raise ModelError(f"No object named '{name}'")
        if not is_model_object(obj):
            raise ModelError(f"Object '{name}' is not an OrthoFace model (build one with Build Model)")
        return obj
    settings = getattr(context.scene, "orthoface", None)
    if settings is not None and is_model_object(settings.model):
        return settings.model
    if is_model_object(context.active_object):
        return context.active_object
    found = model_objects()
    if len(found) == 1:
        return found[0]
    if not found:
        raise ModelError("There is no OrthoFace model in this file; build one first")
    raise ModelError(f"{len(found)} models in this file; name the one to use")


def get_model(obj) -> OrthoBlendshapeModel:
    """The fitted model stored in ``obj``, decoded once and cached by session UID and build token."""
    token = str(obj.get(TOKEN_KEY, ""))
    cached = _CACHE.get(obj.session_uid)
    if cached is not None and cached[0] == token:
        return cached[1]
    data = blend_data.load_arrays(obj, MODEL_KEY)
    if data is None:
        raise ModelError(f"Object '{obj.name}' holds no stored model")
    try:
        model = OrthoBlendshapeModel.from_dict(data)
    except ValueError as error:
        raise ModelError(f"The model stored in '{obj.name}' cannot be read: {error}") from error
    _CACHE[obj.session_uid] = (token, model)
    return model


def forget_model(obj) -> None:
    _CACHE.pop(obj.session_uid, None)


def as_keyed(model, weights) -> np.ndarray:
    """``weights`` as they read back from shape-key keys, which hold float32 slider values."""
    return model.values_to_weights(model.weights_to_values(weights).astype(np.float32).astype(np.float64))


def component_region(name: str) -> str:
    """'left_eye.2' -> 'left_eye'."""
    return name.rsplit(".", 1)[0]


def model_key(obj):
    """The Key datablock holding the model's shape keys (None if missing)."""
    return obj.data.shape_keys if obj is not None and obj.type == 'MESH' else None


# ----------------------------------------------------------------------------------------------------------
# Geometry: the model mesh

def slider_span(values) -> float:
    """Slider half-range covering ``values`` (at least ±5 σ, at most Blender's ±10)."""
    finite = np.asarray(values, dtype=np.float64)
    finite = finite[np.isfinite(finite)]
    need = float(np.abs(finite).max()) * 1.05 if finite.size else 0.0
    return float(min(max(SLIDER_RANGE, np.ceil(need)), BLENDER_SLIDER_LIMIT))


# ----------------------------------------------------------------------------------------------------------
# Build

def plan_build(context, take_name: str, leaf: int, mid: int, root: int, skip_gaps: bool) -> dict:
    """Read and validate everything a build needs and fit the model; changes nothing. Raises ModelError."""
    coll = io.find_take(context, take_name)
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
    labels = [io.marker_label(obj) for obj in markers]
    frames = io.take_sample_frames(coll, markers)
    if frames.size == 0:
        raise ModelError(f"Take '{coll.name}' has no frames")
    positions = io.read_take_positions(coll, markers, frames)
    modelled = [labels.index(label) for members in by_region.values() for label in members]
    gaps = np.isnan(positions[:, modelled]).any(axis=(1, 2))
    n_gaps = int(gaps.sum())
    if n_gaps and not skip_gaps:
        first = int(np.flatnonzero(gaps)[0])
        raise ModelError(f"Take '{coll.name}' has gaps (missing markers) in {n_gaps} of {frames.size} frames, "
                         f"first at frame {frames[first]:g}; fill them or enable Skip Gap Frames")
    fit_positions = positions[~gaps] if n_gaps else positions
    # Where skipped gap frames split the take, so motion statistics never bridge a gap.
    take_starts = np.flatnonzero(np.diff(np.flatnonzero(~gaps)) > 1) + 1
    if fit_positions.shape[0] < 2:
        raise ModelError(f"Take '{coll.name}' has {fit_positions.shape[0]} frame(s) without gaps; a model needs "
                         f"at least 2")
    try:
        model = OrthoBlendshapeModel.fit(fit_positions, labels, by_region, leaf_components=leaf,
                                         mid_components=mid, root_components=root, take_starts=take_starts)
    except ValueError as error:
        raise ModelError(f"Cannot fit a model to '{coll.name}': {error}") from error
    return dict(take=coll, markers=markers, labels=labels, model=model, n_gaps=n_gaps, n_frames=frames.size,
                unassigned=unassigned)


def write_model_object(context, name: str, model: OrthoBlendshapeModel, take, parent=None):
    """Create (or rebuild in place) the model object ``name`` for ``model``. Returns the object."""
    points = model.mean.reshape(-1, 3)
    triangles = skin.frontal_triangles(points, model.model_labels, regions_ops.BLENDER_UP,
                                       regions_ops.BLENDER_FORWARD)
    mesh = bpy.data.meshes.new(name)
    blend_data.set_mesh_geometry(mesh, points, triangles)
    obj = bpy.data.objects.get(name)
    if obj is not None and is_model_object(obj):
        old_mesh = obj.data
        old_key = model_key(obj)
        old_action = old_key.animation_data.action if old_key is not None and old_key.animation_data else None
        obj.data = mesh
        if old_action is not None and old_action.users <= 1:
            bpy.data.actions.remove(old_action)
        if old_mesh.users == 0:
            bpy.data.meshes.remove(old_mesh)
        forget_model(obj)
        for key in (PROJECTION_KEY, SNAPSHOT_KEY, PROJECTION_TOKEN_KEY, PROJECTION_TAKE_KEY, LAST_BAKE_KEY):
            if key in obj:
                del obj[key]
        mesh.name = name
    else:
        obj = bpy.data.objects.new(name, mesh)
        context.scene.collection.objects.link(obj)
    coordinates = model.mean[None] + model.standard_deviations[:, None] * model.basis
    blend_data.add_shape_keys(obj, model.names, coordinates.reshape(len(model.names), -1, 3),
                              slider_min=-SLIDER_RANGE, slider_max=SLIDER_RANGE)
    blend_data.store_arrays(obj, MODEL_KEY, model.to_dict())
    obj[TOKEN_KEY] = uuid.uuid4().hex
    obj[MODEL_TAKE_KEY] = take.name
    if parent is not None:
        obj.parent = parent
        obj.matrix_parent_inverse.identity()
    _CACHE[obj.session_uid] = (obj[TOKEN_KEY], model)
    settings = getattr(context.scene, "orthoface", None)
    if settings is not None:
        settings.model = obj
    return obj


def _variance_text(model) -> str:
    return ", ".join(f"{node} {100 * model.variance_retained[node]:.0f}%"
                     for node in ("upper_face", "lower_face", "whole_face") if node in model.variance_retained)


class ORTHOFACE_OT_build_model(bpy.types.Operator):
    """Fit the orthogonal blendshape model (one PCA per region) to a take's region markers and make the model
    object: a mesh over the markers with one shape key per blendshape"""
    bl_idname = "orthoface.build_model"
    bl_label = "Build Model"
    bl_options = {'REGISTER', 'UNDO'}

    take: StringProperty(name="Take", default="", description="Take collection to fit (empty: the active take)")
    name: StringProperty(name="Model Name", default="",
                         description="Name of the model object (empty: '<take> Model'); an existing model of "
                                     "that name is rebuilt in place")
    # leaf/mid/root_components and skip_gaps: props.build_options(), added below the class

    @classmethod
    def poll(cls, context):
        return io.take_poll(cls, context)

    def execute(self, context):
        try:
            plan = plan_build(context, self.take, self.leaf_components, self.mid_components,
                              self.root_components, self.skip_gaps)
            take = plan["take"]
            name = self.name or f"{take.name} Model"
            existing = bpy.data.objects.get(name)
            if existing is not None and not is_model_object(existing):
                raise ModelError(f"Object '{name}' exists and is not an OrthoFace model; choose another name")
        except io.OrthoFaceError as error:
            self.report({'ERROR'}, str(error))
            return {'CANCELLED'}
        model = plan["model"]
        parent = plan["markers"][0].parent
        obj = write_model_object(context, name, model, take, parent=parent)
        if plan["n_gaps"]:
            self.report({'WARNING'}, f"Skipped {plan['n_gaps']} of {plan['n_frames']} frames with gaps")
        if plan["unassigned"]:
            self.report({'INFO'}, f"{len(plan['unassigned'])} marker(s) in no region are not modelled")
        self.report({'INFO'}, f"Built '{obj.name}': {len(model.names)} blendshapes over "
                              f"{len(model.model_labels)} markers in {len(model.regions)} regions from "
                              f"{model.n_frames_fit} frames; variance kept {_variance_text(model)}")
        return {'FINISHED'}


# ----------------------------------------------------------------------------------------------------------
# Project

def plan_projection(context, take_name: str, model_name: str) -> dict:
    """Read the take, project it onto the model; changes nothing. Raises ModelError."""
    obj = find_model_object(context, model_name)
    model = get_model(obj)
    key = model_key(obj)
    missing_keys = [name for name in model.names if key is None or key.key_blocks.get(name) is None]
    if missing_keys:
        raise ModelError(f"Model '{obj.name}' lost shape keys {', '.join(missing_keys)}; rebuild it")
    coll = io.find_take(context, take_name)
    markers = io.take_markers(coll)
    labels = [io.marker_label(obj_) for obj_ in markers]
    missing = [label for label in model.model_labels if label not in labels]
    if missing:
        raise ModelError(f"Take '{coll.name}' lacks {len(missing)} marker(s) the model '{obj.name}' needs: "
                         f"{', '.join(missing)}")
    frames = io.take_sample_frames(coll, markers)
    if frames.size == 0:
        raise ModelError(f"Take '{coll.name}' has no frames")
    positions = io.read_take_positions(coll, markers, frames)
    weights = model.project(positions, labels)
    valid = np.isfinite(weights).all(axis=1)
    if not valid.any():
        raise ModelError(f"Every frame of '{coll.name}' has a gap in the model's markers: nothing to project")
    values = model.weights_to_values(weights)
    written = as_keyed(model, weights)
    indices = model.marker_indices(labels)
    residual = positions[:, indices] - model.reconstruct(np.where(valid[:, None], written, 0.0))
    # A frame with a gap gets no keys; it keeps its original markers (the present ones) when baked.
    residual[~valid] = positions[~valid][:, indices]
    modelled = set(model.model_labels)
    extra_idx = [i for i, label in enumerate(labels) if label not in modelled]
    return dict(obj=obj, model=model, key=key, take=coll, labels=labels, frames=frames, values=values,
                valid=valid, residual=residual, extra_labels=[labels[i] for i in extra_idx],
                extra=positions[:, extra_idx], written=written)


def write_projection(plan: dict) -> None:
    obj, model, key, coll = plan["obj"], plan["model"], plan["key"], plan["take"]
    values = plan["values"]
    paths = [blend_data.shape_key_data_path(name) for name in model.names]
    blend_data.remove_fcurves(key, paths)
    blend_data.write_shape_key_values(key, model.names, plan["frames"], values,
                                      [component_region(name) for name in model.names],
                                      action_name=f"{obj.name} Weights")
    for k, name in enumerate(model.names):
        span = slider_span(values[:, k])
        block = key.key_blocks[name]
        block.slider_min, block.slider_max = -span, span
    blend_data.store_arrays(obj, PROJECTION_KEY, {
        "frames": plan["frames"],
        # float32: residuals are millimetres (and gap frames' markers metres), far inside float32's precision
        # for the 1e-6 m round trip, at half the .blend size.
        "residual": plan["residual"].astype(np.float32),
        "valid": plan["valid"],
        "labels": np.array(plan["labels"], dtype=str),
        "extra_labels": np.array(plan["extra_labels"] or [""], dtype=str)[:len(plan["extra_labels"])],
        "extra": plan["extra"].astype(np.float32),
        "rate": np.array(float(coll.get("orthoface_rate", 0.0) or io.scene_rate(bpy.context.scene))),
        "first_frame": np.array(int(coll.get("orthoface_first_frame", 1))),
        "frame_step": np.array(float(coll.get("orthoface_frame_step", 1.0))),
        "scale": np.array(float(coll.get("orthoface_scale", 1.0))),
        "up_axis": np.array(str(coll.get("orthoface_up_axis", "Z"))),
    })
    blend_data.store_arrays(obj, SNAPSHOT_KEY, {"frames": plan["frames"], "valid": plan["valid"],
                                                "weights": np.where(plan["valid"][:, None], plan["written"], 0.0)})
    obj[PROJECTION_TOKEN_KEY] = str(obj[TOKEN_KEY])
    obj[PROJECTION_TAKE_KEY] = coll.name


ORTHOFACE_OT_build_model.__annotations__.update(props.build_options())


class ORTHOFACE_OT_project_take(bpy.types.Operator):
    """Project a take onto the model: key every blendshape's shape key on every frame (one F-curve per
    blendshape, grouped by region) and keep each frame's residual, so baking gives the take back"""
    bl_idname = "orthoface.project_take"
    bl_label = "Project Take"
    bl_options = {'REGISTER', 'UNDO'}

    take: StringProperty(name="Take", default="", description="Take collection (empty: the active take)")
    model: StringProperty(name="Model", default="", description="Model object (empty: the scene's model)")

    @classmethod
    def poll(cls, context):
        if not io.take_poll(cls, context):
            return False
        if not model_objects():
            cls.poll_message_set("Build a model first")
            return False
        return True

    def execute(self, context):
        try:
            plan = plan_projection(context, self.take, self.model)
        except io.OrthoFaceError as error:
            self.report({'ERROR'}, str(error))
            return {'CANCELLED'}
        write_projection(plan)
        n_gaps = int((~plan["valid"]).sum())
        if n_gaps:
            self.report({'WARNING'}, f"{n_gaps} frame(s) with gaps got no keys (they stay gaps when baked)")
        peak = float(np.nanmax(np.abs(plan["values"])))
        if peak > BLENDER_SLIDER_LIMIT:
            self.report({'WARNING'}, f"Some weights reach {peak:.1f} σ, beyond Blender's ±10 slider limit: the "
                                     f"viewport clamps them (baking uses the keys, not the clamped value)")
        self.report({'INFO'}, f"Projected '{plan['take'].name}' onto '{plan['obj'].name}': "
                              f"{len(plan['model'].names)} F-curves x {int(plan['valid'].sum())} frames")
        return {'FINISHED'}


# ----------------------------------------------------------------------------------------------------------
# Bake

def plan_bake(context, model_name: str, name: str) -> dict:
    """Evaluate the model's animation into marker positions; changes nothing. Raises ModelError."""
    obj = find_model_object(context, model_name)
    model = get_model(obj)
    data = blend_data.load_arrays(obj, PROJECTION_KEY)
    if data is None or str(obj.get(PROJECTION_TOKEN_KEY, "")) != str(obj.get(TOKEN_KEY, "")):
        raise ModelError(f"Model '{obj.name}' has no projected take to bake: run Project Take first")
    key = model_key(obj)
    if key is None:
        raise ModelError(f"Model '{obj.name}' has no shape keys; rebuild it")
    frames = data["frames"]
    values = blend_data.read_shape_key_values(key, model.names, frames)
    weights = model.values_to_weights(values)
    valid = data["valid"].astype(bool) & np.isfinite(weights).all(axis=1)
    model_positions = np.array(data["residual"], dtype=np.float64)      # gap frames: the original markers
    model_positions[valid] += model.reconstruct(weights[valid])
    labels = [str(s) for s in data["labels"]]
    extra_labels = [str(s) for s in data["extra_labels"]]
    positions = np.full((frames.size, len(labels), 3), np.nan)
    index = {label: i for i, label in enumerate(labels)}
    positions[:, [index[label] for label in model.model_labels]] = model_positions
    if extra_labels:
        positions[:, [index[label] for label in extra_labels]] = data["extra"]
    up_axis, scale = str(data["up_axis"]), float(data["scale"])
    source = str(obj.get(PROJECTION_TAKE_KEY, obj.name))
    take = mocap.Take(labels=labels, positions=io.to_file(positions, up_axis, scale),
                      rate=float(data["rate"]), first_frame=int(data["first_frame"]), source_units="m",
                      source_path="")
    plan = io.ImportPlan(name=name or f"{source} Baked", take=take, positions=positions, frames=frames,
                         frame_step=float(data["frame_step"]), up_axis=up_axis, scale=scale, scene_fps=None)
    return dict(obj=obj, model=model, plan=plan, source=source)


class ORTHOFACE_OT_bake_markers(bpy.types.Operator):
    """Bake the model's current animation (its shape-key keys, edits included) into a new take of marker
    empties, ready to export"""
    bl_idname = "orthoface.bake_markers"
    bl_label = "Bake Markers"
    bl_options = {'REGISTER', 'UNDO'}

    model: StringProperty(name="Model", default="", description="Model object (empty: the scene's model)")
    name: StringProperty(name="Take Name", default="", description="Name of the new take (empty: '<take> Baked')")

    @classmethod
    def poll(cls, context):
        if not io.object_mode_poll(cls, context):
            return False
        if not model_objects():
            cls.poll_message_set("Build a model and project a take first")
            return False
        return True

    def execute(self, context):
        try:
            bake = plan_bake(context, self.model, self.name)
        except io.OrthoFaceError as error:
            self.report({'ERROR'}, str(error))
            return {'CANCELLED'}
        settings = getattr(context.scene, "orthoface", None)
        active = settings.take if settings is not None else ""
        coll = io.build_take(context, bake["plan"])
        if settings is not None:
            settings.take = active          # keep working on the source take; the bake is for export
        source = bpy.data.collections.get(bake["source"])
        if source is not None:
            regions = {io.marker_label(m): regions_ops.marker_region(m) for m in io.take_markers(source)}
            for marker in io.take_markers(coll):
                regions_ops.set_marker_region(marker, regions.get(io.marker_label(marker), ""))
        coll["orthoface_baked_from"] = bake["obj"].name
        if source is not None and io.take_head(source) is not None:
            coll[io.HEAD_TAKE_KEY] = source.name      # in the source's stabilised frame: share its head motion
        bake["obj"][LAST_BAKE_KEY] = coll.name
        take = bake["plan"].take
        self.report({'INFO'}, f"Baked '{bake['obj'].name}' into take '{coll.name}': {take.n_markers} markers, "
                              f"{take.n_frames} frames")
        return {'FINISHED'}


classes = (
    ORTHOFACE_OT_build_model,
    ORTHOFACE_OT_project_take,
    ORTHOFACE_OT_bake_markers,
)

_register_classes, _unregister_classes = bpy.utils.register_classes_factory(classes)


def register():
    _register_classes()


def unregister():
    _unregister_classes()
    _CACHE.clear()
