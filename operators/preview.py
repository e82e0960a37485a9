"""Face previews: bind a face mesh to a model, show the paper's three-panel comparison, render it.

**Bind Face Mesh** (``orthoface.bind_face_mesh``). The model's mean markers are brought into the mesh's local
space (through both objects' world matrices) and aligned to the surface by a similarity transform, one of:

- ``AUTO``: rough placement as it is and PCA-axis candidates, each refined by ICP of the markers to the surface
  (``core.deform.align_auto``); the mesh must be roughly placed over the markers (within ~45°);
- ``VERTEX_GROUPS``: a vertex group named after each marker label (at least 3); the group's heaviest vertex is
  the marker's place (Umeyama);
- ``MAPPING``: a JSON file ``{"<label>": <vertex index>, ...}`` (at least 3 labels), the same way.

With no mesh, the default procedural head of ``core.synth`` is made and placed on the markers (the demo labels
give exact correspondences; other layouts are aligned by their regions' marker centroids onto the head's, then ICP
on the skin; markers are projected onto the skin only). The residual alignment error is reported in the capture's
mm (the mesh may be in any unit). From the UI the operator opens a dialog with the alignment, mapping and driving.
``core.deform.bind`` then makes one linear map from markers to vertices, and every model
blendshape becomes one shape key of the same name on the mesh (Basis + ``model.names``).

**Driving.** The face's shape keys follow the model's shape keys either by one driver per key (``DRIVERS``, the
default: a variable reading the model key's value, no Python expression) or by sharing the model key's action
(``ACTION``: the same action and slot). bench/bench_preview.py measures both per frame: drivers cost 5–30% more
(under a millisecond for the 16,000-vertex head) and also follow slider drags that are not keyed yet, so they are
the default.

**Refusals.** No mesh object of that name, a mesh with no faces, a modifier that changes topology (apply or
remove it), shape keys named like the model's on a mesh not bound by us, not in Object Mode (poll).

**Show Comparison** (``orthoface.show_comparison``) makes the collection ``<model> Comparison`` with three copies
side by side (the paper's Figure 10): the original capture (the projected take's weights), the animator's edit
alone (the weights the animator changed, everything else as captured; the record is kept by propagation in
``schema.ANIMATOR_EDITS_KEY``) and the final result (driven by the model like the bound face). Each panel has a
face copy and a points copy (the model's marker mesh, a small sphere instanced on each vertex); ``display``
switches between them. The copies follow scrubbing; the edit panel is rewritten after every propagation
(``operators.live.PROPAGATION_LISTENERS``), and before a render if the propagation count moved on.

**Render Preview** (``orthoface.render_preview``) renders the comparison with a camera framed on it
(orthographic front view) and a title over each panel: a PNG for one frame; a PNG sequence, or a video through
Blender's FFmpeg when ``filepath`` ends in .mp4/.mkv/.avi/.mov, for a range. The scene's render settings,
camera and current frame are restored afterwards.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass

import bpy
import numpy as np
from bpy.props import EnumProperty, IntProperty, StringProperty
from mathutils import Matrix

from .. import schema
from ..core import axes, deform, synth
from ..core.edits import changed_values
from . import blend_data, compat, playback, provenance
from . import live as live_ops
from . import model as model_ops
from .base import (
    ModelError,
    ModelProperty,
    OrthoFaceError,
    OrthoFaceOperator,
    find_model_object,
    model_poll,
    object_mode_poll,
    projected_model_poll,
)

# Modifiers that move vertices but keep the topology: a mesh with any other (unapplied) modifier is refused.
DEFORM_ONLY_MODIFIERS = frozenset({
    'ARMATURE', 'CAST', 'CORRECTIVE_SMOOTH', 'CURVE', 'DISPLACE', 'HOOK', 'LAPLACIANDEFORM', 'LAPLACIANSMOOTH',
    'LATTICE', 'MESH_DEFORM', 'SHRINKWRAP', 'SIMPLE_DEFORM', 'SMOOTH', 'SURFACE_DEFORM', 'WARP', 'WAVE',
    'NORMAL_EDIT', 'WEIGHTED_NORMAL', 'UV_PROJECT', 'UV_WARP', 'VERTEX_WEIGHT_EDIT', 'VERTEX_WEIGHT_MIX',
    'VERTEX_WEIGHT_PROXIMITY', 'DATA_TRANSFER',
})
VIDEO_EXTENSIONS = (".mp4", ".mkv", ".avi", ".mov")
ENGINES = {"WORKBENCH": "BLENDER_WORKBENCH", "CYCLES": "CYCLES"}        # Eevee's name: compat.eevee_engine_name()
PANEL_STEP = 1.25            # panel spacing, in face widths
MIN_CORRESPONDENCES = 3
# Automatic alignment is refused when its residual exceeds this fraction of the marker cloud's RMS radius.
AUTO_MAX_RESIDUAL = 0.1


class PreviewError(OrthoFaceError):
    """A reason to cancel a preview operator."""


# ----------------------------------------------------------------------------------------------------------
# Reading the mesh and the markers

def mesh_triangles(mesh) -> np.ndarray:
    mesh.calc_loop_triangles()
    triangles = np.empty(3 * len(mesh.loop_triangles), dtype=np.int32)
    mesh.loop_triangles.foreach_get("vertices", triangles)
    return triangles.reshape(-1, 3)


def check_face_object(obj) -> None:
    """Raise PreviewError unless ``obj`` is a mesh we can bind."""
    if obj is None or obj.type != 'MESH':
        raise PreviewError(f"'{getattr(obj, 'name', obj)}' is not a mesh object")
    if len(obj.data.polygons) == 0:
        raise PreviewError(f"Mesh '{obj.name}' has no faces: a face mesh needs a surface to bind")
    changing = [m.name for m in obj.modifiers if m.type not in DEFORM_ONLY_MODIFIERS]
    if changing:
        raise PreviewError(f"Mesh '{obj.name}' has modifiers that change its topology ({', '.join(changing)}); "
                           f"apply or remove them first")


def _apply(matrix, points) -> np.ndarray:
    matrix = np.asarray(matrix, dtype=np.float64)
    return points @ matrix[:3, :3].T + matrix[:3, 3]


def markers_in_mesh_space(model_obj, model, mesh_matrix) -> tuple[np.ndarray, np.ndarray]:
    """(model mean markers (Mm, 3) in the mesh's local space, the 3×3 linear map of marker displacements there)."""
    to_mesh = np.linalg.inv(np.asarray(mesh_matrix, dtype=np.float64)) @ np.asarray(model_obj.matrix_world)
    return _apply(to_mesh, model.mean.reshape(-1, 3)), to_mesh[:3, :3]


def vertex_group_correspondences(obj, labels) -> dict[str, int]:
    """label → the heaviest vertex of the vertex group named ``label``."""
    groups = {g.index: g.name for g in obj.vertex_groups if g.name in set(labels)}
    best: dict[str, tuple[float, int]] = {}
    if groups:
        for vertex in obj.data.vertices:
            for element in vertex.groups:
                name = groups.get(element.group)
                if name is not None and element.weight > best.get(name, (-1.0, 0))[0]:
                    best[name] = (element.weight, vertex.index)
    return {name: index for name, (_, index) in best.items()}


def mapping_correspondences(path: str, labels, n_vertices: int) -> dict[str, int]:
    """label → vertex index from a JSON file ``{"label": index}``; raises PreviewError naming the problem."""
    if not path:
        raise PreviewError("Alignment 'Mapping' needs a JSON file of marker labels to vertex indices")
    try:
        with open(bpy.path.abspath(path), encoding="utf-8") as handle:
            data = json.load(handle)
    except (OSError, ValueError) as error:
        raise PreviewError(f"Cannot read the mapping '{path}': {error}") from error
    if not isinstance(data, dict):
        raise PreviewError(f"The mapping '{path}' must be a JSON object of label: vertex index")
    known = set(labels)
    out = {}
    for label, index in data.items():
        if label not in known:
            continue
        if isinstance(index, bool) or not isinstance(index, int) or not 0 <= index < n_vertices:
            raise PreviewError(f"The mapping '{path}' gives marker '{label}' vertex {index!r}, not an index in "
                               f"0..{n_vertices - 1}")
        out[label] = index
    return out


# ----------------------------------------------------------------------------------------------------------
# Binding

@dataclass
class BindPlan:
    model_obj: object
    model: object
    face: object                   # the mesh object, or None: make the default head
    vertices: np.ndarray
    triangles: np.ndarray
    matrix_world: Matrix            # where the face object goes (the default head) or is
    alignment: deform.Alignment     # its transform maps the markers (in mesh space) onto the surface
    binding: deform.Binding
    deltas: np.ndarray             # (K, N, 3) shape-key deltas in mesh space
    unit_mm: float                 # mesh units → mm of the capture (see _capture_mm)


def _world_scale(matrix) -> float:
    return float(abs(np.linalg.det(np.asarray(matrix, dtype=np.float64)[:3, :3])) ** (1.0 / 3.0))


def _capture_mm(model_obj, mesh_matrix, alignment_scale: float) -> float:
    """Millimetres of the capture per mesh unit once aligned: the markers are in metres in the model object's
    space, the mesh in any unit (an OBJ in cm, a scaled object); the alignment's scale relates the two."""
    return 1000.0 * _world_scale(mesh_matrix) / (_world_scale(model_obj.matrix_world) * alignment_scale)


AUTO_ADVICE = ("move, turn and scale the mesh roughly over the markers (about their size, facing the same way), or "
               "choose Alignment: Vertex Groups (one group per marker label) or JSON Mapping in Bind Face Mesh's "
               "options")


def _align(alignment: str, markers, labels, obj, vertices, triangles, mapping_path) -> deform.Alignment:
    if alignment == 'AUTO':
        return deform.align_auto(markers, vertices, triangles)
    if alignment == 'VERTEX_GROUPS':
        pairs = vertex_group_correspondences(obj, labels)
        what = f"vertex groups named after markers on '{obj.name}'"
    else:
        pairs = mapping_correspondences(mapping_path, labels, len(vertices))
        what = f"model markers in the mapping '{mapping_path}'"
    if len(pairs) < MIN_CORRESPONDENCES:
        raise PreviewError(f"Alignment needs at least {MIN_CORRESPONDENCES} {what}; found {len(pairs)}")
    rows = [labels.index(label) for label in pairs]
    result = deform.align_correspondences(markers[rows], vertices, np.array(list(pairs.values())))
    result.method = f"{len(pairs)} correspondences"
    return result


def _default_head_placement(model_obj, model) -> tuple[np.ndarray, np.ndarray, Matrix, deform.Alignment, np.ndarray]:
    """The default head's (vertices, triangles) in its own space, the world matrix putting it on the model's
    markers, the alignment's residual, and the skin's triangle indices (markers are projected onto the skin only,
    never onto an eyeball or the mouth cavity).

    The demo labels give exact correspondences. Any other layout is aligned by its regions: the head knows where
    each region's demo markers sit on its skin and the model knows each marker's region, so the per-region
    centroids of the model's mean markers are taken onto the head's (Umeyama), then ICP refines on the skin.
    A layout with fewer than 3 regions named like the demo's is centred and scaled, then refined by ICP."""
    head = synth.default_head()
    vertices = axes.to_blender(head.vertices)
    skin = np.flatnonzero(head.parts[head.triangles[:, 0]] == 0)
    skin_triangles = head.triangles[skin]
    labels, rest = synth.demo_rest_pose()
    rest = axes.to_blender(rest)
    markers = model.mean.reshape(-1, 3)                                  # in the model object's space
    common = [label for label in model.model_labels if label in labels]
    centroids = {region: axes.to_blender(c) for region, c in synth.demo_region_centroids().items()}
    shared = [region for region in model.regions if region in centroids]
    if len(common) >= MIN_CORRESPONDENCES:
        rows = [model.model_labels.index(label) for label in common]
        transform = deform.umeyama(markers[rows], rest[[labels.index(label) for label in common]])
        method = f"default head, {len(common)} demo-marker correspondences"
    elif len(shared) >= MIN_CORRESPONDENCES:
        try:
            result = deform.align_regions(markers, model.model_labels, model.regions, centroids, vertices,
                                          skin_triangles)
        except ValueError as error:
            raise PreviewError(f"Cannot align the default head to '{model_obj.name}' by its regions: {error}"
                               ) from error
        transform, method = result.transform, f"default head, {result.method}"
    else:
        # No known regions: the head is centred and scaled on the markers (both face -Y, Z up), then ICP refines.
        spread = np.sqrt(((markers - markers.mean(0)) ** 2).sum(1).mean())
        head_spread = np.sqrt(((rest - rest.mean(0)) ** 2).sum(1).mean())
        scale = head_spread / spread
        start = deform.Similarity(scale, np.eye(3), rest.mean(0) - scale * markers.mean(0))
        transform = deform.align_icp(markers, vertices, skin_triangles, initial=start).transform
        method = "default head, centred and ICP"
    # The head object's matrix: world ← head space = model world ∘ transform⁻¹.
    inverse = np.linalg.inv(transform.matrix())
    matrix = Matrix((np.asarray(model_obj.matrix_world) @ inverse).tolist())
    moved = transform.apply(markers)
    _, _, _, distance = deform.SurfaceIndex(vertices, skin_triangles).nearest(moved)
    # In head units (the report scales them to world mm); identity: the head is placed so the markers are on it.
    residual = deform.Alignment(deform.Similarity(), float(np.sqrt((distance ** 2).mean())), float(distance.max()),
                                method)
    return vertices, head.triangles, matrix, residual, skin


def plan_bind(context, model_name: str, mesh_name: str, alignment: str, mapping_path: str) -> BindPlan:
    """Validate, align and bind; changes nothing. Raises OrthoFaceError."""
    model_obj = find_model_object(context, model_name)
    model = model_ops.get_model(model_obj)
    if model_ops.model_key(model_obj) is None:
        raise ModelError(f"Model '{model_obj.name}' has no shape keys; rebuild it")
    face = None
    if mesh_name:
        face = bpy.data.objects.get(mesh_name)
        if face is None:
            raise PreviewError(f"No object named '{mesh_name}'")
        if face is model_obj:
            raise PreviewError(f"'{mesh_name}' is the model itself; bind another mesh (or none for the default "
                               f"head)")
        check_face_object(face)
        foreign = face.data.shape_keys is not None and face.get(schema.FACE_MODEL_KEY) is None and any(
            face.data.shape_keys.key_blocks.get(name) is not None for name in model.names)
        if foreign:
            raise PreviewError(f"Mesh '{face.name}' already has shape keys named like the model's; bind a copy")
        vertices = blend_data.vertex_positions(face.data)
        triangles = mesh_triangles(face.data)
        matrix = face.matrix_world.copy()
        markers, linear = markers_in_mesh_space(model_obj, model, matrix)
        try:
            result = _align(alignment, markers, model.model_labels, face, vertices, triangles, mapping_path)
        except ValueError as error:
            advice = f"; {AUTO_ADVICE}" if alignment == 'AUTO' else ""
            raise PreviewError(f"Cannot align the markers to '{face.name}': {error}{advice}") from error
        aligned = result.transform.apply(markers)
        spread = float(np.sqrt(((aligned - aligned.mean(0)) ** 2).sum(1).mean()))
        if alignment == 'AUTO' and not result.rms < AUTO_MAX_RESIDUAL * spread:
            # In the capture's millimetres (the mesh may be in cm or any unit): mesh units / scale → marker metres.
            rms_mm = result.rms * _capture_mm(model_obj, matrix, result.transform.scale)
            raise PreviewError(f"Automatic alignment to '{face.name}' failed: the markers end {rms_mm:.1f} mm RMS "
                               f"off the surface ({result.rms / max(spread, 1e-300):.0%} of the marker cloud's "
                               f"size); {AUTO_ADVICE}")
        linear = result.transform.scale * result.transform.rotation @ linear
        surface = None
    else:
        vertices, triangles, matrix, result, surface = _default_head_placement(model_obj, model)
        aligned, linear = markers_in_mesh_space(model_obj, model, matrix)
    try:
        binding = deform.bind(vertices, triangles, aligned, surface=surface)
    except ValueError as error:
        advice = f"; {AUTO_ADVICE}" if mesh_name and alignment == 'AUTO' else ""
        raise PreviewError(f"Cannot bind '{mesh_name or 'the default head'}': {error}{advice}") from error
    deltas = deform.shape_key_deltas(binding, model.basis, model.standard_deviations, linear)
    return BindPlan(model_obj, model, face, vertices, triangles, matrix, result, binding, deltas,
                    unit_mm=_capture_mm(model_obj, matrix, result.transform.scale))


def _smooth(mesh) -> None:
    mesh.polygons.foreach_set("use_smooth", np.ones(len(mesh.polygons), dtype=bool))
    mesh.update()


# Colours of the default head (Workbench shows material colours), by ``core.synth.Head.LOOK_NAMES``.
LOOK_COLOURS = {"skin": (0.80, 0.62, 0.52, 1.0), "brow": (0.22, 0.14, 0.09, 1.0), "lip": (0.62, 0.30, 0.28, 1.0),
                "eye": (0.92, 0.92, 0.90, 1.0), "iris": (0.18, 0.26, 0.35, 1.0), "mouth": (0.30, 0.06, 0.07, 1.0)}


def _colour_looks(mesh, looks) -> None:
    for name in synth.Head.LOOK_NAMES:
        material = bpy.data.materials.get(f"OrthoFace {name}") or bpy.data.materials.new(f"OrthoFace {name}")
        material.diffuse_color = LOOK_COLOURS[name]
        mesh.materials.append(material)
    mesh.polygons.foreach_set("material_index", np.asarray(looks, dtype=np.int32))
    mesh.update()


def drive_shape_keys(face_key, model_key, names, driving: str) -> None:
    """Make ``face_key``'s blocks ``names`` follow ``model_key``'s: drivers, or the model key's own action."""
    if face_key.animation_data is not None:
        for name in names:
            face_key.key_blocks[name].driver_remove("value")
        shared = model_key.animation_data.action if model_key.animation_data is not None else None
        if face_key.animation_data.action is not None and face_key.animation_data.action == shared:
            face_key.animation_data.action = None                   # only ever our own sharing, never yours
    if driving == 'ACTION':
        source = model_key.animation_data
        if source is None or source.action is None:
            raise PreviewError(f"'{model_key.user.name}' has no shape-key action to share: project a take first, "
                               f"or drive with drivers")
        target = face_key.animation_data or face_key.animation_data_create()
        target.action = source.action
        if compat.LAYERED_ACTIONS:
            target.action_slot = source.action_slot
        return
    for name in names:
        driver = face_key.key_blocks[name].driver_add("value").driver
        driver.type = 'SUM'                           # one variable, no Python expression: the fast path
        variable = driver.variables.new()
        variable.name, variable.type = "weight", 'SINGLE_PROP'
        variable.targets[0].id_type = 'KEY'
        variable.targets[0].id = model_key
        variable.targets[0].data_path = blend_data.shape_key_data_path(name)


def write_bound_face(context, plan: BindPlan, driving: str):
    model_obj, model = plan.model_obj, plan.model
    face = plan.face
    if face is None:
        name = f"{model_obj.name} Face"
        previous = bpy.data.objects.get(name)
        if previous is not None and schema.refers_to(previous.get(schema.FACE_MODEL_KEY), model_obj):
            bpy.data.batch_remove([previous, previous.data])          # rebinding the default head: replace it
        mesh = bpy.data.meshes.new(name)
        blend_data.set_mesh_geometry(mesh, plan.vertices, plan.triangles)
        _smooth(mesh)
        _colour_looks(mesh, synth.default_head().looks)
        face = bpy.data.objects.new(name, mesh)
        (model_obj.users_collection[0] if model_obj.users_collection else context.scene.collection).objects.link(face)
        face.matrix_world = plan.matrix_world
    elif face.data.shape_keys is not None:
        for name in model.names:                                       # rebinding: our keys go, others stay
            block = face.data.shape_keys.key_blocks.get(name)
            if block is not None:
                face.shape_key_remove(block)
    model_key = model_ops.model_key(model_obj)
    coordinates = plan.vertices[None] + plan.deltas
    if face.data.shape_keys is None:
        blend_data.add_shape_keys(face, model.names, coordinates)
    else:
        for k, name in enumerate(model.names):
            block = face.shape_key_add(name=name, from_mix=False)
            block.data.foreach_set("co", coordinates[k].astype(np.float32).ravel())
    for name in model.names:
        source, block = model_key.key_blocks[name], face.data.shape_keys.key_blocks[name]
        block.slider_min, block.slider_max = source.slider_min, source.slider_max
    drive_shape_keys(face.data.shape_keys, model_key, model.names, driving)
    face[schema.FACE_MODEL_KEY] = schema.model_ref(model_obj)     # by id: a renamed model keeps its face
    face[schema.FACE_TOKEN_KEY] = str(model_obj[schema.TOKEN_KEY])
    face[schema.FACE_DRIVING_KEY] = driving
    face[schema.FACE_ALIGNMENT_KEY] = plan.alignment.summary(plan.unit_mm, " mm")
    face[schema.FACE_ALIGNMENT_MATRIX_KEY] = [float(v) for v in plan.alignment.transform.matrix().ravel()]
    face.data.update()
    return face


def bound_faces(model_obj) -> list:
    """Face meshes bound to ``model_obj`` (by its id and build token), comparison copies excluded."""
    token = str(model_obj.get(schema.TOKEN_KEY, ""))
    return [obj for obj in bpy.data.objects if obj.type == 'MESH' and schema.refers_to(
            obj.get(schema.FACE_MODEL_KEY), model_obj) and obj.get(schema.FACE_TOKEN_KEY) == token
            and schema.COMPARISON_KEY not in obj]


_ALIGNMENTS = [
    ('AUTO', "Automatic", "Rough PCA alignment then ICP of the markers to the surface (place the mesh roughly over "
                          "the markers first)"),
    ('VERTEX_GROUPS', "Vertex Groups", "A vertex group named after each marker label (at least 3)"),
    ('MAPPING', "JSON Mapping", "A JSON file {\"label\": vertex index} (at least 3 labels)"),
]
_DRIVING = [
    ('DRIVERS', "Drivers", "One driver per shape key reads the model's value (follows unkeyed slider drags too)"),
    ('ACTION', "Shared Action", "The face's shape keys share the model's action and slot"),
]


class ORTHOFACE_OT_bind_face_mesh(OrthoFaceOperator, ModelProperty, bpy.types.Operator):
    """Bind a face mesh to the model's markers: one shape key per blendshape, driven by the model's weights
    (no mesh: make the default procedural head)"""
    bl_idname = "orthoface.bind_face_mesh"
    bl_label = "Bind Face Mesh"
    bl_options = {'REGISTER', 'UNDO'}

    mesh: StringProperty(name="Mesh", default="", description="Face mesh object (empty: the default head)")
    alignment: EnumProperty(name="Alignment", items=_ALIGNMENTS, default='AUTO',
                            description="How the markers are placed on the mesh (the default head aligns itself by "
                                        "the model's regions)")
    mapping_path: StringProperty(name="Mapping", default="", subtype='FILE_PATH',
                                 description="JSON file of marker label to vertex index (Alignment: JSON Mapping)")
    driving: EnumProperty(name="Driving", items=_DRIVING, default='DRIVERS')

    @classmethod
    def poll(cls, context):
        return object_mode_poll(cls, context) and model_poll(cls, context)

    def invoke(self, context, event):
        # From the UI: choose the alignment, the mapping file and the driving first (scripts call execute).
        return context.window_manager.invoke_props_dialog(self, width=420)

    def draw(self, context):
        """The invoke dialog, and the Adjust Last Operation panel after a bind (or a failed one)."""
        layout = self.layout
        layout.use_property_split = True
        if self.mesh:
            layout.prop(self, "alignment")
            row = layout.row()
            row.active = self.alignment == 'MAPPING'
            row.prop(self, "mapping_path")
        else:
            layout.label(text="Default head: aligned by the model's regions", icon='USER')
        layout.prop(self, "driving")

    def run(self, context):
        plan = plan_bind(context, self.model, self.mesh, self.alignment, self.mapping_path)
        if self.driving == 'ACTION':
            key = model_ops.model_key(plan.model_obj)
            if key.animation_data is None or key.animation_data.action is None:
                raise PreviewError(f"Model '{plan.model_obj.name}' has no shape-key action to share: project a "
                                   f"take first, or drive with drivers")
        if self.driving == 'ACTION' and plan.face is not None and plan.face.data.shape_keys is not None:
            own = plan.face.data.shape_keys.animation_data
            shared = model_ops.model_key(plan.model_obj).animation_data.action
            if own is not None and own.action is not None and own.action != shared:
                raise PreviewError(f"Mesh '{plan.face.name}' has its own shape-key action '{own.action.name}'; "
                                   f"drive it with drivers instead")
        face = write_bound_face(context, plan, self.driving)
        moved = plan.binding.projection_distance.max() * plan.unit_mm
        self.report({'INFO'}, f"Bound '{face.name}' to '{plan.model_obj.name}': {len(plan.model.names)} shape keys "
                              f"over {len(plan.vertices):,} vertices; aligned by {face[schema.FACE_ALIGNMENT_KEY]}; "
                              f"markers moved onto the surface by up to {moved:.2f} mm; driven by "
                              f"{self.driving.lower()}")
        return {'FINISHED'}


# ----------------------------------------------------------------------------------------------------------
# The comparison

def comparison_collection(model_obj):
    found = [coll for coll in bpy.data.collections if schema.refers_to(coll.get(schema.COMPARISON_KEY), model_obj)]
    return found[0] if found else None


_ORIGINAL_CACHE: dict = {}


def _projected_take_weights(model_obj, model, frames, fresh: bool) -> np.ndarray:
    """The original capture's weights at ``frames``: the projected take read again and projected. Cached per model
    object from the last ``fresh`` read (Show Comparison), so a refresh after propagation only reads the curves."""
    token = (str(model_obj.get(schema.PROJECTION_TOKEN_KEY, "")), str(model_obj.get(schema.PROJECTION_TAKE_KEY, "")),
             frames.tobytes())
    cached = _ORIGINAL_CACHE.get(model_obj.session_uid)
    if not fresh and cached is not None and cached[0] == token:
        return cached[1]
    weights = _read_projected_take(model_obj, model, frames)
    _ORIGINAL_CACHE[model_obj.session_uid] = (token, weights)
    return weights


def _read_projected_take(model_obj, model, frames) -> np.ndarray:
    from .take_data import read_take_positions, take_markers

    take = provenance.projected_take(model_obj)      # by id: a renamed take is still the projected one
    if take is None:
        raise PreviewError(f"The take projected onto '{model_obj.name}' is gone; project a take again")
    markers = take_markers(take)
    labels = [schema.marker_label(m) for m in markers]
    missing = [label for label in model.model_labels if label not in labels]
    if missing:
        raise PreviewError(f"Take '{take.name}' lacks markers of the model: {', '.join(missing[:5])}")
    return model.project(read_take_positions(take, markers, frames), labels)


def comparison_values(model_obj, fresh: bool = True) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """(frames, {panel: (F, K) shape-key values}) of the three panels. Raises OrthoFaceError."""
    model = model_ops.get_model(model_obj)
    snapshot = model_ops.load_stored(model_obj, schema.SNAPSHOT_KEY) if model_ops.has_projection(model_obj) \
        else None
    if snapshot is None:
        raise ModelError(f"Model '{model_obj.name}' has no projected take: run Project Take first")
    frames, valid = snapshot["frames"], snapshot["valid"].astype(bool)
    key = model_ops.model_key(model_obj)
    current_values = playback.played_values(model_obj, key, model.names, frames).values   # what the viewport plays
    current = model.values_to_weights(current_values)
    original = _projected_take_weights(model_obj, model, frames, fresh)
    # Edits not propagated yet, and those the animator made before each propagation (kept by operators/live.py).
    edited = changed_values(model.weights_to_values(snapshot["weights"]), current_values)
    stored = model_ops.load_stored(model_obj, schema.ANIMATOR_EDITS_KEY) if \
        schema.ANIMATOR_EDITS_KEY in model_obj else None
    if stored is not None and stored["edited"].ndim == 2 and stored["edited"].shape[1] == edited.shape[1]:
        rows = np.searchsorted(frames, stored["frames"])
        found = (rows < frames.size) & (frames[np.minimum(rows, frames.size - 1)] == stored["frames"])
        edited[rows[found]] |= stored["edited"][found].astype(bool)
    edited &= valid[:, None]
    fill = np.where(valid[:, None], 0.0, np.nan)
    weights = deform.comparison_weights(np.nan_to_num(original) + fill, np.nan_to_num(current) + fill, edited)
    return frames, {panel: model.weights_to_values(w) for panel, w in weights.items()}


def _new_object(name, data, coll, panel, role, model_obj):
    obj = bpy.data.objects.new(name, data)
    coll.objects.link(obj)
    obj[schema.COMPARISON_KEY] = schema.model_ref(model_obj)
    obj[schema.COMPARISON_PANEL_KEY] = panel
    obj[schema.COMPARISON_ROLE_KEY] = role
    return obj


def markers_on_face(face, model_obj) -> Matrix:
    """World matrix that puts the model's markers where they were bound on ``face`` (its alignment), or where
    they are when there is no face."""
    if face is None or schema.FACE_ALIGNMENT_MATRIX_KEY not in face:
        return model_obj.matrix_world.copy()
    alignment = Matrix(np.asarray(face[schema.FACE_ALIGNMENT_MATRIX_KEY], dtype=np.float64).reshape(4, 4).tolist())
    return face.matrix_world @ alignment @ face.matrix_world.inverted() @ model_obj.matrix_world


def _panel_step(face, model_obj) -> float:
    source = face if face is not None else model_obj
    corners = _apply(source.matrix_world, np.array(source.bound_box))
    return PANEL_STEP * float(np.ptp(corners[:, 0]))


def _write_panel_values(key, model, frames, values, panel, model_obj) -> None:
    if key.animation_data is not None:
        for name in model.names:
            key.key_blocks[name].driver_remove("value")
        key.animation_data.action = None
    blend_data.write_shape_key_values(key, model.names, frames, values,
                                      [model_ops.component_region(n) for n in model.names],
                                      action_name=f"{model_obj.name} Comparison {panel}")


def remove_comparison(model_obj) -> None:
    """Delete the comparison collection of ``model_obj`` with its objects and the data only they used."""
    coll = comparison_collection(model_obj)
    if coll is None:
        return
    actions, data_blocks = {}, {}
    for obj in coll.objects:
        data = obj.data
        if data is None:
            continue
        data_blocks[data.as_pointer()] = data
        key = getattr(data, "shape_keys", None)
        action = key.animation_data.action if key is not None and key.animation_data is not None else None
        if action is not None and action.name.startswith(f"{model_obj.name} Comparison"):
            actions[action.as_pointer()] = action
    bpy.data.batch_remove(list(coll.objects))
    unused = [data for data in data_blocks.values() if data.users == 0]
    bpy.data.batch_remove(unused)
    bpy.data.batch_remove([action for action in actions.values() if action.users == 0])
    bpy.data.collections.remove(coll)


def build_comparison(context, model_obj, display: str):
    """(Re)make the comparison collection of ``model_obj``. Validates first; raises OrthoFaceError."""
    model = model_ops.get_model(model_obj)
    faces = bound_faces(model_obj)
    if display == 'FACE' and not faces:
        raise PreviewError(f"No face mesh is bound to '{model_obj.name}': run Bind Face Mesh first, or show points")
    frames, values = comparison_values(model_obj)
    face = faces[0] if faces else None
    remove_comparison(model_obj)
    coll = bpy.data.collections.new(f"{model_obj.name} Comparison")
    coll[schema.COMPARISON_KEY] = schema.model_ref(model_obj)
    context.scene.collection.children.link(coll)
    step = _panel_step(face, model_obj)
    model_key = model_ops.model_key(model_obj)
    width = step / PANEL_STEP
    sphere = bpy.data.meshes.new(f"{model_obj.name} Comparison Point")
    _write_icosphere(sphere, 0.012 * width)
    for i, panel in enumerate(deform.COMPARISON_PANELS):
        offset = Matrix.Translation(((i + 1) * step, 0.0, 0.0))
        copies = []
        if face is not None:
            copy = _new_object(f"{model_obj.name} {panel} face", face.data.copy(), coll, panel, "face", model_obj)
            copy.matrix_world = offset @ face.matrix_world
            copies.append(copy)
        points = _new_object(f"{model_obj.name} {panel} points", model_obj.data.copy(), coll, panel, "points",
                             model_obj)
        points.matrix_world = offset @ markers_on_face(face, model_obj)
        points.instance_type = 'VERTS'
        points.show_instancer_for_viewport = points.show_instancer_for_render = False
        dot = _new_object(f"{model_obj.name} {panel} point", sphere, coll, panel, "point", model_obj)
        dot.parent = points
        copies.append(points)
        for copy in copies:
            key = copy.data.shape_keys
            if panel == "final":
                if key.animation_data is not None:
                    key.animation_data.action = None
                drive_shape_keys(key, model_key, model.names, 'DRIVERS')
            else:
                _write_panel_values(key, model, frames, values[panel], panel, model_obj)
    coll[schema.PROPAGATION_COUNT_KEY] = int(model_obj.get(schema.PROPAGATION_COUNT_KEY, 0))
    coll[schema.COMPARISON_STEP_KEY] = step
    _add_labels(coll, model_obj, face)
    set_comparison_display(coll, display)
    return coll


def _write_icosphere(mesh, radius) -> None:
    t = (1.0 + 5 ** 0.5) / 2.0
    vertices = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t], [0, -1, -t],
                         [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], dtype=np.float64)
    vertices *= radius / np.linalg.norm(vertices[0])
    faces = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
                      [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9],
                      [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]])
    blend_data.set_mesh_geometry(mesh, vertices, faces)


