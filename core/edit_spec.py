"""An edit of blendshape weights described as JSON (what ``orthoface propagate --edit edit.json`` applies).

Schema (format 1; every key except ``changes`` is optional)::

    {
      "format": 1,
      "model": "JawMoCap Model",          # the model object; default: the file's model
      "method": "conditional",            # hierarchical | pinned | conditional; default: the model's setting
      "strength": 1.0,                    # 0-1: how much of the propagated change the other regions get;
                                          # default: the model's setting (the edit itself is always kept)
      "locks": ["forehead", "left_eye"],  # regions locked for this edit (all others unlocked) and kept locked
                                          # afterwards; omitted: the model's locks stay as they are
      "changes": [                        # at least one
        {"region": "jaw", "offset": [2.0, 0.0, -0.5],       # one offset per blendshape of the region
         "frames": [300, 420], "ease": "smooth"},
        {"blendshape": "right_eyebrow.1", "offset": 1.5,    # or one blendshape and one offset
         "keys": [[100, 0.0], [160, 1.0], [220, 1.0], [260, 0.0]]}
      ]
    }

An ``offset`` is in slider units: standard deviations of that blendshape's weight in the fit take (slider 1.0 is
one σ), added to the curve the animator sees. Where it applies, over Blender frames:

* ``"frames": [first, last]`` (inclusive) with ``"ease"``: ``"smooth"`` (default; a raised cosine rising from 0
  at ``first`` to the full offset in the middle and back to 0 at ``last``), ``"linear"`` (the same as a
  triangle) or ``"constant"`` (the full offset on every frame of the range);
* or ``"keys": [[frame, factor], ...]``: the offset times ``factor``, linear between keys (frames increasing),
  zero before the first key and after the last.

Changes add up. :func:`parse_edit` validates the document's shape; :func:`resolve_edit` checks it against a
model (unknown regions or blendshapes, a wrong number of offsets) and returns the (F, K) offsets on given frames.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .model import component_region
from .planning import BLENDER_SLIDER_LIMIT

FORMAT = 1
MAX_OFFSET = BLENDER_SLIDER_LIMIT   # σ: a shape-key slider cannot show more, so neither may an edit add more
EASES = ("smooth", "linear", "constant")
_CHANGE_KEYS = {"region", "blendshape", "offset", "frames", "ease", "keys"}
_TOP_KEYS = {"format", "model", "method", "strength", "locks", "changes"}


class EditSpecError(ValueError):
    """The edit description is malformed or does not fit the model; the message names the problem."""


@dataclass
class Change:
    target: str                   # a region or a blendshape name
    is_region: bool
    offset: list[float]
    keys: np.ndarray              # (n, 2) frame, factor: the envelope, linear between keys, 0 outside
    where: str                    # "changes[i]", for messages


@dataclass
class EditSpec:
    changes: list[Change]
    model: str = ""
    method: str | None = None
    strength: float | None = None
    locks: list[str] | None = None


def _number(value, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise EditSpecError(f"{what} must be a finite number, got {json.dumps(value)}")
    return float(value)


def _envelope(change: Mapping, where: str) -> np.ndarray:
    if "keys" in change:
        if "frames" in change or "ease" in change:
            raise EditSpecError(f"{where}: give either 'keys' or 'frames' (with 'ease'), not both")
        keys = change["keys"]
        if not isinstance(keys, list) or not keys:
            raise EditSpecError(f"{where}.keys must be a non-empty list of [frame, factor] pairs")
        pairs = []
        for i, key in enumerate(keys):
            if not isinstance(key, list) or len(key) != 2:
                raise EditSpecError(f"{where}.keys[{i}] must be a [frame, factor] pair, got {json.dumps(key)}")
            pairs.append((_number(key[0], f"{where}.keys[{i}] frame"), _number(key[1], f"{where}.keys[{i}] factor")))
        frames = [p[0] for p in pairs]
        if any(b <= a for a, b in zip(frames, frames[1:], strict=False)):
            raise EditSpecError(f"{where}.keys frames must increase, got {frames}")
        return np.array(pairs)
    if "frames" not in change:
        raise EditSpecError(f"{where} needs 'frames': [first, last] (or 'keys')")
    frames = change["frames"]
    if not isinstance(frames, list) or len(frames) != 2:
        raise EditSpecError(f"{where}.frames must be [first, last], got {json.dumps(frames)}")
    first, last = (_number(f, f"{where}.frames") for f in frames)
    if last < first:
        raise EditSpecError(f"{where}.frames: last frame {last:g} is before the first {first:g}")
    ease = change.get("ease", "smooth")
    if ease not in EASES:
        raise EditSpecError(f"{where}.ease must be one of {', '.join(EASES)}, got {json.dumps(ease)}")
    if ease == "constant" or last == first:
        return np.array([[first, 1.0], [last, 1.0]]) if last > first else np.array([[first, 1.0]])
    if ease == "linear":
        return np.array([[first, 0.0], [(first + last) / 2, 1.0], [last, 0.0]])
    t = np.linspace(0.0, 1.0, 33)                    # a raised cosine, finely enough sampled to be smooth
    return np.stack([first + t * (last - first), 0.5 - 0.5 * np.cos(2 * np.pi * t)], axis=1)


def _check_size(offsets, keys, where: str) -> None:
    """An offset (times its largest envelope factor) past what a slider can show would fling the face."""
    largest = max(abs(v) for v in offsets) * float(np.abs(keys[:, 1]).max())
    if largest > MAX_OFFSET:
        raise EditSpecError(f"{where}: an offset of {largest:g} σ is past the limit of ±{MAX_OFFSET:g} σ "
                            f"(Blender's shape-key slider range); use a smaller offset")


def parse_edit(document) -> EditSpec:
    """Validate an edit document (a parsed JSON object) and return its :class:`EditSpec`."""
    if not isinstance(document, Mapping):
        raise EditSpecError("the edit must be a JSON object with a 'changes' list")
    unknown = sorted(set(document) - _TOP_KEYS)
    if unknown:
        raise EditSpecError(f"unknown key(s) in the edit: {', '.join(unknown)} "
                            f"(expected {', '.join(sorted(_TOP_KEYS))})")
    if document.get("format", FORMAT) != FORMAT:
        raise EditSpecError(f"edit format {json.dumps(document['format'])} is not supported (expected {FORMAT})")
    model = document.get("model", "")
    if not isinstance(model, str):
        raise EditSpecError(f"'model' must be an object name, got {json.dumps(model)}")
    method = document.get("method")
    if method is not None and not isinstance(method, str):
        raise EditSpecError(f"'method' must be a method name, got {json.dumps(method)}")
    strength = document.get("strength")
    if strength is not None:
        strength = _number(strength, "'strength'")
        if not 0.0 <= strength <= 1.0:
            raise EditSpecError(f"'strength' must be between 0 and 1, got {strength:g}")
    locks = document.get("locks")
    if locks is not None and (not isinstance(locks, list) or not all(isinstance(r, str) for r in locks)):
        raise EditSpecError(f"'locks' must be a list of region names, got {json.dumps(locks)}")
    changes = document.get("changes")
    if not isinstance(changes, list) or not changes:
        raise EditSpecError("the edit needs a non-empty 'changes' list")
    parsed = []
    for i, change in enumerate(changes):
        where = f"changes[{i}]"
        if not isinstance(change, Mapping):
            raise EditSpecError(f"{where} must be an object")
        unknown = sorted(set(change) - _CHANGE_KEYS)
        if unknown:
            raise EditSpecError(f"{where}: unknown key(s) {', '.join(unknown)}")
        if ("region" in change) == ("blendshape" in change):
            raise EditSpecError(f"{where} needs exactly one of 'region' or 'blendshape'")
        is_region = "region" in change
        target = change["region" if is_region else "blendshape"]
        if not isinstance(target, str) or not target:
            raise EditSpecError(f"{where}: the {'region' if is_region else 'blendshape'} must be a name")
        if "offset" not in change:
            raise EditSpecError(f"{where} needs an 'offset'")
        offset = change["offset"]
        if is_region:
            if not isinstance(offset, list) or not offset:
                raise EditSpecError(f"{where}.offset must be a list (one value per blendshape of {target})")
            offsets = [_number(v, f"{where}.offset[{j}]") for j, v in enumerate(offset)]
        else:
            offsets = [_number(offset, f"{where}.offset")]
        keys = _envelope(change, where)
        _check_size(offsets, keys, where)
        parsed.append(Change(target, is_region, offsets, keys, where))
    return EditSpec(changes=parsed, model=model, method=method, strength=strength,
                    locks=None if locks is None else list(locks))


def load_edit(path) -> EditSpec:
    """Read and validate an edit file; errors name the file and the problem."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")  # a BOM (Notepad) is accepted, as in take files
    except OSError as error:
        raise EditSpecError(f"cannot read the edit file {path}: {error.strerror or error}") from None
    except UnicodeDecodeError:
        raise EditSpecError(f"the edit file {path} is not UTF-8 text") from None
    try:
        document = json.loads(text)
    except json.JSONDecodeError as error:
        raise EditSpecError(f"the edit file {path} is not valid JSON: {error.msg} at line {error.lineno}, "
                            f"column {error.colno}") from None
    return parse_edit(document)


