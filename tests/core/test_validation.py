"""core.validation: non-finite values named, take states compared, lock sets on shared shape keys, markers never
seen; and the edit file's BOM."""

import json
import math

import numpy as np
import pytest

from core import edit_spec, validation


def test_nonfinite_message_names_the_first_bad_value_its_kind_and_the_rest():
    values = np.zeros((4, 3))
    assert validation.nonfinite_message(values, ["a", "b", "c"], [10, 11, 12, 13]) is None
    values[2, 1] = math.nan
    values[3, 0] = math.inf
    assert validation.nonfinite_message(values, ["a", "b", "c"], [10, 11, 12, 13], "W: ") == \
        "W: 'b' is NaN on frame 12 (and 1 more non-finite value)"
    values[2, 1] = -math.inf
    assert validation.nonfinite_message(values[2:3], ["a", "b", "c"], [12.5]) == "'b' is -Inf on frame 12.5"


def _state(**changes):
    state = {"stabilized": False, "reference_markers": [], "reference_frame": 0, "labels": ["b", "a"],
             "frame_start": 1.0, "frame_step": 1.0, "n_frames": 60}
    state.update(changes)
    return validation.take_state(**state)


def test_take_state_is_json_and_ignores_marker_order():
    assert json.loads(json.dumps(_state())) == _state(labels=["a", "b"])
    assert validation.state_changes(_state(), _state(labels=["a", "b"])) == []


@pytest.mark.parametrize(("after", "phrase"), [
    ({"stabilized": True, "reference_markers": ["nose"]}, "its head motion was removed"),
    ({"labels": ["a"]}, "its markers changed (removed 'b')"),
    ({"labels": ["a", "b", "c"]}, "its markers changed (added 'c')"),
    ({"n_frames": 50}, "its frame range changed (1-60, 60 samples -> 1-50, 50 samples)"),
])
def test_state_changes_name_each_change(after, phrase):
    assert validation.state_changes(_state(), _state(**after)) == [phrase]


def test_state_changes_restabilised_and_old_records():
    before = _state(stabilized=True, reference_markers=["nose"])
    again = _state(stabilized=True, reference_markers=["nose", "bridge"])
    assert "stabilised again" in validation.state_changes(before, again)[0]
    assert validation.state_changes({}, _state(n_frames=10)) == []          # a file from before the record


def test_conflicting_locks_only_when_lock_sets_differ():
    assert validation.conflicting_locks({"A": ["jaw"], "A.001": ["jaw"]}) is None
    assert validation.conflicting_locks({"A": ["jaw"]}) is None
    message = validation.conflicting_locks({"A": ["forehead"], "A.001": []})
    assert "'A', 'A.001' share one set of shape keys" in message
    assert "'A' locks forehead; 'A.001' locks none" in message and "Make Single User" in message


def test_never_seen_lists_markers_without_a_finite_sample():
    positions = np.zeros((5, 3, 3))
    positions[:, 1] = np.nan
    positions[2:, 2, 0] = np.nan            # seen on frames 0 and 1
    assert validation.never_seen(positions, ["a", "b", "c"]) == ["b"]
    assert validation.never_seen(positions, ["a", "b", "c"], [0, 2]) == []
    assert validation.never_seen(np.zeros((0, 2, 3)), ["a", "b"]) == ["a", "b"]


def test_an_edit_file_with_a_utf8_bom_is_accepted(tmp_path):
    document = {"format": edit_spec.FORMAT, "model": "M", "changes": [
        {"blendshape": "jaw.1", "frames": [1, 10], "offset": 0.5}]}
    plain, bom = tmp_path / "plain.json", tmp_path / "bom.json"
    plain.write_text(json.dumps(document), encoding="utf-8")
    bom.write_bytes(b"\xef\xbb\xbf" + json.dumps(document).encode("utf-8"))
    a, b = edit_spec.load_edit(bom), edit_spec.load_edit(plain)
    assert a.model == b.model == "M" and [c.target for c in a.changes] == [c.target for c in b.changes] == ["jaw.1"]
    np.testing.assert_array_equal(a.changes[0].keys, b.changes[0].keys)