def _panel_objects(coll, roles) -> list:
    return [obj for obj in coll.objects if obj.get(schema.COMPARISON_ROLE_KEY) in roles]


def _add_labels(coll, model_obj, face) -> None:
    for panel in deform.COMPARISON_PANELS:
        shown = [o for o in coll.objects if o.get(schema.COMPARISON_PANEL_KEY) == panel and
                 o.get(schema.COMPARISON_ROLE_KEY) in ("face", "points")]
        corners = np.vstack([_apply(o.matrix_world, np.array(o.bound_box)) for o in shown])
        lo, hi = corners.min(axis=0), corners.max(axis=0)
        curve = bpy.data.curves.new(f"{model_obj.name} {panel} label", 'FONT')
        curve.body = deform.COMPARISON_LABELS[panel]
        curve.align_x, curve.align_y = 'CENTER', 'BOTTOM'
        curve.size = 0.09 * float(hi[0] - lo[0])
        label = _new_object(curve.name, curve, coll, panel, "label", model_obj)
        label.location = (0.5 * (lo[0] + hi[0]), lo[1] - 0.01, hi[2] + 0.04 * float(hi[2] - lo[2]))
        label.rotation_euler = (np.pi / 2, 0.0, 0.0)              # face the front view (-Y)


def set_comparison_display(coll, display: str) -> None:
    """Show the faces ('FACE') or the marker points ('POINTS') of every panel."""
    has_faces = bool(_panel_objects(coll, ("face",)))
    faces = display == 'FACE' and has_faces
    for obj in coll.objects:
        role = obj.get(schema.COMPARISON_ROLE_KEY)
        if role == "face":
            obj.hide_viewport = obj.hide_render = not faces
        elif role in ("points", "point"):
            obj.hide_viewport = obj.hide_render = faces
    coll[schema.COMPARISON_ROLE_KEY] = 'FACE' if faces else 'POINTS'


