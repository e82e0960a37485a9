"""Retarget onto a character's ARKit shape keys, and Live Link Face CSVs in and out (headless bpy)."""

import json

import bpy
import numpy as np
import pytest
from conftest import scene_state

from cli.headless import addon_module
from testdata import SHARED_DATA, animface_path

N_FRAMES = 240
LIVELINK = SHARED_DATA / "arkit_livelink" / "livelink_face_recording.csv"


@pytest.fixture
def projected(scene, run_op, core, tmp_path):
    """The first 240 frames of the shared AnimFace jaw take, stabilised, modelled and projected."""
    take = core.mocap.read(animface_path("JawMoCap.c3d"))
    take.positions = take.positions[:N_FRAMES]
    path = tmp_path / "jaw.csv"
    core.mocap.write(take, str(path))
    out = run_op(bpy.ops.import_anim.facial_mocap, filepath=str(path), stabilize=True)
    assert out.finished, out
    coll = bpy.data.collections[path.stem]
    assert run_op(bpy.ops.orthoface.auto_regions, take=coll.name).finished
    assert run_op(bpy.ops.orthoface.build_model, take=coll.name).finished
    obj = bpy.data.objects[f"{coll.name} Model"]
    assert run_op(bpy.ops.orthoface.project_take, take=coll.name, model=obj.name).finished
    obj.orthoface.edit_falloff = 0          # the edited span is counted exactly: no falloff
    return obj


@pytest.fixture
def character(scene, run_op):
    out = run_op(bpy.ops.orthoface.add_sample_face)
    assert out.finished, out
    return bpy.data.objects[addon_module("operators.sample_face").SAMPLE_FACE_NAME]


def _weights(obj, blend_data, names, frames):
    return blend_data.read_shape_key_values(obj.data.shape_keys, names, frames)


def _arkit_names(obj):
    key = obj.data.shape_keys
    return [b.name for b in key.key_blocks if b != key.reference_key]


def test_retarget_drives_the_sample_face_from_the_jaw_take(projected, character, run_op, blend_data):
    out = run_op(bpy.ops.orthoface.retarget, model=projected.name, character=character.name)
    assert out.finished, out
    message = out.messages("INFO")[-1]
    assert "240 of 240 frames written" in message and "jaw" in message and "eyeBlinkLeft" in message
    names = _arkit_names(character)
    frames = np.arange(1, N_FRAMES + 1, dtype=float)
    weights = _weights(character, blend_data, names, frames)
    assert np.isfinite(weights).all() and (weights >= 0).all() and (weights <= 1 + 1e-6).all()
    eyes = [i for i, n in enumerate(names) if n.startswith("eye")]
    assert (weights[:, eyes] == 0).all()
    jaw = weights[:, names.index("jawOpen")]
    assert jaw.max() > 0.2            # the jaw take opens the mouth
    residual = float(message.split("marker residual ")[1].split(" mm")[0])
    assert 0 < residual < 3.0         # mm, as the core test measures on the whole take (2.0 mm)
    settings = bpy.context.scene.orthoface
    assert settings.character == character.name and "jaw" in settings.retarget_residual


def test_an_edit_with_propagation_then_retarget_changes_only_the_edited_span(projected, character, run_op,
                                                                               blend_data):
    model = addon_module("operators.model_data").get_model(projected)
    assert run_op(bpy.ops.orthoface.retarget, model=projected.name, character=character.name).finished
    names = _arkit_names(character)
    frames = np.arange(1, N_FRAMES + 1, dtype=float)
    before = _weights(character, blend_data, names, frames)
    name = model.names[model.region_components["jaw"][0]]
    fcurve = blend_data.find_fcurve(projected.data.shape_keys, blend_data.shape_key_data_path(name))
    edited = np.arange(100, 141)
    key_frames, _ = blend_data.read_fcurve_keys(fcurve)
    for index in np.flatnonzero(np.isin(key_frames, edited)):
        point = fcurve.keyframe_points[int(index)]
        point.co = (point.co[0], point.co[1] + 1.5)
    assert run_op(bpy.ops.orthoface.propagate_edits, model=projected.name).finished
    out = run_op(bpy.ops.orthoface.retarget, model=projected.name, character=character.name)
    assert out.finished, out
    after = _weights(character, blend_data, names, frames)
    changed = np.flatnonzero(np.abs(after - before).max(axis=1) > 1e-6)
    assert changed.size > 10
    assert set(frames[changed]) <= set(edited.astype(float))
    assert "Kept the previous weight curves" in " ".join(out.messages("INFO"))
    backups = addon_module("operators.backups").backups_of(character)   # tagged by the character's id
    assert len(backups) == 1                     # the first retarget found no action to keep
    again = run_op(bpy.ops.orthoface.retarget, model=projected.name, character=character.name)
    assert again.finished and "0 of 240 frames written" in again.messages("INFO")[-1], again
    np.testing.assert_array_equal(_weights(character, blend_data, names, frames), after)


