"""The custom-property schema of OrthoFace data in a .blend: the only module that reads or writes these keys.

Everything is a plain custom property, so a .blend stays readable without the add-on. Defaults apply to a
property that is missing (a take made by hand, or by an older version).

**Take** (a collection, :class:`TakeInfo`):

=============================  ==========================================================================
``orthoface_take``             True: this collection is a take
``orthoface_rate``             capture rate in Hz (float; 0 = unknown, the scene's rate is used)
``orthoface_first_frame``      the file's first frame number (int)
``orthoface_n_frames``         number of samples (int)
``orthoface_frame_start``      Blender frame of sample 0 (float)
``orthoface_frame_step``       Blender frames per sample (float; 1.0 when the scene rate was set)
``orthoface_up_axis``          'Y' or 'Z': the file's up axis (how to convert back on export); default
                               ``core.axes.DEFAULT_UP_AXIS`` ('Y'), the import default
``orthoface_scale``            the import scale (Blender metres = file metres x scale)
``orthoface_source_path``      the file it came from; ``orthoface_source_units`` its units ('mm', ...)
``orthoface_stabilized``       True once head motion was removed; then also ``orthoface_reference_markers``
                               (list of labels) and ``orthoface_reference_frame`` (sample index)
``orthoface_head_take``        a baked take: the (stabilised) take whose head empty it shares
``orthoface_baked_from``       a baked take: the model object it was baked from
=============================  ==========================================================================

Sample ``i`` of a take sits on Blender frame ``frame_start + i * frame_step``.

**Markers and head.** A marker is an empty in the take with ``orthoface_role = "marker"``,
``orthoface_label`` (the file's label; the object's name may differ, e.g. "Chin.001"), ``orthoface_index``
(its column in the file) and, once assigned, ``orthoface_region`` (one of ``core.regions.REGION_NAMES``; no
property = unassigned). The head empty made by stabilisation has ``orthoface_role = "head"``.

**Model object** (a mesh): ``orthoface_model`` (``model.to_dict()`` encoded by ``core.codec``),
``orthoface_model_token`` (a fresh id per build), ``orthoface_model_take``; after Project Take
``orthoface_projection`` (+ ``_token``, ``_take``) and ``orthoface_weights_snapshot``; after a bake
``orthoface_last_bake``; ``orthoface_projection_state`` (JSON: the take's stabilisation, marker set and frame
range when it was projected, :func:`core.validation.take_state`). Every key starts with :data:`PREFIX`, so a
rebuild clears them all (:func:`clear_model_data`) but one: ``orthoface_model_id``, the model's identity.

**Identity.** Project Take stores the take's ``orthoface_take_id`` (made then, on the collection) in the model's
``orthoface_projection_take_id``, so a renamed take is still the projected one (:func:`take_ref`). What refers to a
model object (its weights backups, a bound face mesh, the face comparison) stores its ``orthoface_model_id`` (a
uuid made at the first build, kept by rebuilds and renames; :func:`model_ref`, :func:`refers_to`), not its name; a
tag written before ids existed (a name) still matches by name. A duplicate of the object (Shift+D, Alt+D) copies
the id: it is recognised as the same model, sharing its backups.
"""

import json
import uuid
from dataclasses import dataclass, field, fields

from .core.axes import DEFAULT_UP_AXIS
from .core.regions import REGION_NAMES

PREFIX = "orthoface_"

TAKE_KEY = PREFIX + "take"
ROLE_KEY = PREFIX + "role"
LABEL_KEY = PREFIX + "label"
INDEX_KEY = PREFIX + "index"
REGION_KEY = PREFIX + "region"
MARKER_ROLE, HEAD_ROLE = "marker", "head"
# On a marker filled by Fill Gaps (operators/gapfill.py): core.codec arrays holding the sample indices the last
# fill keyed ("samples") and the marker's location keys from before its first fill ("frames0", "values0",
# "codes0", ... per axis), so a fill can be restored exactly or redone with other settings.
FILL_KEY = PREFIX + "fill"