def refresh_comparison(model_obj) -> bool:
    """Rewrite the edit panel's curves from the model's current state; False if there is no comparison."""
    coll = comparison_collection(model_obj)
    if coll is None:
        return False
    model = model_ops.get_model(model_obj)
    frames, values = comparison_values(model_obj, fresh=False)
    for obj in _panel_objects(coll, ("face", "points")):
        panel = obj.get(schema.COMPARISON_PANEL_KEY)
        if panel == "edit":                                    # the original capture never changes
            _write_panel_values(obj.data.shape_keys, model, frames, values[panel], panel, model_obj)
    coll[schema.PROPAGATION_COUNT_KEY] = int(model_obj.get(schema.PROPAGATION_COUNT_KEY, 0))
    return True


_DISPLAY = [('FACE', "Face", "Show the deformed face in each panel"),
            ('POINTS', "Points", "Show the markers in each panel")]


class ORTHOFACE_OT_show_comparison(OrthoFaceOperator, ModelProperty, bpy.types.Operator):
    """Show three copies side by side: the original capture, your edit alone, and the edit with propagation
    (as faces or as marker points)"""
    bl_idname = "orthoface.show_comparison"
    bl_label = "Show Comparison"
    bl_options = {'REGISTER', 'UNDO'}

    display: EnumProperty(name="Display", items=_DISPLAY, default='FACE')

    @classmethod
    def poll(cls, context):
        return object_mode_poll(cls, context) and projected_model_poll(cls, context)

    def run(self, context):
        model_obj = find_model_object(context, self.model)
        coll = build_comparison(context, model_obj, self.display)
        self.report({'INFO'}, f"Comparison of '{model_obj.name}' in '{coll.name}' ({self.display.lower()}): "
                              f"original capture | edit only | edit + propagation")
        return {'FINISHED'}