def test_a_json_mapping_retargets_a_character_with_its_own_names(projected, character, run_op, blend_data,
                                                                   tmp_path):
    key = character.data.shape_keys
    for block in key.key_blocks:
        if block != key.reference_key:
            block.name = "rig_" + block.name.upper()
    mapping = {block.name: block.name[4:] for block in key.key_blocks if block != key.reference_key}
    path = tmp_path / "map.json"
    path.write_text(json.dumps(mapping))
    out = run_op(bpy.ops.orthoface.retarget, model=projected.name, character=character.name)
    assert not out.finished and "none of the 51 shape keys is an ARKit shape" in out.messages("ERROR")[0]
    out = run_op(bpy.ops.orthoface.retarget, model=projected.name, character=character.name,
                 mapping_path=str(path))
    assert out.finished, out
    jaw = _weights(character, blend_data, ["rig_JAWOPEN"], np.arange(1, N_FRAMES + 1.0))
    assert jaw.max() > 0.2


def test_a_character_without_arkit_shape_keys_is_refused_and_nothing_changes(projected, run_op):
    mesh = bpy.data.meshes.new("Blob")
    mesh.from_pydata([(0, 0, 0), (1, 0, 0), (0, 1, 0)], [], [(0, 1, 2)])
    obj = bpy.data.objects.new("Blob", mesh)
    bpy.context.scene.collection.objects.link(obj)
    obj.shape_key_add(name="Basis")
    obj.shape_key_add(name="Smile")
    state = scene_state()
    out = run_op(bpy.ops.orthoface.retarget, model=projected.name, character="Blob")
    assert not out.finished
    assert "none of the 1 shape keys is an ARKit shape" in out.messages("ERROR")[0]
    assert "JSON mapping" in out.messages("ERROR")[0]
    assert scene_state() == state and obj.data.shape_keys.animation_data is None
    for name, message in (("", "Name the character"), ("Nothing", "No object named 'Nothing'")):
        out = run_op(bpy.ops.orthoface.retarget, model=projected.name, character=name)
        assert message in out.messages("ERROR")[0]


# ------------------------------------------------------------------------------------------------- Live Link

def _livelink():
    if not LIVELINK.exists():
        pytest.skip(f"shared data not found: {LIVELINK}")
    return LIVELINK


def test_livelink_onto_a_character_keys_received_frames_only(character, run_op, blend_data, core):
    path = _livelink()
    out = run_op(bpy.ops.import_anim.facial_mocap, filepath=str(path), character=character.name,
                 rotate_character=True)
    assert out.finished, out
    message = " ".join(out.messages("INFO"))
    assert "180 frames at 60 Hz (assumed: the file has no timecodes), 7 dropped frame(s)" in message
    recording = core.livelink.read(path)
    fcurve = blend_data.find_fcurve(character.data.shape_keys, blend_data.shape_key_data_path("jawOpen"))
    key_frames, values = blend_data.read_fcurve_keys(fcurve)
    np.testing.assert_array_equal(key_frames, 1 + recording.samples)
    np.testing.assert_allclose(values, recording.weights[:, core.retarget.ARKIT_NAMES.index("jawOpen")], atol=1e-6)
    assert bpy.context.scene.render.fps == 60
    assert character.animation_data is not None            # the head's rotation


