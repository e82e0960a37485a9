"""*Render Preview* (``orthoface.render_preview``): the three-panel comparison rendered with a camera framed on it
(orthographic front view, each face centred in its third: ``core.comparison.panel_frame``) and a title over each
panel: a PNG for one frame; a PNG sequence, or a video through Blender's FFmpeg when ``filepath`` ends in
.mp4/.mkv/.avi/.mov, for a range. The output path is checked before anything is made (a ``//`` path in a file
never saved, a missing or unwritable folder); the scene's render settings, camera and current frame are restored
afterwards.
"""

from __future__ import annotations

import os
import tempfile

import bpy
import numpy as np
from bpy.props import EnumProperty, IntProperty, StringProperty

from .. import schema
from ..core import comparison as core_comparison
from . import compat
from .base import ModelProperty, OrthoFaceOperator, find_model_object, object_mode_poll, projected_model_poll
from .bind import PreviewError, apply_matrix, bound_faces
from .comparison import (
    _DISPLAY,
    build_comparison,
    comparison_collection,
    new_comparison_object,
    refresh_comparison,
    respace_panels,
    set_comparison_display,
)

VIDEO_EXTENSIONS = (".mp4", ".mkv", ".avi", ".mov")
ENGINES = {"WORKBENCH": "BLENDER_WORKBENCH", "CYCLES": "CYCLES"}        # Eevee's name: compat.eevee_engine_name()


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
    """The comparison's camera (made once, in the collection), with the panels spaced so that each is centred in
    its third of the image and fills it (``core.comparison.panel_frame``) at the current frame."""
    camera = next((o for o in coll.objects if o.get(schema.COMPARISON_ROLE_KEY) == "camera"), None)
    if camera is None:
        camera = new_comparison_object(f"{model_obj.name} Preview Camera",
                                       bpy.data.cameras.new(f"{model_obj.name} Preview"), coll, "", "camera",
                                       model_obj)
    step = float(coll.get(schema.COMPARISON_STEP_KEY, 0.0))
    depsgraph = bpy.context.evaluated_depsgraph_get()
    extents = []
    for obj in coll.objects:
        panel = obj.get(schema.COMPARISON_PANEL_KEY)
        if obj.get(schema.COMPARISON_ROLE_KEY) in ("face", "points") and not obj.hide_render:
            evaluated = obj.evaluated_get(depsgraph)
            corners = apply_matrix(evaluated.matrix_world, np.array(evaluated.bound_box))
            # Each panel's extent where the first panel is: the largest over the three frames them all alike.
            extents.append(corners - np.array([(core_comparison.COMPARISON_PANELS.index(panel)) * step, 0, 0]))
    corners = np.vstack(extents)
    new_step, scale, centre = core_comparison.panel_frame(corners.min(axis=0), corners.max(axis=0),
                                                          resolution[0] / resolution[1], pixels_wide=resolution[0])
    respace_panels(coll, new_step)
    camera.data.type = 'ORTHO'
    camera.data.ortho_scale = scale
    camera.data.clip_end = max(1000.0, 20.0 * scale)
    camera.location = tuple(centre + np.array([new_step - step, 0.0, 0.0]))   # the first panel moved by that
    camera.rotation_euler = (np.pi / 2, 0.0, 0.0)                     # look along +Y at the face
    return camera


def _light_for_render(scene, coll, model_obj) -> None:
    """Cycles and Eevee need light: a key sun from the camera's side (made once, in the comparison) and a soft
    grey world for the duration of the render."""
    if not any(o.get(schema.COMPARISON_ROLE_KEY) == "light" for o in coll.objects):
        sun = bpy.data.lights.new(f"{model_obj.name} Preview Light", 'SUN')
        sun.energy = 3.0
        light = new_comparison_object(sun.name, sun, coll, "", "light", model_obj)
        light.rotation_euler = (np.pi / 2 - 0.5, 0.0, -0.4)        # from the front, above and to the left
    world = bpy.data.worlds.get("OrthoFace Preview") or bpy.data.worlds.new("OrthoFace Preview")
    world.color = (0.35, 0.35, 0.35)
    if getattr(world, "node_tree", None) is not None:
        background = next((n for n in world.node_tree.nodes if n.type == 'BACKGROUND'), None)
        if background is not None:
            background.inputs["Color"].default_value = (0.35, 0.35, 0.35, 1.0)
    scene.world = world


def output_path(filepath: str, frame_start: int, frame_end: int) -> tuple[str, bool]:
    """(the absolute output path, whether it is a video), checked before anything is made: raises PreviewError
    for an empty path, a ``//`` path in a file never saved, a missing or unwritable folder."""
    if not filepath:
        raise PreviewError("Give a file path for the preview")
    if frame_end < frame_start:
        raise PreviewError(f"The frame range {frame_start}..{frame_end} is empty")
    if filepath.startswith("//") and not bpy.data.filepath:
        raise PreviewError(f"The path '{filepath}' is relative to the .blend file, which was never saved: save the "
                           f"file first, or give an absolute path")
    path = bpy.path.abspath(filepath)
    if os.path.isdir(path):
        raise PreviewError(f"'{path}' is a folder: give a file name")
    video = path.lower().endswith(VIDEO_EXTENSIONS)
    if frame_start == frame_end and not video and not path.lower().endswith(".png"):
        path += ".png"
    folder = os.path.dirname(path) or "."
    if not os.path.isdir(folder):
        raise PreviewError(f"The folder '{folder}' does not exist")
    try:                                  # a probe, not os.access: root passes that for read-only places too
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as error:
        raise PreviewError(f"The folder '{folder}' is not writable ({error.strerror or error})") from None
    return path, video


