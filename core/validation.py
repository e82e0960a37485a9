"""Checks that keep bad or stale data from travelling: non-finite values, a projection made from another state of
its take, two lock sets on one set of shape keys, markers never seen. Pure numpy; each check returns the sentence
to refuse with (naming what is wrong and where), or None when all is well.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from .labels import label_list


def nonfinite_message(values: np.ndarray, names: Sequence[str], frames: Sequence[float], what: str = "") -> str | None:
    """``"'jaw.1' is NaN on frame 42 (and 3 more values)"`` for the first non-finite entry of ``values`` (F, K)
    (rows are ``frames``, columns ``names``), or None when every value is finite. NaN and ±Inf alike: neither is
    a weight or a position; a gap is marked elsewhere (no key, ``valid`` False), never by a NaN value."""
    values = np.asarray(values, dtype=np.float64)
    bad = ~np.isfinite(values)
    if not bad.any():
        return None
    flat = bad.reshape(bad.shape[0], -1)
    row, column = (int(i) for i in np.argwhere(flat)[0])
    value = values.reshape(values.shape[0], -1)[row, column]
    kind = "NaN" if np.isnan(value) else ("+Inf" if value > 0 else "-Inf")
    more = int(flat.sum()) - 1
    tail = f" (and {more} more non-finite value{'s' if more != 1 else ''})" if more else ""
    name = names[column] if column < len(names) else f"column {column}"
    return f"{what}'{name}' is {kind} on frame {float(frames[row]):g}{tail}"


# ----------------------------------------------------------------------------------------------------------
# Which state of its take a projection was made from

STATE_FIELDS = ("stabilized", "reference_markers", "reference_frame", "labels", "frame_start", "frame_step",
                "n_frames")


def take_state(*, stabilized: bool, reference_markers: Sequence[str], reference_frame: int, labels: Sequence[str],
               frame_start: float, frame_step: float, n_frames: int) -> dict:
    """The plain (JSON-able) record of what a projection depends on in its take: the stabilisation, the marker
    set and the frame range. Labels are sorted: the order of the markers does not matter, their set does."""
    return {"stabilized": bool(stabilized), "reference_markers": [str(s) for s in reference_markers] if stabilized
            else [], "reference_frame": int(reference_frame) if stabilized else 0,
            "labels": sorted(str(s) for s in labels), "frame_start": float(frame_start),
            "frame_step": float(frame_step), "n_frames": int(n_frames)}


def state_changes(recorded: Mapping, current: Mapping) -> list[str]:
    """What changed in a take between ``recorded`` (when it was projected) and ``current``, as phrases ("its head
    motion was removed", ...). Fields missing from ``recorded`` (an older file) are not compared."""
    changes = []
    if "stabilized" in recorded and bool(recorded["stabilized"]) != bool(current["stabilized"]):
        changes.append("its head motion was removed" if current["stabilized"] else "its head motion was put back")
    elif recorded.get("stabilized") and (list(recorded.get("reference_markers", [])) != list(current[
            "reference_markers"]) or int(recorded.get("reference_frame", 0)) != int(current["reference_frame"])):
        changes.append("it was stabilised again with other reference markers or another reference sample")
    if "labels" in recorded:
        before, after = set(recorded["labels"]), set(current["labels"])
        if before != after:
            parts = []
            if after - before:
                parts.append(f"added {label_list(sorted(after - before))}")
            if before - after:
                parts.append(f"removed {label_list(sorted(before - after))}")
            changes.append(f"its markers changed ({'; '.join(parts)})")
    span = ("frame_start", "frame_step", "n_frames")
    if all(name in recorded for name in span) and any(
            abs(float(recorded[name]) - float(current[name])) > 1e-6 for name in span):
        def text(state):
            last = float(state["frame_start"]) + (int(state["n_frames"]) - 1) * float(state["frame_step"])
            return f"{float(state['frame_start']):g}-{last:g}, {int(state['n_frames'])} samples"
        changes.append(f"its frame range changed ({text(recorded)} -> {text(current)})")
    return changes


# ----------------------------------------------------------------------------------------------------------
# Shared shape keys, markers never seen

def conflicting_locks(lock_sets: Mapping[str, Sequence[str]]) -> str | None:
    """For objects sharing one set of shape keys (``{object name: its locked regions}``): the refusal when their
    lock sets differ (an edit propagated under one object's locks would move the other's locked regions), else
    None."""
    distinct = {frozenset(locks) for locks in lock_sets.values()}
    if len(distinct) <= 1:
        return None
    names = sorted(lock_sets)

    def locks(name):
        return ", ".join(sorted(lock_sets[name])) or "none"
    listing = "; ".join(f"'{name}' locks {locks(name)}" for name in names)
    return (f"{label_list(names)} share one set of shape keys (a linked duplicate, Alt+D) or weights curves, with "
            f"different locks ({listing}): an edit would move regions one of them locks. Give them the same locks, "
            f"or make the duplicate's data single-user (Object > Relations > Make Single User > Object, Data & "
            f"Actions)")


def never_seen(positions: np.ndarray, labels: Sequence[str], columns: Sequence[int] | None = None) -> list[str]:
    """Labels of the markers (among ``columns``, default all) with no finite sample in any frame of
    ``positions`` (F, M, 3)."""
    positions = np.asarray(positions)
    columns = range(positions.shape[1]) if columns is None else columns
    seen = np.isfinite(positions).all(axis=2).any(axis=0) if positions.shape[0] else np.zeros(positions.shape[1],
                                                                                               bool)
    return [str(labels[c]) for c in columns if not seen[c]]


__all__ = ["nonfinite_message", "take_state", "state_changes", "conflicting_locks", "never_seen", "STATE_FIELDS"]