def test_livelink_without_a_character_becomes_a_marker_take_with_gaps(scene, run_op, take_data, schema, core):
    path = _livelink()
    out = run_op(bpy.ops.import_anim.facial_mocap, filepath=str(path))
    assert out.finished, out
    coll = bpy.data.collections[path.stem]
    markers = take_data.take_markers(coll)
    assert len(markers) == 41 and schema.marker_region(markers[0]) == "forehead"
    positions = take_data.read_take_positions(coll)
    assert positions.shape[0] == 187
    assert np.isnan(positions[6:13]).all() and np.isfinite(positions[:6]).all()
    head = take_data.take_head(coll)
    assert head is not None and head.animation_data is not None
    # The whole loop applies: regions are assigned, so a model builds and projects.
    assert run_op(bpy.ops.orthoface.build_model, take=coll.name).finished


def _app_csv(tmp_path, core, mutate=None, name="take.csv"):
    core.livelink.write(tmp_path / name, np.full((5, 52), 0.25), 60)
    if mutate:
        lines = (tmp_path / name).read_text().splitlines()
        (tmp_path / name).write_text("\n".join(mutate(lines)) + "\n")
    return tmp_path / name


@pytest.mark.parametrize(("mutate", "message"), [
    (lambda lines: [",".join(c for c in lines[0].split(",") if c != "JawOpen")] + lines[1:],
     "missing blendshape column: JawOpen"),
    (lambda lines: [lines[0], lines[1].replace("0.25", "x", 1)] + lines[2:], "is not a number"),
    (lambda lines: [lines[0], lines[2], lines[1]] + lines[3:], "timecodes must increase"),
    (lambda lines: lines[:1], "has a header but no rows"),
])
def test_bad_livelink_csvs_change_nothing(character, run_op, core, tmp_path, mutate, message):
    path = _app_csv(tmp_path, core, mutate)
    state = scene_state()
    for options in ({}, {"character": character.name}):
        out = run_op(bpy.ops.import_anim.facial_mocap, filepath=str(path), **options)
        assert not out.finished and message in out.messages("ERROR")[0], out
        assert out.messages("ERROR")[0].startswith("Cannot import take.csv: ")
        assert scene_state() == state and character.data.shape_keys.animation_data is None


def test_export_livelink_round_trips_the_character_weights(character, run_op, core, tmp_path, blend_data):
    path = _livelink()
    assert run_op(bpy.ops.import_anim.facial_mocap, filepath=str(path), character=character.name).finished
    out_path = tmp_path / "out.csv"
    out = run_op(bpy.ops.export_anim.livelink_csv, filepath=str(out_path), character=character.name)
    assert out.finished, out
    assert out_path.read_text().startswith("Timecode,BlendShapeCount,EyeBlinkLeft")
    back, original = core.livelink.read(out_path), core.livelink.read(path)
    assert back.n_samples == original.n_samples and back.dropped == 0         # dropped frames come back filled
    index = [core.retarget.ARKIT_NAMES.index(n) for n in ("jawOpen", "mouthSmileLeft", "browInnerUp")]
    np.testing.assert_allclose(back.weights[original.samples][:, index], original.weights[:, index], atol=1e-6)
    out = run_op(bpy.ops.export_anim.livelink_csv, filepath=str(tmp_path / "none.csv"), character="Nothing")
    assert not out.finished and not (tmp_path / "none.csv").exists()


# ------------------------------------------------------------------------------------------------------- CLI

def test_cli_run_with_a_character_then_retarget_again(scene, core, tmp_path, capfd):
    take = core.mocap.read(animface_path("JawMoCap.c3d"))
    take.positions = take.positions[:N_FRAMES]
    path = tmp_path / "jaw.csv"
    core.mocap.write(take, str(path))
    cli = addon_module("cli.commands")
    capfd.readouterr()
    assert cli.main(["run", str(path), "--out", str(tmp_path / "job"), "--no-curves", "--character", "sample"]) == 0
    out = capfd.readouterr().out
    assert "retargeted onto Sample Face: marker residual" in out
    blend = tmp_path / "job" / "jaw.blend"
    assert cli.main(["retarget", "--blend", str(blend), "--character", "Sample Face",
                     "--save", str(tmp_path / "again.blend")]) == 0
    assert "retargeted onto" in capfd.readouterr().out
    assert cli.main(["retarget", "--blend", str(blend), "--character", "Nobody", "--save",
                     str(tmp_path / "x.blend")]) == 1
    error = capfd.readouterr().err.strip().splitlines()[-1]
    assert "no object named 'Nobody'" in error and not (tmp_path / "x.blend").exists()