class ORTHOFACE_OT_hide_comparison(OrthoFaceOperator, ModelProperty, bpy.types.Operator):
    """Remove the side-by-side comparison copies of the model"""
    bl_idname = "orthoface.hide_comparison"
    bl_label = "Hide Comparison"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        return model_poll(cls, context)

    def run(self, context):
        model_obj = find_model_object(context, self.model)
        if comparison_collection(model_obj) is None:
            raise PreviewError(f"'{model_obj.name}' shows no comparison")
        remove_comparison(model_obj)
        self.report({'INFO'}, f"Removed the comparison of '{model_obj.name}'")
        return {'FINISHED'}


# ----------------------------------------------------------------------------------------------------------
# Rendering

def engine_identifier(engine: str) -> str:
    """Blender's identifier for 'WORKBENCH' | 'CYCLES' | 'EEVEE' in the running version."""
    if engine == "EEVEE":
        return compat.eevee_engine_name()
    if engine not in ENGINES:
        raise PreviewError(f"Unknown render engine '{engine}'; choose one of WORKBENCH, CYCLES, EEVEE")
    return ENGINES[engine]


_SAVED_RENDER = ("engine", "resolution_x", "resolution_y", "resolution_percentage", "filepath", "film_transparent",
                 "use_file_extension")


