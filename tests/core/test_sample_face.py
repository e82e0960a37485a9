"""The shipped sample face: its size, axes, ARKit names, the loss of its quantisation, and the checks on load."""

import zipfile

import numpy as np
import pytest

from core import sample_face
from core.sample_face import ARKIT_NAMES, MISSING_ARKIT_NAMES, arkit_name, load_sample_face

MM = 1e-3


@pytest.fixture(scope="module")
def face():
    return load_sample_face()


def test_shipped_file_is_small_and_licensed():
    data = sample_face.ROOT / sample_face.DATA_FILE
    assert data.stat().st_size < 1 << 20
    licence = (sample_face.ROOT / sample_face.LICENSE_FILE).read_text()
    assert "MIT License" in licence and "USC Institute for Creative Technologies" in licence


def test_size_axes_and_metres(face):
    assert face.vertices.shape == (9409, 3) and face.triangles.shape == (18460, 3)
    low, high = face.vertices.min(axis=0), face.vertices.max(axis=0)
    size = high - low
    # A human face in metres: about 18 cm wide, 29 cm tall (chin to scalp), Z up.
    assert 0.15 < size[0] < 0.22 and 0.25 < size[2] < 0.32 and size[2] > size[1]
    # Faces -Y: the nose tip (the front-most point) is at the smallest y, mid-face.
    nose = face.vertices[np.argmin(face.vertices[:, 1])]
    assert abs(nose[0]) < 1e-3 and low[2] + 0.3 * size[2] < nose[2] < high[2] - 0.3 * size[2]
    # Triangles wind so that their normals point out of the face: toward -Y at the front.
    a, b, c = (face.vertices[face.triangles[:, i]] for i in range(3))
    normals = np.cross(b - a, c - a)
    front = face.vertices[face.triangles[:, 0], 1] < nose[1] + 0.03
    assert normals[front, 1].sum() < -0.4 * np.linalg.norm(normals[front], axis=1).sum()   # lips turn in


def test_arkit_names(face):
    assert len(ARKIT_NAMES) == len(set(ARKIT_NAMES)) == 52
    assert len(face.ict_names) == 53 and len(face.expression_names) == 51
    assert set(face.expression_names) == set(ARKIT_NAMES) - set(MISSING_ARKIT_NAMES)
    assert list(face.expression_names) == [n for n in ARKIT_NAMES if n in face.expression_names]
    assert arkit_name("eyeBlink_L") == "eyeBlinkLeft" and arkit_name("mouthSmile_R") == "mouthSmileRight"
    assert arkit_name("browInnerUp_L") == arkit_name("browInnerUp_R") == "browInnerUp"
    assert arkit_name("jawOpen") == "jawOpen"
    with pytest.raises(KeyError, match="no tongue"):
        face.expression("tongueOut")


def test_left_is_the_faces_left_at_plus_x(face):
    for name in ("eyeBlinkLeft", "mouthSmileLeft", "browDownLeft", "cheekSquintLeft"):
        moved = np.linalg.norm(face.expression(name), axis=1)
        assert np.average(face.vertices[:, 0], weights=moved) > 0.015, name
        mirror = name.replace("Left", "Right")
        assert np.average(face.vertices[:, 0], weights=np.linalg.norm(face.expression(mirror), axis=1)) < -0.015


def test_split_shapes_are_the_sum_of_their_halves(face):
    for whole in sample_face.SPLIT_ARKIT_NAMES:
        halves = [face.ict_deltas[face.ict_names.index(f"{whole}_{side}")] for side in "LR"]
        np.testing.assert_allclose(face.expression(whole), halves[0] + halves[1], atol=1e-12)
        # The whole moves both sides about equally.
        moved = np.linalg.norm(face.expression(whole), axis=1)
        left, right = moved[face.vertices[:, 0] > 0].sum(), moved[face.vertices[:, 0] < 0].sum()
        assert 0.9 < left / right < 1.1


def test_expressions_look_like_their_names(face):
    jaw = face.expression("jawOpen")
    chin = np.linalg.norm(jaw, axis=1).argmax()
    assert abs(face.vertices[chin, 0]) < 1e-3 and face.vertices[chin, 2] < -0.04  # mid-line, below the mouth
    assert jaw[chin, 2] < -0.02 and jaw[chin, 1] > 0.01                          # drops 3 cm, swings back
    brow = np.linalg.norm(face.expression("browInnerUp"), axis=1).argmax()
    assert face.expression("browInnerUp")[brow, 2] > 0.002                       # the inner brow rises
    shaped = face.shaped({"jawOpen": 1.0})
    np.testing.assert_allclose(shaped, face.vertices + face.expression("jawOpen"))


