"""*Bind Face Mesh*: a face mesh on the model's markers, its shape keys driven by the model.

**Bind Face Mesh** (``orthoface.bind_face_mesh``). The model's mean markers are brought into the mesh's local
space (through both objects' world matrices) and put on its surface by ``core.align``, one of:

- ``AUTO``: the mesh as placed first (a rigid fit, then the scale refined within bounds), then PCA-axis starts;
  a mesh placed over the markers is kept as placed even where its shape differs (a warning gives the residual);
- ``AS_PLACED``: no fit; the markers are projected onto the surface where they are (the report gives the
  distances);
- ``VERTEX_GROUPS``: a vertex group named after each marker label (at least 3); the group's heaviest vertex is
  the marker's place (Umeyama);
- ``MAPPING``: a JSON file ``{"<label>": <vertex index>, ...}`` (at least 3 labels), the same way.

With no mesh, the sample face (``core.sample_face``: the ICT-FaceKit face with eyeballs and a mouth cavity) or the
procedural demo head (``core.synth``) is made and placed on the markers by ``core.align.place_on_template``: by
the AnimFace (or demo) labels it knows, else by its regions' centroids, else centred. Markers land on the skin only.
The residual is reported in the capture's mm (the mesh may be in any unit). ``core.bind.bind`` then makes one
linear map from markers to vertices, and every model blendshape becomes one shape key of the same name.

**Driving**: one driver per key (``DRIVERS``, the default: it follows unkeyed slider drags too) or the model key's
own action (``ACTION``); bench/bench_preview.py measures both.

**Refusals.** No mesh object of that name, a mesh with no faces, a modifier that changes topology, shape keys
named like the model's on a mesh not bound by us, a model missing shape keys, not in Object Mode (poll).
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import bpy
import numpy as np
from bpy.props import EnumProperty, StringProperty
from mathutils import Matrix

from .. import schema
from ..core import align, sample_face, surface, synth
from ..core import bind as face_bind
from . import blend_data, model_data
from .base import (
    ModelError,
    ModelProperty,
    OrthoFaceError,
    OrthoFaceOperator,
    find_model_object,
    model_poll,
    object_mode_poll,
)

# Modifiers that move vertices but keep the topology: a mesh with any other (unapplied) modifier is refused.
DEFORM_ONLY_MODIFIERS = frozenset({
    'ARMATURE', 'CAST', 'CORRECTIVE_SMOOTH', 'CURVE', 'DISPLACE', 'HOOK', 'LAPLACIANDEFORM', 'LAPLACIANSMOOTH',
    'LATTICE', 'MESH_DEFORM', 'SHRINKWRAP', 'SIMPLE_DEFORM', 'SMOOTH', 'SURFACE_DEFORM', 'WARP', 'WAVE',
    'NORMAL_EDIT', 'WEIGHTED_NORMAL', 'UV_PROJECT', 'UV_WARP', 'VERTEX_WEIGHT_EDIT', 'VERTEX_WEIGHT_MIX',
    'VERTEX_WEIGHT_PROXIMITY', 'DATA_TRANSFER',
})
# Colours of the default faces (Workbench shows material colours), by look name.
LOOK_COLOURS = {"skin": (0.80, 0.62, 0.52, 1.0), "brow": (0.22, 0.14, 0.09, 1.0), "lip": (0.62, 0.30, 0.28, 1.0),
                "eye": (0.92, 0.92, 0.90, 1.0), "iris": (0.18, 0.26, 0.35, 1.0), "mouth": (0.05, 0.012, 0.014, 1.0)}


class PreviewError(OrthoFaceError):
    """A reason to cancel a preview operator."""


# Called as ``listener(context, model_obj)`` after every bind (operators/comparison.py remakes its copies).
BIND_LISTENERS: list = []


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


def apply_matrix(matrix, points) -> np.ndarray:
    matrix = np.asarray(matrix, dtype=np.float64)
    return points @ matrix[:3, :3].T + matrix[:3, 3]


def markers_in_mesh_space(model_obj, model, mesh_matrix) -> tuple[np.ndarray, np.ndarray]:
    """(model mean markers (Mm, 3) in the mesh's local space, the 3×3 linear map of marker displacements there)."""
    to_mesh = np.linalg.inv(np.asarray(mesh_matrix, dtype=np.float64)) @ np.asarray(model_obj.matrix_world)
    return apply_matrix(to_mesh, model.mean.reshape(-1, 3)), to_mesh[:3, :3]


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
    face: object                   # the mesh object, or None: make the default face
    vertices: np.ndarray
    triangles: np.ndarray
    matrix_world: Matrix            # where the face object goes (a default face) or is
    alignment: align.Alignment      # its transform maps the markers (in mesh space) onto the surface
    binding: face_bind.Binding
    deltas: np.ndarray             # (K, N, 3) shape-key deltas in mesh space
    unit_mm: float                 # mesh units → mm of the capture
    warning: str = ""              # the alignment was kept though it fits loosely
    looks: tuple = ()              # a default face: (look per triangle, look names)


def world_scale(matrix) -> float:
    return float(abs(np.linalg.det(np.asarray(matrix, dtype=np.float64)[:3, :3])) ** (1.0 / 3.0))


def _align(alignment: str, markers, labels, obj, vertices, triangles, skin, mapping_path) -> align.Alignment:
    if alignment == 'AUTO':
        return align.align_auto(markers, vertices, triangles[skin])
    if alignment == 'AS_PLACED':
        return align.align_as_placed(markers, vertices, triangles[skin])
    if alignment == 'VERTEX_GROUPS':
        pairs = vertex_group_correspondences(obj, labels)
        what = f"vertex groups named after markers on '{obj.name}'"
    else:
        pairs = mapping_correspondences(mapping_path, labels, len(vertices))
        what = f"model markers in the mapping '{mapping_path}'"
    if len(pairs) < align.MIN_CORRESPONDENCES:
        raise PreviewError(f"Alignment needs at least {align.MIN_CORRESPONDENCES} {what}; found {len(pairs)}")
    rows = [labels.index(label) for label in pairs]
    result = align.align_correspondences(markers[rows], vertices, np.array(list(pairs.values())))
    result.method = f"{len(pairs)} correspondences"
    return result


def default_face(kind: str):
    """(vertices, triangles, skin triangle indices, looks, look names, template) of a default face in metres,
    Blender axes: the sample face ('SAMPLE_FACE') or the procedural demo head ('DEMO_HEAD')."""
    if kind == 'DEMO_HEAD':
        template = synth.head_template()
        return (template.vertices, template.triangles, template.skin, synth.default_head().looks,
                synth.Head.LOOK_NAMES, template)
    face = sample_face.load_sample_face()
    preview = sample_face.preview_face(face)
    return (preview.vertices, preview.triangles, preview.skin, preview.looks, sample_face.LOOK_NAMES,
            sample_face.template(face))


def _default_placement(model_obj, model, kind: str):
    """A default face placed on the model's markers: (vertices, triangles, skin, world matrix, the residual in
    face units as an identity alignment, looks)."""
    vertices, triangles, skin, looks, look_names, template = default_face(kind)
    markers = model.mean.reshape(-1, 3)                                  # in the model object's space
    try:
        result = align.place_on_template(markers, model.model_labels, model.regions, template)
    except ValueError as error:
        raise PreviewError(f"Cannot place the {template.name} on '{model_obj.name}': {error}") from error
    # The face object's matrix: world ← face space = model world ∘ transform⁻¹.
    matrix = Matrix((np.asarray(model_obj.matrix_world) @ np.linalg.inv(result.transform.matrix())).tolist())
    residual = align.Alignment(align.Similarity(), result.rms, result.max, result.method)
    return vertices, triangles, skin, matrix, residual, (looks, look_names)


def plan_bind(context, model_name: str, mesh_name: str, alignment: str, mapping_path: str,
              default: str = 'SAMPLE_FACE') -> BindPlan:
    """Validate, align and bind; changes nothing. Raises OrthoFaceError."""
    model_obj = find_model_object(context, model_name)
    model = model_data.get_model(model_obj)
    key = model_data.model_key(model_obj)
    missing = [name for name in model.names if key is None or key.key_blocks.get(name) is None]
    if missing:
        raise ModelError(f"Model '{model_obj.name}' lacks its shape keys {', '.join(missing[:5])}"
                         f"{' …' if len(missing) > 5 else ''}; rebuild it")
    face, warning, looks = None, "", ()
    if mesh_name:
        face = bpy.data.objects.get(mesh_name)
        if face is None:
            raise PreviewError(f"No object named '{mesh_name}'")
        if face is model_obj:
            raise PreviewError(f"'{mesh_name}' is the model itself; bind another mesh (or none for the sample "
                               f"face)")
        check_face_object(face)
        foreign = face.data.shape_keys is not None and face.get(schema.FACE_MODEL_KEY) is None and any(
            face.data.shape_keys.key_blocks.get(name) is not None for name in model.names)
        if foreign:
            raise PreviewError(f"Mesh '{face.name}' already has shape keys named like the model's; bind a copy")
        vertices = blend_data.vertex_positions(face.data)
        triangles = mesh_triangles(face.data)
        skin = surface.largest_component(vertices, triangles)    # never anchor a marker on an eyeball
        matrix = face.matrix_world.copy()
        markers, linear = markers_in_mesh_space(model_obj, model, matrix)
        try:
            result = _align(alignment, markers, model.model_labels, face, vertices, triangles, skin, mapping_path)
            unit_mm = align.capture_mm(world_scale(matrix), world_scale(model_obj.matrix_world),
                                       result.transform.scale)
            if alignment == 'AUTO':
                warning = align.check_alignment(result, markers, unit_mm)
        except ValueError as error:
            raise PreviewError(f"Cannot align the markers to '{face.name}': {error}") from error
        aligned = result.transform.apply(markers)
        linear = result.transform.scale * result.transform.rotation @ linear
    else:
        vertices, triangles, skin, matrix, result, looks = _default_placement(model_obj, model, default)
        aligned, linear = markers_in_mesh_space(model_obj, model, matrix)
        unit_mm = align.capture_mm(world_scale(matrix), world_scale(model_obj.matrix_world), 1.0)
    try:
        binding = face_bind.bind(vertices, triangles, aligned, surface=skin)
    except ValueError as error:
        raise PreviewError(f"Cannot bind '{mesh_name or 'the default face'}': {error}") from error
    deltas = face_bind.shape_key_deltas(binding, model.basis, model.standard_deviations, linear)
    return BindPlan(model_obj, model, face, vertices, triangles, matrix, result, binding, deltas, unit_mm,
                    warning, looks)


def colour_looks(mesh, looks, look_names) -> None:
    for name in look_names:
        material = bpy.data.materials.get(f"OrthoFace {name}") or bpy.data.materials.new(f"OrthoFace {name}")
        material.diffuse_color = LOOK_COLOURS[name]
        if name == "mouth":                         # matte: a highlight would make the dark cavity read as a ball
            material.roughness, material.specular_intensity = 1.0, 0.0
        mesh.materials.append(material)
    mesh.polygons.foreach_set("material_index", np.asarray(looks, dtype=np.int32))
    mesh.polygons.foreach_set("use_smooth", np.ones(len(mesh.polygons), dtype=bool))
    mesh.update()


def link_object(context, obj, beside) -> None:
    collection = beside.users_collection[0] if beside is not None and beside.users_collection else \
        context.scene.collection
    collection.objects.link(obj)


def write_bound_face(context, plan: BindPlan, driving: str):
    model_obj, model = plan.model_obj, plan.model
    face = plan.face
    if face is None:
        name = f"{model_obj.name} Face"
        previous = bpy.data.objects.get(name)
        if previous is not None and schema.refers_to(previous.get(schema.FACE_MODEL_KEY), model_obj):
            bpy.data.batch_remove([previous, previous.data])          # rebinding the default face: replace it
        mesh = bpy.data.meshes.new(name)
        blend_data.set_mesh_geometry(mesh, plan.vertices, plan.triangles)
        colour_looks(mesh, *plan.looks)
        face = bpy.data.objects.new(name, mesh)
        link_object(context, face, model_obj)
        face.matrix_world = plan.matrix_world
    elif face.data.shape_keys is not None:
        for name in model.names:                                       # rebinding: our keys go, others stay
            block = face.data.shape_keys.key_blocks.get(name)
            if block is not None:
                face.shape_key_remove(block)
    model_key = model_data.model_key(model_obj)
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
    blend_data.drive_shape_keys(face.data.shape_keys, model_key, model.names, driving)
    face[schema.FACE_MODEL_KEY] = schema.model_ref(model_obj)     # by id: a renamed model keeps its face
    face[schema.FACE_TOKEN_KEY] = str(model_obj[schema.TOKEN_KEY])
    face[schema.FACE_DRIVING_KEY] = driving
    face[schema.FACE_ALIGNMENT_KEY] = plan.alignment.summary(plan.unit_mm, " mm")
    face[schema.FACE_ALIGNMENT_MATRIX_KEY] = [float(v) for v in plan.alignment.transform.matrix().ravel()]
    face.data.update()
    return face


def bound_faces(model_obj) -> list:
    """Face meshes bound to ``model_obj`` (by name and build token), comparison copies excluded."""
    token = str(model_obj.get(schema.TOKEN_KEY, ""))
    return [obj for obj in bpy.data.objects if obj.type == 'MESH' and schema.refers_to(
            obj.get(schema.FACE_MODEL_KEY), model_obj) and obj.get(schema.FACE_TOKEN_KEY) == token
            and schema.COMPARISON_KEY not in obj]


_ALIGNMENTS = [
    ('AUTO', "Automatic", "The mesh as placed first (rigid, then scale within bounds), then PCA-axis starts"),
    ('AS_PLACED', "As Placed", "No fit: the markers are projected onto the surface where they are"),
    ('VERTEX_GROUPS', "Vertex Groups", "A vertex group named after each marker label (at least 3)"),
    ('MAPPING', "JSON Mapping", "A JSON file {\"label\": vertex index} (at least 3 labels)"),
]
_DRIVING = [
    ('DRIVERS', "Drivers", "One driver per shape key reads the model's value (follows unkeyed slider drags too)"),
    ('ACTION', "Shared Action", "The face's shape keys share the model's action and slot"),
]
_DEFAULTS = [
    ('SAMPLE_FACE', "Sample Face", "The ICT-FaceKit face (MIT), with eyeballs and a mouth cavity"),
    ('DEMO_HEAD', "Demo Head", "The procedural head the demo face was made for"),
]


class ORTHOFACE_OT_bind_face_mesh(OrthoFaceOperator, ModelProperty, bpy.types.Operator):
    """Put a face mesh on the model's markers, so edits show on a face (no mesh: the sample face or demo head)"""
    bl_idname = "orthoface.bind_face_mesh"
    bl_label = "Bind Face Mesh"
    bl_options = {'REGISTER', 'UNDO'}

    mesh: StringProperty(name="Mesh", default="", description="Face mesh object (empty: the sample face)")
    alignment: EnumProperty(name="Alignment", items=_ALIGNMENTS, default='AUTO',
                            description="How the markers are placed on the mesh (a default face places itself by "
                                        "the model's labels or regions)")
    mapping_path: StringProperty(name="Mapping", default="", subtype='FILE_PATH',
                                 description="JSON file of marker label to vertex index (Alignment: JSON Mapping)")
    driving: EnumProperty(name="Driving", items=_DRIVING, default='DRIVERS',
                          description="How the face's shape keys follow the model's sliders")
    default_face: EnumProperty(name="Face", items=_DEFAULTS, default='SAMPLE_FACE',
                               description="The face made when no mesh is given")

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
            layout.prop(self, "default_face")
        layout.prop(self, "driving")

    def run(self, context):
        plan = plan_bind(context, self.model, self.mesh, self.alignment, self.mapping_path, self.default_face)
        if self.driving == 'ACTION':
            key = model_data.model_key(plan.model_obj)
            if key.animation_data is None or key.animation_data.action is None:
                raise PreviewError(f"Model '{plan.model_obj.name}' has no shape-key action to share: project a "
                                   f"take first, or drive with drivers")
        if self.driving == 'ACTION' and plan.face is not None and plan.face.data.shape_keys is not None:
            own = plan.face.data.shape_keys.animation_data
            shared = model_data.model_key(plan.model_obj).animation_data.action
            if own is not None and own.action is not None and own.action != shared:
                raise PreviewError(f"Mesh '{plan.face.name}' has its own shape-key action '{own.action.name}'; "
                                   f"drive it with drivers instead")
        face = write_bound_face(context, plan, self.driving)
        for listener in BIND_LISTENERS:
            listener(context, plan.model_obj)
        distance = plan.binding.projection_distance * plan.unit_mm
        self.report({'INFO'}, f"Bound '{face.name}' to '{plan.model_obj.name}': {len(plan.model.names)} shape keys "
                              f"over {len(plan.vertices):,} vertices; aligned by {face[schema.FACE_ALIGNMENT_KEY]}; "
                              f"markers moved onto the surface by {np.sqrt((distance ** 2).mean()):.2f} mm RMS "
                              f"(max {distance.max():.2f} mm); driven by {self.driving.lower()}")
        if plan.warning:
            self.report({'WARNING'}, f"'{face.name}': {plan.warning}")
        return {'FINISHED'}


classes = (ORTHOFACE_OT_bind_face_mesh,)
register, unregister = bpy.utils.register_classes_factory(classes)
