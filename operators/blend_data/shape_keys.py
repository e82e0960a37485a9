"""Shape keys and meshes: shape-key value F-curves, mesh and shape-key coordinates, the key blocks' values and
slider ranges, in bulk (the face model's data, :mod:`operators.model`), and the drivers that make a bound face's
shape keys follow the model's (:mod:`operators.bind`, :mod:`operators.comparison`)."""

from collections.abc import Sequence

import bpy
import numpy as np

from .actions import LAYERED_ACTIONS
from .keys import FCurveSpec, sample_fcurves, write_fcurves


def shape_key_data_path(name: str) -> str:
    """``key_blocks["<name>"].value``: the data path of a shape key's value on its Key datablock."""
    return f'key_blocks["{bpy.utils.escape_identifier(name)}"].value'


def write_shape_key_values(key, names: Sequence[str], frames, values, groups: Sequence[str], *,
                           action_name: str | None = None) -> list:
    """Key the shape-key values ``values`` (F, K) at ``frames`` (F,) on the Key datablock ``key``, one F-curve per
    name (channel group ``groups[k]``), in bulk. NaN values get no key. Returns the F-curves."""
    frames = np.asarray(frames, dtype=np.float64).ravel()
    values = np.asarray(values, dtype=np.float64)
    if values.shape != (frames.size, len(names)):
        raise ValueError(f"write_shape_key_values: values {values.shape} do not match "
                         f"{frames.size} frames x {len(names)} shape keys")
    specs = []
    for k, name in enumerate(names):
        column = values[:, k]
        valid = ~np.isnan(column)
        specs.append(FCurveSpec(shape_key_data_path(name), 0, frames[valid], column[valid], groups[k]))
    return write_fcurves(key, specs, action_name=action_name)


def read_shape_key_values(key, names: Sequence[str], frames) -> np.ndarray:
    """(F, K) values of the shape keys ``names`` at ``frames``: the F-curves sampled in bulk
    (:func:`sample_fcurves`); a key without an F-curve (or without keys) holds its current value."""
    frames = np.asarray(frames, dtype=np.float64).ravel()
    out = sample_fcurves(key, [(shape_key_data_path(name), 0) for name in names], frames)
    for k, name in enumerate(names):
        if np.isnan(out[:, k]).all():
            block = key.key_blocks.get(name)
            out[:, k] = block.value if block is not None else np.nan
    return out


def set_mesh_geometry(mesh, positions, triangles=None) -> None:
    """Fill an empty ``mesh`` with vertices ``positions`` (N, 3) and triangle faces ``triangles`` (T, 3), in bulk."""
    positions = np.asarray(positions, dtype=np.float32).reshape(-1, 3)
    triangles = np.zeros((0, 3), dtype=np.int32) if triangles is None else \
        np.asarray(triangles, dtype=np.int32).reshape(-1, 3)
    mesh.vertices.add(positions.shape[0])
    mesh.vertices.foreach_set("co", positions.ravel())
    if triangles.shape[0]:
        mesh.loops.add(triangles.size)
        mesh.loops.foreach_set("vertex_index", triangles.ravel())
        mesh.polygons.add(triangles.shape[0])
        mesh.polygons.foreach_set("loop_start", np.arange(0, triangles.size, 3, dtype=np.int32))
        mesh.polygons.foreach_set("loop_total", np.full(triangles.shape[0], 3, dtype=np.int32))
    mesh.update(calc_edges=True)
    mesh.validate(verbose=False)


def vertex_positions(mesh) -> np.ndarray:
    """(N, 3) float64 vertex coordinates of ``mesh``, in bulk."""
    buffer = np.empty(3 * len(mesh.vertices), dtype=np.float32)
    mesh.vertices.foreach_get("co", buffer)
    return buffer.reshape(-1, 3).astype(np.float64)


def add_shape_keys(obj, names: Sequence[str], coordinates, *, slider_min: float = -5.0,
                   slider_max: float = 5.0) -> list:
    """Give ``obj`` (a mesh object without shape keys) a Basis and one shape key per name, the key's vertex
    coordinates ``coordinates[k]`` (K, N, 3) written in bulk. Returns the new key blocks (Basis excluded)."""
    coordinates = np.asarray(coordinates, dtype=np.float32)
    obj.shape_key_add(name="Basis", from_mix=False)
    blocks = []
    for k, name in enumerate(names):
        block = obj.shape_key_add(name=name, from_mix=False)
        block.data.foreach_set("co", coordinates[k].ravel())
        block.slider_min, block.slider_max = slider_min, slider_max
        block.value = 0.0
        blocks.append(block)
    obj.data.update()
    return blocks