def test_quantisation_loss_against_the_ict_source(face, shared_data):
    """The shipped int16 steps of 0.01 mm against ICT's float32 original, converted to metres and Blender axes."""
    with np.load(shared_data / "ict_face" / "ict_face_expressions.npz", allow_pickle=False) as ict:
        neutral, deltas, names, triangles = ict["neutral"], ict["deltas"], ict["expression_names"], ict["triangles"]

    def to_blender(cm):
        x, y, z = np.moveaxis(cm.astype(np.float64) * 0.01, -1, 0)
        return np.stack([x, -z, y], axis=-1)

    np.testing.assert_array_equal(face.triangles, triangles)
    assert tuple(names) == face.ict_names
    vertex_error = np.linalg.norm(face.vertices - to_blender(neutral), axis=1)
    delta_error = np.linalg.norm(face.ict_deltas - to_blender(deltas), axis=2)
    bound = np.sqrt(3) * 0.5 * sample_face.QUANTUM                              # half a step per coordinate
    assert vertex_error.max() <= bound + 1e-9 and delta_error.max() <= bound + 1e-9
    assert np.sqrt((delta_error ** 2).mean()) < 0.005 * MM


def _rewrite(tmp_path, **changes):
    with np.load(sample_face.ROOT / sample_face.DATA_FILE, allow_pickle=False) as data:
        members = {name: data[name] for name in data.files}
    members.update(changes)
    for name in [n for n, v in changes.items() if v is None]:
        del members[name]
    path = tmp_path / "face.npz"
    np.savez(path, **members)
    return path


@pytest.mark.parametrize(("change", "message"), [
    ({"deltas": None}, "has no 'deltas'"),
    ({"vertices": np.zeros((10, 3), np.int16)}, "'vertices' has shape"),
    ({"vertices": np.zeros((9409, 3), np.float32)}, "'vertices' has dtype"),
    ({"triangles": np.full((18460, 3), 9409, np.uint16)}, "outside 0..9408"),
    ({"ict_names": np.array(["eyeBlink_L"] * 53)}, "name repeats"),
    ({"ict_names": np.array(["gasp"] + [f"x{i}" for i in range(52)])}, "'gasp' has no ARKit name"),
    ({"quantum": np.float64(np.nan)}, "quantum"),
    ({"format_version": np.int64(99)}, "format version 99"),
])
def test_damaged_files_are_refused_naming_the_problem(tmp_path, change, message):
    with pytest.raises(ValueError, match=message):
        load_sample_face(_rewrite(tmp_path, **change))


def test_pickled_and_unreadable_files_are_refused(tmp_path):
    path = tmp_path / "pickled.npz"
    np.savez(path, ict_names=np.array([{"a": 1}], dtype=object), vertices=np.zeros((9409, 3), np.int16))
    with pytest.raises(ValueError, match="sample face"):
        load_sample_face(path)
    broken = tmp_path / "broken.npz"
    broken.write_bytes(b"PK\x03\x04 not a zip")
    with pytest.raises(ValueError, match="cannot be read|damaged"):
        load_sample_face(broken)
    with zipfile.ZipFile(tmp_path / "empty.npz", "w"):
        pass
    with pytest.raises(ValueError, match="has no 'format_version'"):
        load_sample_face(tmp_path / "empty.npz")


def test_shipped_face_is_cached_and_read_only(face):
    assert load_sample_face() is face
    with pytest.raises(ValueError):
        face.vertices[0, 0] = 1.0


def test_the_extension_build_ships_the_data():
    """Blender's extension build keeps every file its manifest does not exclude: nothing may exclude data/."""
    import fnmatch
    import tomllib

    manifest = tomllib.loads((sample_face.ROOT / "blender_manifest.toml").read_text())
    patterns = manifest["build"]["paths_exclude_pattern"]
    for shipped in (sample_face.DATA_FILE, sample_face.LICENSE_FILE):
        path = "/" + shipped.as_posix()
        for pattern in patterns:
            anchored = pattern if pattern.startswith("/") else "*/" + pattern
            assert not fnmatch.fnmatch(path, anchored.rstrip("/") + "*"), (pattern, path)
    assert "/scripts/build_sample_face.py" in patterns                  # needs ../shared, not for users
