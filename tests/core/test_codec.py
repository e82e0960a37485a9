"""The ID-property array codec: round trips, and damaged data refused with a reason."""

import numpy as np
import pytest

from core.codec import CodecError, decode_arrays, encode_arrays


def _plain(encoded):
    """What an ID property hands back: lists instead of numpy arrays."""
    return {name: {"kind": e["kind"], "shape": e["shape"], "data": list(np.asarray(e["data"]).tolist())
                   if not isinstance(e["data"], list) else e["data"]} for name, e in encoded.items()}


def test_round_trip_every_kind_and_shape():
    arrays = {"f8": np.arange(6.0).reshape(2, 3) / 7, "f4": np.linspace(0, 1, 4, dtype=np.float32),
              "ints": np.array([[1, -2], [3, 4]]), "flags": np.array([True, False, True]),
              "text": np.array(["a", "bc"]), "scalar": np.array(7), "word": np.array("Y"),
              "empty_f": np.zeros((4, 0, 3)), "empty_s": np.array([], dtype=str)}
    for encoded in (encode_arrays(arrays), _plain(encode_arrays(arrays))):
        back = decode_arrays(encoded)
        assert back.keys() == arrays.keys()
        for name, array in arrays.items():
            assert back[name].shape == array.shape, name
            assert np.array_equal(back[name], array), name
        assert back["f4"].dtype == np.float32 and back["f8"].dtype == np.float64
        assert back["flags"].dtype == bool and int(back["scalar"]) == 7 and str(back["word"]) == "Y"


def test_encoding_refuses_what_it_cannot_store():
    with pytest.raises(ValueError, match="int32"):
        encode_arrays({"big": np.array([2 ** 40])})
    with pytest.raises(ValueError, match="dtype"):
        encode_arrays({"obj": np.array([object()], dtype=object)})


@pytest.mark.parametrize("entry, problem", [
    ({"kind": "f", "shape": "2,3", "data": [1.0, 2.0]}, "holds 2 values"),
    ({"kind": "x", "shape": "1", "data": [1.0]}, "unknown kind"),
    ({"kind": "f", "shape": "two", "data": [1.0]}, "malformed shape"),
    ({"kind": "f", "shape": "-1", "data": []}, "negative"),
    ({"kind": "f", "shape": "1", "data": ["a"]}, "not 'f'"),
    ({"kind": "s", "shape": "1", "data": "abc"}, "list of strings"),
    ({"shape": "1", "data": [1.0]}, "lacks"),
    (3, "lacks"),
])
def test_damaged_entries_are_refused_with_their_name(entry, problem):
    with pytest.raises(CodecError, match=problem) as error:
        decode_arrays({"residual": entry})
    assert "'residual'" in str(error.value)
    assert isinstance(error.value, ValueError)


def test_a_tag_round_trips_in_the_codec_format_and_a_damaged_one_reads_as_none():
    from core.codec import decode_array, tag_entry, tag_text
    entry = tag_entry("3f9a")
    assert entry == {"kind": "s", "shape": "1", "data": ["3f9a"]}
    assert decode_array("tag", entry).tolist() == ["3f9a"] and tag_text(entry) == "3f9a"
    assert tag_text({"kind": "s", "shape": "0", "data": []}) is None                 # holds no string
    assert tag_text({"kind": "f", "shape": "1", "data": [1.0]}) is None              # not a string
    assert tag_text({"kind": "s", "shape": "2", "data": ["a"]}) is None              # damaged
    assert tag_text({"shape": "1"}) is None


def test_row_width_is_the_columns_of_a_float64_or_bool_matrix_only():
    from core.codec import encode_array, row_width
    assert row_width(encode_array("w", np.zeros((5, 3)))) == 3
    assert row_width(encode_array("w", np.zeros((5, 3), bool))) == 3                  # live's edit record
    assert row_width(encode_array("w", np.zeros((5, 3), np.float32))) is None        # f4: not rewritten in place
    assert row_width(encode_array("w", np.zeros(5))) is None
    assert row_width(encode_array("w", np.zeros((5, 3), int))) is None
    assert row_width({"kind": "f", "shape": "5,x", "data": []}) is None
    assert row_width({"data": []}) is None