def test_fit_curves_keys_few_control_keys_that_follow_the_solve(projected, character, run_op, blend_data):
    assert run_op(bpy.ops.orthoface.retarget, model=projected.name, character=character.name).finished
    names = _arkit_names(character)
    frames = np.arange(1, N_FRAMES + 1, dtype=float)
    dense = _weights(character, blend_data, names, frames)
    out = run_op(bpy.ops.orthoface.retarget, model=projected.name, character=character.name, fit_curves=True)
    assert out.finished, out
    fitted = _weights(character, blend_data, names, frames)
    fcurve = blend_data.find_fcurve(character.data.shape_keys, blend_data.shape_key_data_path("jawOpen"))
    assert len(fcurve.keyframe_points) < N_FRAMES / 3
    # Within 0.1 mm at every marker place: a weight error of at most a few hundredths where the shape moves.
    assert np.abs(fitted[:, names.index("jawOpen")] - dense[:, names.index("jawOpen")]).max() < 0.05


def test_include_eyes_solves_the_eye_shapes_too(projected, character, run_op, blend_data):
    out = run_op(bpy.ops.orthoface.retarget, model=projected.name, character=character.name, include_eyes=True)
    assert out.finished, out
    assert out.messages("INFO")[-1].endswith("left out: none")
    names = _arkit_names(character)
    weights = _weights(character, blend_data, names, np.arange(1, N_FRAMES + 1, dtype=float))
    eyes = [i for i, n in enumerate(names) if n.startswith("eye")]
    assert weights[:, eyes].max() > 0.01


def test_the_whole_loop_on_a_livelink_take_gives_the_recording_back(scene, run_op, blend_data, core):
    """CSV → sample face → 41-marker take → regions, model, projection → Retarget onto the sample face (its own
    neutral as rest) → the recording's weights. Measured: jawOpen within 0.023 on average (max 0.057); dropped
    frames (gaps) get no key."""
    path = _livelink()
    assert run_op(bpy.ops.import_anim.facial_mocap, filepath=str(path)).finished
    coll = bpy.data.collections[path.stem]
    assert run_op(bpy.ops.orthoface.build_model, take=coll.name).finished
    model_obj = bpy.data.objects[f"{coll.name} Model"]
    assert run_op(bpy.ops.orthoface.project_take, take=coll.name, model=model_obj.name).finished
    assert run_op(bpy.ops.orthoface.add_sample_face).finished
    character = addon_module("operators.sample_face").SAMPLE_FACE_NAME
    out = run_op(bpy.ops.orthoface.retarget, model=model_obj.name, character=character, rest='CHARACTER')
    assert out.finished, "\n".join(m for _, m in out.reports)
    recording = core.livelink.read(path)
    fcurve = blend_data.find_fcurve(bpy.data.objects[character].data.shape_keys,
                                    blend_data.shape_key_data_path("jawOpen"))
    key_frames, values = blend_data.read_fcurve_keys(fcurve)
    np.testing.assert_array_equal(key_frames, 1 + recording.samples)              # no key in a gap
    truth = recording.weights[:, core.retarget.ARKIT_NAMES.index("jawOpen")]
    error = np.abs(values - truth)
    assert error.mean() < 0.04 and error.max() < 0.12


def test_a_refused_retarget_names_retarget_not_bake(projected, character, run_op, blend_data):
    """The what-plays refusal comes through Bake's reader; the animator pressed Retarget, and the message says so."""
    model = addon_module("operators.model_data").get_model(projected)
    fcurve = blend_data.find_fcurve(projected.data.shape_keys, blend_data.shape_key_data_path(model.names[0]))
    fcurve.keyframe_points[5].co = (fcurve.keyframe_points[5].co[0], float("nan"))
    out = run_op(bpy.ops.orthoface.retarget, model=projected.name, character=character.name)
    assert not out.finished
    errors = " ".join(out.messages("ERROR"))
    assert errors.startswith("Retarget refused") and "Bake" not in errors and "NaN" in errors, errors