class _RenderState:
    """The scene settings a render changes, restored on exit (even after an error); while inside, only the
    comparison collection ``coll`` renders."""

    def __init__(self, scene, coll):
        self.scene, self.coll = scene, coll

    def __enter__(self):
        scene = self.scene
        render = scene.render
        self.render = {name: getattr(render, name) for name in _SAVED_RENDER}
        image = render.image_settings
        self.media = getattr(image, "media_type", None)
        self.image = (image.file_format, image.color_mode)
        self.frames = (scene.frame_start, scene.frame_end, scene.frame_current)
        self.camera = scene.camera
        self.world = scene.world
        self.light = scene.display.shading.light
        self.color_type = scene.display.shading.color_type
        own = set(self.coll.objects)
        self.hidden = {obj.name: obj.hide_render for obj in scene.objects if obj not in own}
        for obj in scene.objects:
            if obj not in own:
                obj.hide_render = True
        return self

    def __exit__(self, *exc):
        scene = self.scene
        render = scene.render
        if self.media is not None:
            render.image_settings.media_type = self.media
        render.image_settings.file_format, render.image_settings.color_mode = self.image
        for name, value in self.render.items():
            setattr(render, name, value)
        scene.frame_start, scene.frame_end = self.frames[0], self.frames[1]
        scene.frame_set(self.frames[2])
        scene.camera = self.camera
        scene.world = self.world
        scene.display.shading.light = self.light
        scene.display.shading.color_type = self.color_type
        for name, hidden in self.hidden.items():
            obj = bpy.data.objects.get(name)
            if obj is not None:
                obj.hide_render = hidden
        return False