MODEL_KEY = PREFIX + "model"
TOKEN_KEY = PREFIX + "model_token"
MODEL_TAKE_KEY = PREFIX + "model_take"
PROJECTION_KEY = PREFIX + "projection"
PROJECTION_TOKEN_KEY = PREFIX + "projection_token"
PROJECTION_TAKE_KEY = PREFIX + "projection_take"
LAST_BAKE_KEY = PREFIX + "last_bake"
# The weights as last written to the shape-key curves (frames, valid, weights): what propagation compares the
# curves against to see what the animator changed. Kept apart from the (large) projection.
SNAPSHOT_KEY = PREFIX + "weights_snapshot"
# Face previews (operators/preview.py). On a model object: the weights the animator changed by hand (frames, (F, K)
# bool ``edited``), accumulated over propagations, and how many propagations ran (what the comparison follows).
ANIMATOR_EDITS_KEY = PREFIX + "animator_edits"
PROPAGATION_COUNT_KEY = PREFIX + "propagation_count"
# On a face mesh bound to a model: the model object's name, its build token, how it was aligned (text), and
# whether 'DRIVERS' or a shared 'ACTION' drive its shape keys.
FACE_MODEL_KEY = PREFIX + "face_model"
FACE_TOKEN_KEY = PREFIX + "face_token"
FACE_ALIGNMENT_KEY = PREFIX + "face_alignment"
FACE_DRIVING_KEY = PREFIX + "face_driving"
FACE_ALIGNMENT_MATRIX_KEY = PREFIX + "face_alignment_matrix"   # 16 floats: markers (mesh space) → on the surface
# On the comparison collection and its objects: the model object's name; on each copy its panel
# ('original' | 'edit' | 'final') and what it shows ('face' | 'points' | 'label' | 'camera').
COMPARISON_KEY = PREFIX + "comparison"
COMPARISON_PANEL_KEY = PREFIX + "comparison_panel"
COMPARISON_ROLE_KEY = PREFIX + "comparison_role"
COMPARISON_STEP_KEY = PREFIX + "comparison_step"      # on the collection: the panels' spacing (metres)
# Catmull-Rom control curves (operators/control_curves.py): which regions are fitted, at what tolerance, key counts,
# the dense backup action's name, and the projection token they belong to.
CURVES_KEY = PREFIX + "curves"
# On a model object: the frame whose captured pose is the model's rest (slider 0; operators/animator_tools.py).
NEUTRAL_FRAME_KEY = PREFIX + "neutral_frame"
# On a ghost of the original capture (operators/view_tools.py): the model object's name.
GHOST_KEY = PREFIX + "ghost_of"
# True once propagation wrote edited weights after the last Project Take (Project Take / Build Model then ask).
EDITED_KEY = PREFIX + "weights_edited"
# On a backup action of a model's weights (operators/backups.py): the model object's name, why and when it was kept.
BACKUP_OF_KEY = PREFIX + "backup_of"
BACKUP_REASON_KEY = PREFIX + "backup_reason"
BACKUP_TIME_KEY = PREFIX + "backup_time"
# A model object's identity (a uuid, kept by rebuilds and renames), and the state of its take it was projected from.
MODEL_ID_KEY = PREFIX + "model_id"
PROJECTION_STATE_KEY = PREFIX + "projection_state"
# A take's identity (made when a model is projected from it) and, on the model, the projected take's.
TAKE_ID_KEY = PREFIX + "take_id"
PROJECTION_TAKE_ID_KEY = PREFIX + "projection_take_id"
# On a character retargeted onto (operators/retarget.py): the sample frames and a per-frame signature of the markers
# it was solved from (so a new retarget rewrites only the frames that changed), and the settings (JSON) used.
RETARGET_KEY = PREFIX + "retarget"
RETARGET_SETTINGS_KEY = PREFIX + "retarget_settings"


# ----------------------------------------------------------------------------------------------------------
# Takes

@dataclass
class TakeInfo:
    """A take collection's properties (see the module docstring); each field is stored as ``PREFIX + name``."""

    rate: float = 0.0
    first_frame: int = 1
    n_frames: int = 0
    frame_start: float = 1.0
    frame_step: float = 1.0
    up_axis: str = DEFAULT_UP_AXIS
    scale: float = 1.0
    source_path: str = ""
    source_units: str = "m"
    stabilized: bool = False
    reference_markers: list = field(default_factory=list)
    reference_frame: int = 0
    head_take: str = ""
    baked_from: str = ""


_CONVERT = {"float": float, "int": int, "str": str, "bool": bool, "list": lambda v: [str(s) for s in v]}


def is_take(collection) -> bool:
    return collection is not None and bool(collection.get(TAKE_KEY, False))


def read_take_info(collection) -> TakeInfo:
    """The take's properties, defaults for the missing ones."""
    info = TakeInfo()
    for f in fields(TakeInfo):
        key = PREFIX + f.name
        if key in collection:
            setattr(info, f.name, _CONVERT[f.type if isinstance(f.type, str) else f.type.__name__](collection[key]))
    return info