def render_comparison(context, model_obj, frame_start: int, frame_end: int, filepath: str, engine: str,
                      resolution: tuple[int, int]) -> list[str]:
    """Render the comparison; returns the files written."""
    coll = comparison_collection(model_obj)
    if coll is None:
        raise PreviewError(f"'{model_obj.name}' shows no comparison: run Show Comparison first")
    path, video = output_path(filepath, frame_start, frame_end)
    single = frame_start == frame_end
    identifier = engine_identifier(engine)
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
        try:
            if single and not video:
                bpy.ops.render.render(write_still=True)
                return [path]
            scene.frame_start, scene.frame_end = frame_start, frame_end
            render.use_file_extension = True
            bpy.ops.render.render(animation=True)
        except RuntimeError as error:                  # the disk filled up, the path vanished meanwhile
            raise PreviewError(f"Blender could not render or write '{path}': {error}") from error
        if video:
            return [render.frame_path(frame=frame_start)]
        return [render.frame_path(frame=f) for f in range(frame_start, frame_end + 1)]


_ENGINE_ITEMS = [('WORKBENCH', "Workbench", "Fast solid shading"), ('CYCLES', "Cycles", "Path tracing (slow)"),
                 ('EEVEE', "Eevee", "Real-time engine (slow headless)")]


class ORTHOFACE_OT_render_preview(OrthoFaceOperator, ModelProperty, bpy.types.Operator):
    """Render the side-by-side comparison to an image, an image sequence or a video"""
    bl_idname = "orthoface.render_preview"
    bl_label = "Render Preview"
    bl_options = {'REGISTER', 'UNDO'}          # it makes the comparison and its camera when missing

    frame_start: IntProperty(name="Start", default=-1, description="First frame (-1: the current frame)")
    frame_end: IntProperty(name="End", default=-1, description="Last frame (-1: the start frame)")
    filepath: StringProperty(name="File", default="//orthoface_preview.png", subtype='FILE_PATH',
                             description="PNG for one frame; a prefix for a PNG sequence, or .mp4/.mkv/.avi/.mov "
                                         "for a video")
    engine: EnumProperty(name="Engine", items=_ENGINE_ITEMS, default='WORKBENCH',
                         description="The render engine: Workbench is fast; Cycles and Eevee are slower")
    resolution_x: IntProperty(name="Width", default=1920, min=16, max=16384,
                              description="Width of the rendered image in pixels (the three panels side by side)")
    resolution_y: IntProperty(name="Height", default=640, min=16, max=16384,
                              description="Height of the rendered image in pixels")
    display: EnumProperty(name="Display", items=_DISPLAY + [('CURRENT', "As Shown", "Keep what is shown")],
                          default='CURRENT',
                          description="Faces or marker points in each panel. Face with no face mesh bound renders "
                                      "the points and warns (bind a face mesh for faces)")

    @classmethod
    def poll(cls, context):
        return object_mode_poll(cls, context) and projected_model_poll(cls, context)

    def invoke(self, context, event):
        return context.window_manager.invoke_props_dialog(self, width=420)

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.prop(self, "filepath")            # FILE_PATH: its folder button opens the file browser
        col = layout.column(align=True)
        col.prop(self, "frame_start")
        col.prop(self, "frame_end")
        layout.prop(self, "engine")
        col = layout.column(align=True)
        col.prop(self, "resolution_x")
        col.prop(self, "resolution_y")
        layout.prop(self, "display")

    def run(self, context):
        model_obj = find_model_object(context, self.model)
        start = context.scene.frame_current if self.frame_start < 0 else self.frame_start
        end = start if self.frame_end < 0 else self.frame_end
        output_path(self.filepath, start, end)                      # before the comparison is made
        if comparison_collection(model_obj) is None:
            build_comparison(context, model_obj, 'FACE' if bound_faces(model_obj) else 'POINTS')
        coll = comparison_collection(model_obj)
        if self.display != 'CURRENT':
            set_comparison_display(coll, self.display)
        # A render is still useful with points: fall back, and say so (a batch render is not lost to a refusal).
        fell_back = self.display == 'FACE' and coll.get(schema.COMPARISON_ROLE_KEY) != 'FACE'
        written = render_comparison(context, model_obj, start, end, self.filepath, self.engine,
                                    (self.resolution_x, self.resolution_y))
        what = written[0] if len(written) == 1 else f"{len(written)} frames ({written[0]} …)"
        self.report({'INFO'}, f"Rendered the comparison of '{model_obj.name}' to {what}")
        if fell_back:
            self.report({'WARNING'}, f"No face mesh is bound to '{model_obj.name}': rendered the marker points "
                                     f"instead of faces (run Bind Face Mesh, then Show Comparison, for faces)")
        return {'FINISHED'}


classes = (ORTHOFACE_OT_render_preview,)
register, unregister = bpy.utils.register_classes_factory(classes)