def frame_camera(coll, model_obj, resolution: tuple[int, int]):
    """The comparison's camera (made once, in the collection), framed on its visible panels and titles."""
    camera = next((o for o in coll.objects if o.get(schema.COMPARISON_ROLE_KEY) == "camera"), None)
    if camera is None:
        camera = _new_object(f"{model_obj.name} Preview Camera", bpy.data.cameras.new(f"{model_obj.name} Preview"),
                             coll, "", "camera", model_obj)
    shown = [o for o in coll.objects if o.get(schema.COMPARISON_ROLE_KEY) in ("face", "points", "label")
             and not o.hide_render]
    depsgraph = bpy.context.evaluated_depsgraph_get()
    corners = np.vstack([_apply(o.evaluated_get(depsgraph).matrix_world,
                                np.array(o.evaluated_get(depsgraph).bound_box)) for o in shown])
    centre, scale = deform.orthographic_frame(corners, resolution[0] / resolution[1],
                                              step=float(coll.get(schema.COMPARISON_STEP_KEY, 0.0)),
                                              pixels=max(resolution))
    camera.data.type = 'ORTHO'
    camera.data.ortho_scale = scale
    camera.data.clip_end = max(1000.0, 20.0 * scale)
    camera.location = tuple(centre)
    camera.rotation_euler = (np.pi / 2, 0.0, 0.0)                     # look along +Y at the face
    return camera