def check_against(spec: EditSpec, region_names: Sequence[str], component_names: Sequence[str],
                  region_components: Mapping[str, Sequence[int]], methods: Sequence[str]) -> None:
    """Raise EditSpecError if the edit names a region, blendshape or method the model does not have."""
    regions = list(region_names)
    if spec.method is not None and spec.method not in methods:
        raise EditSpecError(f"unknown method {spec.method!r}: expected one of {', '.join(methods)}")
    for region in spec.locks or ():
        if region not in regions:
            raise EditSpecError(f"locks: unknown region {region!r}; the model's regions are {', '.join(regions)}")
    for change in spec.changes:
        if change.is_region:
            if change.target not in regions:
                raise EditSpecError(f"{change.where}: unknown region {change.target!r}; the model's regions are "
                                    f"{', '.join(regions)}")
            count = len(region_components[change.target])
            if len(change.offset) != count:
                raise EditSpecError(f"{change.where}: region {change.target!r} has {count} blendshapes, the offset "
                                    f"lists {len(change.offset)} values")
        elif change.target not in component_names:
            raise EditSpecError(f"{change.where}: unknown blendshape {change.target!r}; the model's are named "
                                f"like {component_names[0]!r} ({len(component_names)} in all)")
        if spec.locks and _region_of(change, component_names) in spec.locks:
            raise EditSpecError(f"{change.where} edits {_region_of(change, component_names)!r}, which the edit "
                                f"locks")


