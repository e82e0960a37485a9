"""Plain-data encoding of a mapping of numpy arrays, for storage in Blender ID properties (never pickle).

:func:`encode_arrays` turns ``{name: array}`` into ``{name: {"kind", "shape", "data"}}`` with

* ``kind`` ``"f"`` (float64), ``"f4"`` (float32: half the size), ``"i"`` (int32), ``"b"`` (bool as int32) or
  ``"s"`` (strings, stored as a list of str);
* ``shape`` the array's shape as ``"d0,d1,..."`` ("" for a scalar);
* ``data`` the flattened values (a numpy array, or a list of str; an empty list for an empty array).

:func:`decode_arrays` inverts it and validates every entry first (known kind, a well-formed shape, as many
values as the shape needs), so a damaged or hand-edited property is a :class:`CodecError` naming the problem,
never a wrongly shaped array.
"""

from collections.abc import Mapping

import numpy as np

KINDS = ("f", "f4", "i", "b", "s")
_INT32_LIMIT = 2 ** 31


class CodecError(ValueError):
    """Stored arrays that cannot be decoded (the message names the entry and the problem)."""


def encode_array(name: str, value) -> dict:
    """One array as ``{"kind", "shape", "data"}``; raises ValueError for an unsupported dtype."""
    array = np.asarray(value)
    shape = ",".join(str(d) for d in array.shape)
    kind = array.dtype.kind
    if kind in "US":
        entry = {"kind": "s", "shape": shape, "data": [str(s) for s in array.ravel()]}
    elif kind == "b":
        entry = {"kind": "b", "shape": shape, "data": array.ravel().astype(np.int32)}
    elif kind in "iu":
        if array.size and np.abs(array).max() >= _INT32_LIMIT:
            raise ValueError(f"integer array {name!r} does not fit in int32")
        entry = {"kind": "i", "shape": shape, "data": array.ravel().astype(np.int32)}
    elif array.dtype == np.float32:
        entry = {"kind": "f4", "shape": shape, "data": array.ravel()}
    elif kind == "f":
        entry = {"kind": "f", "shape": shape, "data": array.ravel().astype(np.float64)}
    else:
        raise ValueError(f"array {name!r} has unsupported dtype {array.dtype}")
    if array.size == 0:
        entry["data"] = []
    return entry


def encode_arrays(arrays: Mapping) -> dict[str, dict]:
    """``{name: array}`` -> ``{name: {"kind", "shape", "data"}}`` (see the module docstring)."""
    return {str(name): encode_array(name, value) for name, value in arrays.items()}


def _shape(name: str, text) -> tuple[int, ...]:
    parts = [part for part in str(text).split(",") if part != ""]
    try:
        shape = tuple(int(part) for part in parts)
    except ValueError:
        raise CodecError(f"stored array {name!r} has a malformed shape {str(text)!r}") from None
    if any(d < 0 for d in shape):
        raise CodecError(f"stored array {name!r} has a negative dimension in shape {str(text)!r}")
    return shape


_DTYPES = {"f": np.float64, "f4": np.float32, "i": np.int64, "b": bool}


def decode_array(name: str, entry: Mapping) -> np.ndarray:
    """One ``{"kind", "shape", "data"}`` entry back to its array; raises :class:`CodecError`."""
    try:
        kind, shape_text, data = entry["kind"], entry["shape"], entry["data"]
    except (KeyError, TypeError):
        raise CodecError(f"stored array {name!r} lacks its kind, shape or data") from None
    kind = str(kind)
    if kind not in KINDS:
        raise CodecError(f"stored array {name!r} has unknown kind {kind!r} (expected one of {', '.join(KINDS)})")
    shape = _shape(name, shape_text)
    try:
        if kind == "s":
            if isinstance(data, (str, bytes)):
                raise CodecError(f"stored array {name!r} should hold a list of strings")
            array = np.array([str(s) for s in data], dtype=str)
        else:
            # A copy, never a view: a Blender ID-property array lends numpy its own memory (buffer protocol),
            # which undo and file loads free while a decoded model is still cached.
            array = np.array(data, dtype=_DTYPES[kind], copy=True).ravel() if len(data) else \
                np.zeros(0, dtype=_DTYPES[kind])
    except (TypeError, ValueError) as error:
        raise CodecError(f"stored array {name!r} has values that are not {kind!r}: {error}") from None
    if array.size != int(np.prod(shape, dtype=np.int64)):
        raise CodecError(f"stored array {name!r} holds {array.size} values, its shape {shape} needs "
                         f"{int(np.prod(shape, dtype=np.int64))}")
    return array.reshape(shape)


def decode_arrays(group: Mapping) -> dict[str, np.ndarray]:
    """The arrays encoded by :func:`encode_arrays`; every entry is validated (raises :class:`CodecError`)."""
    return {str(name): decode_array(str(name), group[name]) for name in group}


# In-place use of stored groups (live mode updates a few rows, or tags a group, without rewriting it).

def tag_entry(text: str) -> dict:
    """A one-string entry (a tag added to a stored group) in the :func:`encode_array` format."""
    return encode_array("tag", np.array([str(text)]))


def tag_text(entry: Mapping) -> str | None:
    """The string of a :func:`tag_entry`; None when the entry holds no string (a damaged tag matches nothing)."""
    try:
        array = decode_array("tag", entry)
    except CodecError:
        return None
    return str(array.ravel()[0]) if array.dtype.kind == "U" and array.size else None


def row_width(entry: Mapping) -> int | None:
    """Columns of a stored (F, K) float64 or bool entry (kind ``"f"`` or ``"b"``), whose rows can be overwritten
    in place (row ``r`` is ``data[r * K:(r + 1) * K]``); None for any other entry."""
    try:
        shape = _shape("entry", entry["shape"])
        kind = str(entry["kind"])
    except (CodecError, KeyError, TypeError):
        return None
    return shape[1] if kind in ("f", "b") and len(shape) == 2 else None