def write_take_info(collection, info: TakeInfo) -> None:
    """Mark ``collection`` as a take and store every field of ``info``."""
    collection[TAKE_KEY] = True
    for f in fields(TakeInfo):
        value = getattr(info, f.name)
        if isinstance(value, list) and not value:
            continue                # an empty list reads back as the default; ID properties want a type
        collection[PREFIX + f.name] = list(value) if isinstance(value, list) else value


def set_take_fields(collection, **values) -> None:
    """Store some fields of a take (names of :class:`TakeInfo` fields)."""
    names = {f.name for f in fields(TakeInfo)}
    for name, value in values.items():
        if name not in names:
            raise KeyError(f"TakeInfo has no field {name!r}")
        collection[PREFIX + name] = list(value) if isinstance(value, list | tuple) else value


# ----------------------------------------------------------------------------------------------------------
# Markers and the head empty

def is_marker(obj) -> bool:
    return obj is not None and obj.get(ROLE_KEY) == MARKER_ROLE


def is_head(obj) -> bool:
    return obj is not None and obj.get(ROLE_KEY) == HEAD_ROLE


def make_marker(obj, label: str, index: int) -> None:
    obj[ROLE_KEY] = MARKER_ROLE
    obj[LABEL_KEY] = label
    obj[INDEX_KEY] = int(index)


def make_head(obj) -> None:
    obj[ROLE_KEY] = HEAD_ROLE


def marker_label(obj) -> str:
    return str(obj.get(LABEL_KEY, obj.name))


def marker_index(obj) -> int:
    return int(obj.get(INDEX_KEY, 0))


def marker_region(obj) -> str:
    """The region of marker ``obj`` ('' when unassigned or not a known region)."""
    region = obj.get(REGION_KEY, "")
    return region if region in REGION_NAMES else ""


def store_marker_region(obj, region: str) -> None:
    """Store ``region`` on ``obj`` ('' unassigns)."""
    if region:
        obj[REGION_KEY] = region
    elif REGION_KEY in obj:
        del obj[REGION_KEY]


# ----------------------------------------------------------------------------------------------------------
# Model objects

def is_model_object(obj) -> bool:
    """The one answer to "is this an OrthoFace model object": a mesh with a build token and a stored model."""
    return obj is not None and obj.type == 'MESH' and bool(obj.get(TOKEN_KEY)) and MODEL_KEY in obj


def clear_model_data(obj) -> None:
    """Remove every OrthoFace custom property of ``obj`` (before a rebuild writes its own) but its identity."""
    for key in [key for key in obj.keys() if key.startswith(PREFIX) and key != MODEL_ID_KEY]:  # noqa: SIM118
        del obj[key]


def model_id(obj) -> str:
    """The model object's stored identity ('' before its first build, or in a file from before ids)."""
    return str(obj.get(MODEL_ID_KEY, "")) if obj is not None else ""


def model_ref(obj) -> str:
    """What a reference to model object ``obj`` stores: its id, made now if it has none (call where writing ID
    properties is allowed: an operator, not a panel's draw)."""
    if not model_id(obj):
        obj[MODEL_ID_KEY] = uuid.uuid4().hex
    return model_id(obj)


def refers_to(tag, obj) -> bool:
    """Whether a stored reference ``tag`` (an id, or a name from before ids) means model object ``obj``."""
    tag = str(tag or "")
    return bool(tag) and obj is not None and (tag == model_id(obj) or tag == obj.name)


def take_ref(collection) -> str:
    """What a reference to take ``collection`` stores: its id, made now if it has none (an operator only)."""
    if not collection.get(TAKE_ID_KEY):
        collection[TAKE_ID_KEY] = uuid.uuid4().hex
    return str(collection[TAKE_ID_KEY])


def take_id(collection) -> str:
    return str(collection.get(TAKE_ID_KEY, "")) if collection is not None else ""


def write_projection_state(obj, state: dict) -> None:
    obj[PROJECTION_STATE_KEY] = json.dumps(state, sort_keys=True)


def read_projection_state(obj) -> dict | None:
    """The take state recorded by the last Project Take (None in a file from before it was recorded, or when it
    does not parse: then nothing is compared)."""
    try:
        state = json.loads(str(obj.get(PROJECTION_STATE_KEY, "")))
    except ValueError:
        return None
    return state if isinstance(state, dict) else None