def shape_key_coordinates(block) -> np.ndarray:
    """(N, 3) float64 coordinates of a shape key block, in bulk."""
    buffer = np.empty(3 * len(block.data), dtype=np.float32)
    block.data.foreach_get("co", buffer)
    return buffer.reshape(-1, 3).astype(np.float64)


def key_block_values(key, buffer: np.ndarray | None = None) -> np.ndarray:
    """Every key block's current ``value`` (float32, Basis first) in one ``foreach_get``."""
    blocks = key.key_blocks
    if buffer is None or buffer.size != len(blocks):
        buffer = np.empty(len(blocks), dtype=np.float32)
    blocks.foreach_get("value", buffer)
    return buffer


def key_block_ranges(key) -> tuple[np.ndarray, np.ndarray]:
    """``(slider_min, slider_max)`` of every key block (Basis first), in bulk: Blender clamps ``value`` to them."""
    blocks = key.key_blocks
    low, high = np.empty(len(blocks), dtype=np.float32), np.empty(len(blocks), dtype=np.float32)
    blocks.foreach_get("slider_min", low)
    blocks.foreach_get("slider_max", high)
    return low.astype(np.float64), high.astype(np.float64)


def set_key_block_ranges(key, names: Sequence[str], low, high) -> None:
    """Set the ``slider_min``/``slider_max`` of the key blocks ``names`` (only those that differ)."""
    for name, lo, hi in zip(names, np.asarray(low, np.float64).tolist(), np.asarray(high, np.float64).tolist(),
                            strict=True):
        block = key.key_blocks[name]
        if lo < block.slider_max:            # Blender keeps slider_min below slider_max: set the safe one first
            block.slider_min, block.slider_max = lo, hi
        else:
            block.slider_max, block.slider_min = hi, lo


def set_shape_key_coordinates(block, coordinates) -> None:
    """Set a shape key block's (N, 3) vertex coordinates, in bulk."""
    block.data.foreach_set("co", np.asarray(coordinates, dtype=np.float32).ravel())


def set_vertex_positions(mesh, positions) -> None:
    """Set ``mesh``'s (N, 3) vertex coordinates, in bulk."""
    mesh.vertices.foreach_set("co", np.asarray(positions, dtype=np.float32).ravel())


def drive_shape_keys(face_key, model_key, names: Sequence[str], driving: str) -> None:
    """Make ``face_key``'s blocks ``names`` follow ``model_key``'s: one driver each ('DRIVERS': a SUM of one
    variable, no Python expression: the fast path) or the model key's own action and slot ('ACTION'). Drivers and
    a shared action from an earlier call are removed first (a shared action is only ever ours, never the user's).
    'ACTION' needs ``model_key`` to have an action (ValueError otherwise)."""
    if face_key.animation_data is not None:
        for name in names:
            face_key.key_blocks[name].driver_remove("value")
        shared = model_key.animation_data.action if model_key.animation_data is not None else None
        if face_key.animation_data.action is not None and face_key.animation_data.action == shared:
            face_key.animation_data.action = None
    if driving == 'ACTION':
        source = model_key.animation_data
        if source is None or source.action is None:
            raise ValueError(f"'{model_key.user.name}' has no shape-key action to share")
        target = face_key.animation_data or face_key.animation_data_create()
        target.action = source.action
        if LAYERED_ACTIONS:
            target.action_slot = source.action_slot
        return
    for name in names:
        driver = face_key.key_blocks[name].driver_add("value").driver
        driver.type = 'SUM'
        variable = driver.variables.new()
        variable.name, variable.type = "weight", 'SINGLE_PROP'
        variable.targets[0].id_type = 'KEY'
        variable.targets[0].id = model_key
        variable.targets[0].data_path = shape_key_data_path(name)


def clear_shape_key_animation(key, names: Sequence[str]) -> None:
    """Remove the drivers of ``key``'s blocks ``names`` and unassign its action (before a comparison panel's own
    keys are written)."""
    if key.animation_data is not None:
        for name in names:
            key.key_blocks[name].driver_remove("value")
        key.animation_data.action = None
