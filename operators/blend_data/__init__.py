"""The only bpy <-> numpy adapters of OrthoFace: F-curves, actions, slots and channelbags, in bulk.

Every read and write of animation data in the add-on goes through this module, so there is one place that
knows the two action APIs Blender has had since 4.2:

* **legacy** (Blender 4.2 / 4.3): ``action.fcurves`` and ``action.groups``; one action per animated ID.
* **layered** (Blender 4.4+, the only one in 5.0): an action holds *slots*; an ID plays one slot
  (``anim_data.action_slot``); the slot's F-curves live in a *channelbag* of the action's first keyframe strip
  (``compat.ensure_channelbag``). Several IDs may share one action, each with its own slot.

Rules kept here:

* Bulk only: keys are written with ``keyframe_points.add(n)`` + ``foreach_set("co")`` (+ ``"interpolation"``)
  and read with ``foreach_get``; never ``keyframe_insert`` or a Python loop over keys.
* Interpolation codes are written as ``uint8`` arrays: that matches Blender's raw storage and takes Blender's
  fast path (an ``int32`` array is ~20x slower there).
* ``fcurve.update()`` (sort + handle recalculation, about twice the cost of writing ``co``) is called only when it
  is needed: when the keys are not strictly increasing in frame, or use BEZIER (or easing) interpolation. Keys that
  are sorted, unique and LINEAR/CONSTANT are evaluated by Blender without looking at their handles (this is what
  Blender's own ``anim_utils`` baking does); their handles are left at Blender's defaults and are recalculated by
  Blender's editors as soon as a key is edited. Pass ``recalc_handles=True`` to force the update.
* Frames and values cross as float64 numpy arrays; Blender stores both as float32.

The package, one module per kind of data (import from the package: ``from . import blend_data``):

* :mod:`.actions`: actions, slots, channelbags, F-curve lookup and creation, clean-up of half-made data;
* :mod:`.keys`: one F-curve's keys and handles in bulk, sampling, the marker empties' location curves, and the
  incremental reads and writes of live mode;
* :mod:`.shape_keys`: shape-key value curves, mesh and shape-key coordinates, key-block values and slider ranges;
* :mod:`.id_properties`: arrays stored in ID properties (:mod:`core.codec`), and their in-place updates;
* :mod:`.key_memory` (used as ``blend_data.key_memory``): live mode's zero-copy comparison of a curve's keys in
  Blender's memory (checked against RNA), and its key-by-key splice of a refitted span.
"""


from . import key_memory
from .actions import (
    LAYERED_ACTIONS,
    action_fcurves,
    assign_action,
    channelbag,
    ensure_action,
    ensure_fcurve,
    fcurve_collection,
    find_fcurve,
    remove_fcurves,
    remove_ids,
)
from .id_properties import (
    load_arrays,
    set_stored_tag,
    store_arrays,
    stored_array_entry,
    stored_tag,
    update_stored_rows,
)
from .keys import (
    KEY_BY_KEY_LIMIT,
    FCurveSpec,
    gap_interpolation,
    handle_type_code,
    insert_keys,
    interpolation_code,
    key_frame_span,
    keys_on_frames,
    map_fcurve_values,
    read_co_into,
    read_fcurve_handle_types,
    read_fcurve_handles,
    read_fcurve_interpolation,
    read_fcurve_keys,
    read_key_shape,
    read_locations,
    sample_fcurve,
    sample_fcurves,
    set_fcurve_handles,
    set_free_handles,
    set_key_values,
    sort_keys,
    write_bezier_keys,
    write_fcurves,
    write_keys,
    write_locations,
)
from .shape_keys import (
    add_shape_keys,
    clear_shape_key_animation,
    drive_shape_keys,
    key_block_ranges,
    key_block_values,
    read_shape_key_values,
    set_key_block_ranges,
    set_mesh_geometry,
    set_shape_key_coordinates,
    set_vertex_positions,
    shape_key_coordinates,
    shape_key_data_path,
    vertex_positions,
    write_shape_key_values,
)

__all__ = [
    "key_memory",
    "LAYERED_ACTIONS",
    "action_fcurves",
    "assign_action",
    "channelbag",
    "ensure_action",
    "ensure_fcurve",
    "fcurve_collection",
    "find_fcurve",
    "remove_fcurves",
    "remove_ids",
    "load_arrays",
    "set_stored_tag",
    "store_arrays",
    "stored_array_entry",
    "stored_tag",
    "update_stored_rows",
    "KEY_BY_KEY_LIMIT",
    "FCurveSpec",
    "gap_interpolation",
    "handle_type_code",
    "insert_keys",
    "interpolation_code",
    "key_frame_span",
    "map_fcurve_values",
    "keys_on_frames",
    "read_co_into",
    "read_fcurve_handle_types",
    "read_fcurve_handles",
    "read_fcurve_interpolation",
    "read_fcurve_keys",
    "read_key_shape",
    "read_locations",
    "sample_fcurve",
    "sample_fcurves",
    "set_fcurve_handles",
    "set_free_handles",
    "set_key_values",
    "sort_keys",
    "write_bezier_keys",
    "write_fcurves",
    "write_keys",
    "write_locations",
    "add_shape_keys",
    "clear_shape_key_animation",
    "drive_shape_keys",
    "key_block_ranges",
    "key_block_values",
    "read_shape_key_values",
    "set_key_block_ranges",
    "set_mesh_geometry",
    "set_shape_key_coordinates",
    "set_vertex_positions",
    "shape_key_coordinates",
    "shape_key_data_path",
    "vertex_positions",
    "write_shape_key_values",
]
