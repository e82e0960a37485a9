"""Arrays in ID properties: the plain encoding of :mod:`core.codec` (never pickle), validated when read back,
and the in-place updates live mode makes to a stored group (a few rows, a tag) without rewriting it."""

import numpy as np

from ...core import codec


def store_arrays(id_data, key: str, arrays) -> None:
    """Store a mapping of plain numpy arrays (numbers or strings, any shape) under ``id_data[key]``
    (:func:`core.codec.encode_arrays`), replacing whatever was there."""
    group = codec.encode_arrays(arrays)
    if key in id_data:
        del id_data[key]
    id_data[key] = group


def load_arrays(id_data, key: str) -> dict[str, np.ndarray] | None:
    """The arrays stored by :func:`store_arrays` under ``id_data[key]`` (None if there are none); raises
    :class:`core.codec.CodecError` (a ValueError) when the stored data is damaged."""
    group = id_data.get(key)
    if group is None:
        return None
    if not hasattr(group, "keys"):
        raise codec.CodecError(f"'{key}' on '{id_data.name}' is not a group of arrays")
    # Entries are passed as they are: numeric IDPropertyArrays convert to numpy in bulk, without Python lists.
    return codec.decode_arrays({name: group[name] for name in group.keys()})  # noqa: SIM118 -- IDPropertyGroup


def stored_array_entry(id_data, key: str, name: str):
    """The raw ID-property data array of entry ``name`` stored by :func:`store_arrays` under ``id_data[key]``
    (None if absent): for in-place row updates of a large array (:func:`update_stored_rows`)."""
    group = id_data.get(key)
    if group is None or name not in group:
        return None
    return group[name]["data"]


def update_stored_rows(id_data, key: str, name: str, rows: np.ndarray, values: np.ndarray) -> bool:
    """Overwrite rows ``rows`` of the (F, K) float or bool array ``name`` stored under ``id_data[key]``, in place
    (slice assignments on the ID-property array: O(rows), not O(F)). Returns False (nothing written) when the
    stored entry is missing or not such an array of that width."""
    group = id_data.get(key)
    if group is None or name not in group:
        return False
    entry = group[name]
    width = codec.row_width(entry)
    values = np.asarray(values, dtype=np.float64 if str(entry.get("kind", "")) == "f" else np.int32)
    if width is None or values.ndim != 2 or values.shape[1] != width:
        return False
    data = entry["data"]
    for row, value in zip(np.asarray(rows, dtype=np.int64).tolist(), values, strict=True):
        data[row * width:(row + 1) * width] = value.tolist()
    return True


def set_stored_tag(id_data, key: str, name: str, text: str) -> bool:
    """Add (or replace) a one-string entry ``name`` in the group stored under ``id_data[key]``, in the codec's own
    format, without rewriting the rest. Returns False if there is no such group. Whoever rewrites the group with
    :func:`store_arrays` drops the tag: live mode uses that to notice a snapshot written by someone else."""
    group = id_data.get(key)
    if group is None:
        return False
    group[name] = codec.tag_entry(text)
    return True


def stored_tag(id_data, key: str, name: str) -> str | None:
    """The string set by :func:`set_stored_tag` (None if absent)."""
    group = id_data.get(key)
    if group is None or name not in group:
        return None
    return codec.tag_text(group[name])
