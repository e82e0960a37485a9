"""The paper's three-panel comparison (Figure 10): *Show Comparison* and *Hide Comparison*.

**Show Comparison** (``orthoface.show_comparison``) makes the collection ``<model> Comparison`` with three copies
side by side: the original capture (the projected take's weights), the animator's edit alone (the weights the
animator changed, everything else as captured; the record is kept by propagation in
``schema.ANIMATOR_EDITS_KEY``) and the final result (driven by the model like the bound face). Each panel has a
face copy and a points copy (the model's marker mesh, a small sphere instanced on each vertex); ``display``
switches between them. Panels are spaced so that each fills its third of a 3:1 image (``core.comparison``); a
render re-spaces them for its own aspect. The copies follow scrubbing; the edit panel is rewritten after every
propagation (``operators.live.PROPAGATION_LISTENERS``), and before a render if the propagation count moved on.
"""

from __future__ import annotations

import bpy
import numpy as np
from bpy.props import EnumProperty
from mathutils import Matrix

from .. import schema
from ..core import comparison
from ..core.edits import changed_values
from ..core.model import component_region
from . import blend_data, model_data, playback, provenance
from . import live as live_ops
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
from .bind import BIND_LISTENERS, PreviewError, apply_matrix, bound_faces

# The viewport layout's aspect (the default render, 1920 x 640): a render re-spaces the panels for its own.
VIEWPORT_ASPECT = 3.0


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
    if take is None or not schema.is_take(take):
        raise PreviewError(f"The take projected onto '{model_obj.name}' is gone; project a take again")
    markers = take_markers(take)
    labels = [schema.marker_label(m) for m in markers]
    missing = [label for label in model.model_labels if label not in labels]
    if missing:
        raise PreviewError(f"Take '{take.name}' lacks markers of the model: {', '.join(missing[:5])}")
    return model.project(read_take_positions(take, markers, frames), labels)


def comparison_values(model_obj, fresh: bool = True) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """(frames, {panel: (F, K) shape-key values}) of the three panels. Raises OrthoFaceError."""
    model = model_data.get_model(model_obj)
    snapshot = model_data.load_stored(model_obj, schema.SNAPSHOT_KEY) if model_data.has_projection(model_obj) \
        else None
    if snapshot is None:
        raise ModelError(f"Model '{model_obj.name}' has no projected take: run Project Take first")
    frames, valid = snapshot["frames"], snapshot["valid"].astype(bool)
    key = model_data.model_key(model_obj)
    current_values = playback.played_values(model_obj, key, model.names, frames).values   # what the viewport plays
    current = model.values_to_weights(current_values)
    original = _projected_take_weights(model_obj, model, frames, fresh)
    # Edits not propagated yet, and those the animator made before each propagation (kept by operators/live.py).
    edited = changed_values(model.weights_to_values(snapshot["weights"]), current_values)
    stored = model_data.load_stored(model_obj, schema.ANIMATOR_EDITS_KEY) if \
        schema.ANIMATOR_EDITS_KEY in model_obj else None
    edited = comparison.merge_edit_mask(frames, edited, None if stored is None else stored["frames"],
                                        None if stored is None else stored["edited"], valid)
    fill = np.where(valid[:, None], 0.0, np.nan)
    weights = comparison.comparison_weights(np.nan_to_num(original) + fill, np.nan_to_num(current) + fill, edited)
    return frames, {panel: model.weights_to_values(w) for panel, w in weights.items()}


def new_comparison_object(name, data, coll, panel, role, model_obj):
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


def _source_extent(face, model_obj) -> tuple[np.ndarray, np.ndarray]:
    source = face if face is not None else model_obj
    corners = apply_matrix(source.matrix_world, np.array(source.bound_box))
    return corners.min(axis=0), corners.max(axis=0)


def respace_panels(coll, step: float) -> None:
    """Move the panels so that panel ``k`` sits ``(k + 1) * step`` beside the bound face (their titles too)."""
    old = float(coll.get(schema.COMPARISON_STEP_KEY, step))
    if abs(step - old) <= 1e-12 * max(abs(step), 1.0):
        return
    for obj in coll.objects:
        panel = obj.get(schema.COMPARISON_PANEL_KEY)
        if panel in comparison.COMPARISON_PANELS and obj.parent is None:
            obj.location.x += (comparison.COMPARISON_PANELS.index(panel) + 1) * (step - old)
    coll[schema.COMPARISON_STEP_KEY] = step


