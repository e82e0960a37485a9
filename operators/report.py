"""The quality report of a model: figures from ``core.report`` on the take the model was projected from (or
built on), written as ``report.md``, ``report.json`` and PNG plots into a folder.

The take's marker keys are read in bulk in Blender units (file metres times the import scale, as the model was
fitted), so the report converts to millimetres with the take's scale. The curve fit's key counts come from what
Fit Curves recorded on the model object (``operators.control_curves.curve_record``).
"""

from __future__ import annotations

import os
from pathlib import Path

import bpy
from bpy.props import StringProperty

from .. import schema
from ..core import planning
from ..core import report as core_report
from . import blend_data, provenance, take_data
from . import control_curves as curves_ops
from . import model as model_ops
from .base import (
    ModelError,
    ModelProperty,
    OrthoFaceError,
    OrthoFaceOperator,
    find_model_object,
    projected_model_poll,
)

# With no folder given, the report goes here (next to the .blend). Kept out of the property's default: a '//'
# path property needs a flag Blender 4.2 lacks.
DEFAULT_FOLDER = "//orthoface_report"
def report_take(obj):
    """The take collection the report of model object ``obj`` is about: the projected one, else the fit one."""
    coll = provenance.projected_take(obj)                # by id: a renamed take is still found
    if coll is not None:
        return coll
    name = str(obj.get(schema.PROJECTION_TAKE_KEY, "") or obj.get(schema.MODEL_TAKE_KEY, ""))
    coll = bpy.data.collections.get(name)
    if not schema.is_take(coll):
        raise ModelError(f"Model '{obj.name}' has no take to report on (its take '{name}' is gone)")
    return coll


def curve_fit_stats(obj) -> dict | None:
    """The curve fit's figures for the report: what Fit Curves recorded for the current projection (None when
    nothing is fitted, or the fit was baked back to dense keys)."""
    record = curves_ops.curve_record(obj)
    if not record or not record["regions"] or not record["dense_keys"]:
        return None
    return {"keys_before": record["dense_keys"], "keys_after": record["control_keys"],
            "tolerance_mm": record["tolerance"], "regions_fitted": len(record["regions"])}


def edited_weights(obj, model, frames):
    """The weights the model's shape keys play now on ``frames`` (each curve clamped to its slider, as Blender
    shows it), or None when the model has no shape keys: the report's naturalness beside the captured take."""
    key = model_ops.model_key(obj)
    if key is None:
        return None
    keyed = blend_data.read_shape_key_values(key, model.names, frames)
    return model.values_to_weights(planning.displayed_values(keyed, *model_ops.slider_ranges(key, model.names)))


def report_directory(path: str) -> Path:
    """``path`` made absolute (``//`` is the .blend's folder); refuses a relative path in an unsaved file."""
    if not path:
        path = DEFAULT_FOLDER
    if path.startswith("//") and not bpy.data.filepath:
        raise OrthoFaceError("Save the .blend first, or choose a folder for the report")
    return Path(bpy.path.abspath(path))


def write_model_report(context, model_name: str, directory: str) -> tuple[object, dict]:
    """Compute the report of model ``model_name`` and write it into ``directory``; returns (model object,
    written files by kind). Raises OrthoFaceError, having written nothing, on bad input."""
    obj = find_model_object(context, model_name)
    model = model_ops.get_model(obj)
    coll = report_take(obj)
    markers = take_data.required_markers(coll, ModelError)
    frames = take_data.take_sample_frames(coll, markers)
    positions = take_data.read_take_positions(coll, markers, frames)
    info = schema.read_take_info(coll)
    labels = [schema.marker_label(marker) for marker in markers]
    try:
        figures = core_report.quality_figures(
            model, positions, labels, take_data.take_rate(info, context.scene), take_name=coll.name, frames=frames,
            curve_fit=curve_fit_stats(obj), scale=info.scale, edited_weights=edited_weights(obj, model, frames))
    except ValueError as error:
        raise ModelError(f"Cannot report on '{obj.name}' with take '{coll.name}': {error}") from error
    folder = report_directory(directory)
    try:
        return obj, core_report.write_report(figures, folder)
    except OSError as error:
        raise OrthoFaceError(f"Cannot write the report into {folder}: {error.strerror or error}") from error


class ORTHOFACE_OT_write_report(OrthoFaceOperator, ModelProperty, bpy.types.Operator):
    """Write the model's quality report (Markdown, JSON and plots) into a folder"""
    bl_idname = "orthoface.write_report"
    bl_label = "Write Quality Report"
    bl_options = {'REGISTER'}          # writes files, changes no data: nothing to undo

    directory: StringProperty(name="Folder", subtype='DIR_PATH', default="",
                              description="Folder for report.md, report.json and the plots (empty: "
                                          "'orthoface_report' next to the .blend)")
    filter_folder: bpy.props.BoolProperty(default=True, options={'HIDDEN', 'SKIP_SAVE'})

    @classmethod
    def poll(cls, context):
        return projected_model_poll(cls, context)

    def invoke(self, context, event):
        if not self.directory and bpy.data.filepath:
            self.directory = bpy.path.abspath(DEFAULT_FOLDER) + os.sep
        context.window_manager.fileselect_add(self)
        return {'RUNNING_MODAL'}

    def run(self, context):
        obj, paths = write_model_report(context, self.model, self.directory)
        folder = os.path.dirname(paths["markdown"])
        self.report({'INFO'}, f"Wrote the quality report of '{obj.name}' to {folder} "
                              f"({', '.join(p.name for p in paths.values())})")
        return {'FINISHED'}


classes = (ORTHOFACE_OT_write_report,)
register, unregister = bpy.utils.register_classes_factory(classes)
