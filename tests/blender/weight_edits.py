"""What the live and Propagate Edits tests share: edits of a model's weight curves made as the Graph Editor makes
them (the projected take is conftest's ``projected_demo``)."""

import bpy
import numpy as np

FRAMES = np.arange(1, 121, dtype=float)


def curves(obj, blend_data, names, frames=FRAMES):
    return blend_data.read_shape_key_values(obj.data.shape_keys, names, frames)


def fcurve_of(obj, blend_data, name):
    return blend_data.find_fcurve(obj.data.shape_keys, blend_data.shape_key_data_path(name))


def edit_keys(obj, blend_data, model, region, frames, amount, component=0):
    """Raise ``region``'s blendshape by ``amount`` σ on ``frames``: what dragging its keys in the Graph Editor
    does (values set through RNA, which tags the depsgraph as the editor does). Returns its name."""
    name = model.names[model.region_components[region][component]]
    fcurve = fcurve_of(obj, blend_data, name)
    key_frames, values = blend_data.read_fcurve_keys(fcurve)
    for index in np.flatnonzero(np.isin(key_frames, frames)):
        point = fcurve.keyframe_points[int(index)]
        point.co = (point.co[0], point.co[1] + amount)
    return name


def update():
    """What the editor's change does next: a depsgraph update (headless, the handlers run on it)."""
    bpy.context.view_layer.update()


def sigma_propagate(model, before_values, after_values, **kwargs):
    sigma = model.standard_deviations
    return model.propagate(before_values * sigma, after_values * sigma, **kwargs) / sigma