def _region_of(change: Change, component_names: Sequence[str]) -> str:
    return change.target if change.is_region else component_region(change.target)


def offsets_on_frames(spec: EditSpec, frames, component_names: Sequence[str],
                      region_components: Mapping[str, Sequence[int]]) -> np.ndarray:
    """(F, K) slider offsets of the edit on Blender ``frames`` (call :func:`check_against` first)."""
    frames = np.asarray(frames, dtype=np.float64)
    index = {name: k for k, name in enumerate(component_names)}
    offsets = np.zeros((frames.size, len(component_names)))
    for change in spec.changes:
        columns = list(region_components[change.target]) if change.is_region else [index[change.target]]
        keys = change.keys
        if len(keys) == 1:
            envelope = np.where(np.isclose(frames, keys[0, 0], atol=1e-4), keys[0, 1], 0.0)
        else:
            envelope = np.interp(frames, keys[:, 0], keys[:, 1], left=0.0, right=0.0)
        offsets[:, columns] += envelope[:, None] * np.asarray(change.offset)[None, :]
    return offsets


def frame_span(spec: EditSpec) -> tuple[float, float]:
    """First and last frame any change touches."""
    return (min(float(c.keys[0, 0]) for c in spec.changes), max(float(c.keys[-1, 0]) for c in spec.changes))


def edited_components(spec: EditSpec, component_names: Sequence[str],
                      region_components: Mapping[str, Sequence[int]]) -> list[int]:
    index = {name: k for k, name in enumerate(component_names)}
    columns = set()
    for change in spec.changes:
        columns.update(region_components[change.target] if change.is_region else [index[change.target]])
    return sorted(int(c) for c in columns)


__all__ = ["MAX_OFFSET", "EditSpec", "EditSpecError", "check_against", "edited_components", "frame_span", "load_edit",
           "offsets_on_frames", "parse_edit"]