def _light_for_render(scene, coll, model_obj) -> None:
    """Cycles and Eevee need light: a key sun from the camera's side (made once, in the comparison) and a soft
    grey world for the duration of the render."""
    if not any(o.get(schema.COMPARISON_ROLE_KEY) == "light" for o in coll.objects):
        sun = bpy.data.lights.new(f"{model_obj.name} Preview Light", 'SUN')
        sun.energy = 3.0
        light = _new_object(sun.name, sun, coll, "", "light", model_obj)
        light.rotation_euler = (np.pi / 2 - 0.5, 0.0, -0.4)        # from the front, above and to the left
    world = bpy.data.worlds.get("OrthoFace Preview") or bpy.data.worlds.new("OrthoFace Preview")
    world.color = (0.35, 0.35, 0.35)
    if getattr(world, "node_tree", None) is not None:
        background = next((n for n in world.node_tree.nodes if n.type == 'BACKGROUND'), None)
        if background is not None:
            background.inputs["Color"].default_value = (0.35, 0.35, 0.35, 1.0)
    scene.world = world


def render_comparison(context, model_obj, frame_start: int, frame_end: int, filepath: str, engine: str,
                      resolution: tuple[int, int]) -> list[str]:
    """Render the comparison; returns the files written."""
    coll = comparison_collection(model_obj)
    if coll is None:
        raise PreviewError(f"'{model_obj.name}' shows no comparison: run Show Comparison first")
    if not filepath:
        raise PreviewError("Give a file path for the preview")
    if frame_end < frame_start:
        raise PreviewError(f"The frame range {frame_start}..{frame_end} is empty")
    identifier = engine_identifier(engine)
    path = bpy.path.abspath(filepath)
    video = path.lower().endswith(VIDEO_EXTENSIONS)
    single = frame_start == frame_end
    if single and not video and not path.lower().endswith(".png"):
        path += ".png"
    folder = os.path.dirname(path) or "."
    if not os.path.isdir(folder):
        raise PreviewError(f"The folder '{folder}' does not exist")
    scene = context.scene
    if int(coll.get(schema.PROPAGATION_COUNT_KEY, 0)) != int(model_obj.get(schema.PROPAGATION_COUNT_KEY, 0)):
        refresh_comparison(model_obj)
    with _RenderState(scene, coll):
        render = scene.render
        try:
            render.engine = identifier
        except TypeError as error:
            raise PreviewError(f"Render engine '{engine}' ({identifier}) is not available: {error}") from error
        render.resolution_x, render.resolution_y = resolution
        render.resolution_percentage = 100
        render.film_transparent = False
        scene.display.shading.light = 'STUDIO'
        scene.display.shading.color_type = 'MATERIAL'
        if identifier == "CYCLES":
            scene.cycles.samples = min(scene.cycles.samples, 32)
        if identifier != "BLENDER_WORKBENCH":
            _light_for_render(scene, coll, model_obj)
        scene.frame_set(frame_start)
        scene.camera = frame_camera(coll, model_obj, resolution)
        if video:
            if hasattr(render.image_settings, "media_type"):
                render.image_settings.media_type = 'VIDEO'
            render.image_settings.file_format = 'FFMPEG'
            render.ffmpeg.format = 'MPEG4'
            render.ffmpeg.codec = 'H264'
        else:
            if hasattr(render.image_settings, "media_type"):
                render.image_settings.media_type = 'IMAGE'
            render.image_settings.file_format = 'PNG'
            render.image_settings.color_mode = 'RGB'
        render.filepath = path
        if single and not video:
            bpy.ops.render.render(write_still=True)
            return [path]
        scene.frame_start, scene.frame_end = frame_start, frame_end
        render.use_file_extension = True
        bpy.ops.render.render(animation=True)
        if video:
            return [render.frame_path(frame=frame_start)]
        return [render.frame_path(frame=f) for f in range(frame_start, frame_end + 1)]


