"""A model object's stored data: the decoded-model lookup (:func:`get_model`, cached), the checked reads of its
stored arrays, its Key datablock and slider ranges, and whether its projection is current.

Every operator module that works on a model object imports this (never :mod:`operators.model`, which builds,
projects and bakes), so the import graph stays acyclic: ``model`` -> ``backups`` -> ``snapshot`` -> here.
"""

import bpy
import numpy as np

from .. import schema
from ..core import planning
from ..core.model import OrthoBlendshapeModel
from . import blend_data
from .base import ModelError, has_projection  # noqa: F401  (asked of model objects here, with the rest)

_CACHE: dict[int, tuple[str, OrthoBlendshapeModel]] = {}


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
    remember_model(obj, token, model)
    return model


def remember_model(obj, token: str, model: OrthoBlendshapeModel) -> None:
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


def forget_all_models() -> None:
    """Drop every decoded model (a file was loaded, or the add-on unregistered)."""
    _CACHE.clear()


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
