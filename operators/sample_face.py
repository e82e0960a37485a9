"""*Add Sample Face* (``orthoface.add_sample_face``): the sample face (``core.sample_face``: ICT-FaceKit, MIT) at the
3D cursor, in metres, facing -Y like an imported take, with eyeballs and a mouth cavity (separate parts, still) and
its 51 ARKit shape keys (``jawOpen``, ``eyeBlinkLeft``, ...; sliders 0..1): a ready ARKit character, and a face
to bind (*Bind Face Mesh* with it selected).
"""

from __future__ import annotations

import bpy
import numpy as np

from ..core import sample_face
from . import blend_data
from .base import OrthoFaceOperator, object_mode_poll
from .bind import PreviewError, colour_looks, link_object

SAMPLE_FACE_NAME = "Sample Face"


def add_sample_face(context, name: str = SAMPLE_FACE_NAME):
    """The sample face object at the 3D cursor: metres, facing -Y, eyeballs and mouth cavity, 51 ARKit keys."""
    face = sample_face.load_sample_face()
    preview = sample_face.preview_face(face)
    mesh = bpy.data.meshes.new(name)
    blend_data.set_mesh_geometry(mesh, preview.vertices, preview.triangles)
    colour_looks(mesh, preview.looks, sample_face.LOOK_NAMES)
    obj = bpy.data.objects.new(name, mesh)
    link_object(context, obj, None)
    obj.location = context.scene.cursor.location
    deltas = np.zeros((len(face.expression_names),) + preview.vertices.shape)
    deltas[:, :len(face.vertices)] = face.deltas                     # eyeballs and mouth cavity stay still
    blend_data.add_shape_keys(obj, face.expression_names, preview.vertices[None] + deltas, slider_min=0.0,
                              slider_max=1.0)
    return obj


class ORTHOFACE_OT_add_sample_face(OrthoFaceOperator, bpy.types.Operator):
    """Add the sample face (ICT-FaceKit, MIT) at the 3D cursor, facing -Y as a take does, with 51 ARKit shape keys"""
    bl_idname = "orthoface.add_sample_face"
    bl_label = "Add Sample Face"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        return object_mode_poll(cls, context)

    def run(self, context):
        try:
            obj = add_sample_face(context)
        except ValueError as error:                                  # a damaged data/ict_face.npz
            raise PreviewError(str(error)) from error
        for selected in context.selected_objects:                    # as Blender's own Add operators leave it
            selected.select_set(False)
        obj.select_set(True)
        context.view_layer.objects.active = obj
        self.report({'INFO'}, f"Added '{obj.name}': {len(obj.data.vertices):,} vertices, "
                              f"{len(obj.data.shape_keys.key_blocks) - 1} ARKit shape keys ({sample_face.ATTRIBUTION})")
        return {'FINISHED'}


classes = (ORTHOFACE_OT_add_sample_face,)
register, unregister = bpy.utils.register_classes_factory(classes)