_ENGINE_ITEMS = [('WORKBENCH', "Workbench", "Fast solid shading"), ('CYCLES', "Cycles", "Path tracing (slow)"),
                 ('EEVEE', "Eevee", "Real-time engine (slow headless)")]


class ORTHOFACE_OT_render_preview(OrthoFaceOperator, ModelProperty, bpy.types.Operator):
    """Render the three-panel comparison (original | edit only | edit + propagation), labelled, with the camera
    framed on the face: a PNG for one frame, an image sequence or a video for a range"""
    bl_idname = "orthoface.render_preview"
    bl_label = "Render Preview"
    bl_options = {'REGISTER', 'UNDO'}          # it makes the comparison and its camera when missing

    frame_start: IntProperty(name="Start", default=-1, description="First frame (-1: the current frame)")
    frame_end: IntProperty(name="End", default=-1, description="Last frame (-1: the start frame)")
    filepath: StringProperty(name="File", default="//orthoface_preview.png", subtype='FILE_PATH',
                             description="PNG for one frame; a prefix for a PNG sequence, or .mp4/.mkv/.avi/.mov "
                                         "for a video")
    engine: EnumProperty(name="Engine", items=_ENGINE_ITEMS, default='WORKBENCH')
    resolution_x: IntProperty(name="Width", default=1920, min=16, max=16384)
    resolution_y: IntProperty(name="Height", default=640, min=16, max=16384)
    display: EnumProperty(name="Display", items=_DISPLAY + [('CURRENT', "As Shown", "Keep what is shown")],
                          default='CURRENT',
                          description="Faces or marker points in each panel. Face with no face mesh bound renders "
                                      "the points and warns (bind a face mesh for faces)")

    @classmethod
    def poll(cls, context):
        return object_mode_poll(cls, context) and projected_model_poll(cls, context)

    def run(self, context):
        model_obj = find_model_object(context, self.model)
        if comparison_collection(model_obj) is None:
            build_comparison(context, model_obj, 'FACE' if bound_faces(model_obj) else 'POINTS')
        coll = comparison_collection(model_obj)
        if self.display != 'CURRENT':
            set_comparison_display(coll, self.display)
        # A render is still useful with points: fall back, and say so (a batch render is not lost to a refusal).
        fell_back = self.display == 'FACE' and coll.get(schema.COMPARISON_ROLE_KEY) != 'FACE'
        start = context.scene.frame_current if self.frame_start < 0 else self.frame_start
        end = start if self.frame_end < 0 else self.frame_end
        written = render_comparison(context, model_obj, start, end, self.filepath, self.engine,
                                    (self.resolution_x, self.resolution_y))
        what = written[0] if len(written) == 1 else f"{len(written)} frames ({written[0]} …)"
        self.report({'INFO'}, f"Rendered the comparison of '{model_obj.name}' to {what}")
        if fell_back:
            self.report({'WARNING'}, f"No face mesh is bound to '{model_obj.name}': rendered the marker points "
                                     f"instead of faces (run Bind Face Mesh, then Show Comparison, for faces)")
        return {'FINISHED'}


# ----------------------------------------------------------------------------------------------------------
# Following propagation

def follow_propagation(model_obj) -> None:
    """``operators.live`` calls this after every propagation that wrote curves: rewrite the edit panel of the
    model's comparison, if it shows one. Never raises (a refusal is printed and the comparison left as it was)."""
    coll = comparison_collection(model_obj)
    if coll is None:
        return
    try:
        refresh_comparison(model_obj)
    except OrthoFaceError as error:
        coll[schema.PROPAGATION_COUNT_KEY] = int(model_obj.get(schema.PROPAGATION_COUNT_KEY, 0))
        print(f"OrthoFace: comparison of '{model_obj.name}' not refreshed: {error}")


classes = (ORTHOFACE_OT_bind_face_mesh, ORTHOFACE_OT_show_comparison, ORTHOFACE_OT_hide_comparison,
           ORTHOFACE_OT_render_preview)
_register_classes, _unregister_classes = bpy.utils.register_classes_factory(classes)


def register():
    _register_classes()
    if follow_propagation not in live_ops.PROPAGATION_LISTENERS:
        live_ops.PROPAGATION_LISTENERS.append(follow_propagation)


def unregister():
    while follow_propagation in live_ops.PROPAGATION_LISTENERS:
        live_ops.PROPAGATION_LISTENERS.remove(follow_propagation)
    _unregister_classes()