def _write_panel_values(key, model, frames, values, panel, model_obj) -> None:
    blend_data.clear_shape_key_animation(key, model.names)
    blend_data.write_shape_key_values(key, model.names, frames, values,
                                      [component_region(n) for n in model.names],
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
    model = model_data.get_model(model_obj)
    faces = bound_faces(model_obj)
    if display == 'FACE' and not faces:
        raise PreviewError(f"No face mesh is bound to '{model_obj.name}': run Bind Face Mesh first, or show points")
    frames, values = comparison_values(model_obj)
    face = faces[0] if faces else None
    remove_comparison(model_obj)
    coll = bpy.data.collections.new(f"{model_obj.name} Comparison")
    coll[schema.COMPARISON_KEY] = schema.model_ref(model_obj)
    context.scene.collection.children.link(coll)
    lo, hi = _source_extent(face, model_obj)
    step = comparison.panel_frame(lo, hi, VIEWPORT_ASPECT)[0]
    model_key = model_data.model_key(model_obj)
    width = float(hi[0] - lo[0])
    sphere = bpy.data.meshes.new(f"{model_obj.name} Comparison Point")
    _write_icosphere(sphere, 0.012 * width)
    for i, panel in enumerate(comparison.COMPARISON_PANELS):
        offset = Matrix.Translation(((i + 1) * step, 0.0, 0.0))
        copies = []
        if face is not None:
            copy = new_comparison_object(f"{model_obj.name} {panel} face", face.data.copy(), coll, panel, "face",
                                         model_obj)
            copy.matrix_world = offset @ face.matrix_world
            copies.append(copy)
        points = new_comparison_object(f"{model_obj.name} {panel} points", model_obj.data.copy(), coll, panel, "points",
                             model_obj)
        points.matrix_world = offset @ markers_on_face(face, model_obj)
        points.instance_type = 'VERTS'
        points.show_instancer_for_viewport = points.show_instancer_for_render = False
        dot = new_comparison_object(f"{model_obj.name} {panel} point", sphere, coll, panel, "point", model_obj)
        dot.parent = points
        copies.append(points)
        for copy in copies:
            key = copy.data.shape_keys
            if panel == "final":
                blend_data.clear_shape_key_animation(key, model.names)
                blend_data.drive_shape_keys(key, model_key, model.names, 'DRIVERS')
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
    for panel in comparison.COMPARISON_PANELS:
        shown = [o for o in coll.objects if o.get(schema.COMPARISON_PANEL_KEY) == panel and
                 o.get(schema.COMPARISON_ROLE_KEY) in ("face", "points")]
        corners = np.vstack([apply_matrix(o.matrix_world, np.array(o.bound_box)) for o in shown])
        lo, hi = corners.min(axis=0), corners.max(axis=0)
        curve = bpy.data.curves.new(f"{model_obj.name} {panel} label", 'FONT')
        curve.body = comparison.COMPARISON_LABELS[panel]
        curve.align_x, curve.align_y = 'CENTER', 'BOTTOM'
        curve.size = 0.09 * float(hi[0] - lo[0])
        label = new_comparison_object(curve.name, curve, coll, panel, "label", model_obj)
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
    model = model_data.get_model(model_obj)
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
    """Show the original capture, your edit alone and the edit with propagation side by side"""
    bl_idname = "orthoface.show_comparison"
    bl_label = "Show Comparison"
    bl_options = {'REGISTER', 'UNDO'}

    display: EnumProperty(name="Display", items=_DISPLAY, default='FACE',
                          description="Show the three copies as faces (a bound face mesh) or as marker points")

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
    """Delete the side-by-side comparison copies"""
    bl_idname = "orthoface.hide_comparison"
    bl_label = "Remove Comparison"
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


def follow_bind(context, model_obj) -> None:
    """``operators.bind`` calls this after a bind: a comparison made from the previous face is made again from the
    new one, showing what it showed. Raises OrthoFaceError (the bind reports it)."""
    coll = comparison_collection(model_obj)
    if coll is not None:
        build_comparison(context, model_obj, coll.get(schema.COMPARISON_ROLE_KEY, 'FACE'))


classes = (ORTHOFACE_OT_show_comparison, ORTHOFACE_OT_hide_comparison)
_register_classes, _unregister_classes = bpy.utils.register_classes_factory(classes)
_LISTENERS = ((live_ops.PROPAGATION_LISTENERS, follow_propagation), (BIND_LISTENERS, follow_bind))


def register():
    _register_classes()
    for listeners, listener in _LISTENERS:
        if listener not in listeners:
            listeners.append(listener)


def unregister():
    for listeners, listener in _LISTENERS:
        while listener in listeners:
            listeners.remove(listener)
    _unregister_classes()
