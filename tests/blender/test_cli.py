"""The command line: `python -m cli` as a farm runs it (subprocesses with the venv's python) and the same
commands in-process through the add-on (``main(argv)``, as ``blender -c orthoface`` calls them)."""

import json
import os
import subprocess
import sys

import bpy
import numpy as np
import pytest

from cli.headless import REPO_ROOT, addon_module
from testdata import animface_path

SUBCOMMANDS = ("run", "import", "stabilize", "regions", "fill-gaps", "build", "project", "propagate", "fit-curves",
               "bake", "export", "render", "report", "retarget")


def python_cli(*args, timeout=600):
    """Run ``python -m cli ARGS`` from the repository root with this venv's python."""
    env = {key: value for key, value in os.environ.items() if key != "BLENDER_USER_RESOURCES"}
    return subprocess.run([sys.executable, "-m", "cli", *map(str, args)], cwd=REPO_ROOT, capture_output=True,
                          text=True, timeout=timeout, env=env)


def assert_one_line_error(stderr: str, command: str, *fragments):
    lines = stderr.strip().splitlines()
    assert "Traceback" not in stderr
    errors = [line for line in lines if ": error: " in line or line.startswith(("Error", "ERROR"))]
    assert len(errors) == 1, stderr
    assert lines[-1] == errors[0] and lines[-1].startswith(f"orthoface {command}: error: "), stderr
    for fragment in fragments:
        assert fragment in lines[-1], lines[-1]


@pytest.fixture
def cli(addon):
    return addon_module("cli.commands")


@pytest.fixture
def run_cli(cli, capfd):
    """``run_cli(*argv) -> (exit code, stdout, stderr)`` in this process (the blender -c path)."""

    def run(*argv):
        sys.stdout.flush()
        capfd.readouterr()
        code = cli.main([str(a) for a in argv])
        sys.stdout.flush()
        captured = capfd.readouterr()
        return code, captured.out, captured.err

    return run


@pytest.fixture(scope="module")
def demo_files(tmp_path_factory, addon):
    """A demo take written as C3D, and the .blend `run` makes of it (in-process)."""
    core = sys.modules[addon.__name__ + ".core"]
    folder = tmp_path_factory.mktemp("cli_demo")
    take = core.synth.demo_take(seconds=6.0, rate=60.0, seed=2)
    c3d = folder / "demo.c3d"
    core.mocap.write(take, c3d)
    out, dense = folder / "run", folder / "dense"
    assert addon_module("cli.commands").main(["run", str(c3d), "--out", str(out)]) == 0
    assert addon_module("cli.commands").main(["run", str(c3d), "--out", str(dense), "--no-curves", "--no-face"]) == 0
    return {"take": take, "c3d": c3d, "blend": out / "demo.blend", "out": out, "folder": folder,
            "dense": dense / "demo.blend"}


# --------------------------------------------------------------------------------------------- help

def test_help_at_every_level_without_blender():
    top = python_cli("--help")
    assert top.returncode == 0 and "usage: python -m cli" in top.stdout
    for name in SUBCOMMANDS:
        assert name in top.stdout
    for name in SUBCOMMANDS:
        result = python_cli(name, "--help")
        assert result.returncode == 0, result.stderr
        assert result.stdout.startswith(f"usage: python -m cli {name}"), result.stdout
    # --help and usage errors answer before Blender loads: bpy is never imported for them.
    usage = python_cli("build")
    assert usage.returncode == 2 and "--save" in usage.stderr and "Traceback" not in usage.stderr


def test_registered_blender_command_answers_help(cli, capfd):
    assert cli._handle is not None, "the add-on did not register its command line"
    # Registering the same id again is refused with a warning: proof that 'orthoface' is registered.
    capfd.readouterr()
    duplicate = bpy.utils.register_cli_command("orthoface", lambda argv: 0)
    bpy.utils.unregister_cli_command(duplicate)
    assert 'duplicate command "orthoface"' in capfd.readouterr().err
    for argv in (["--help"], *([name, "--help"] for name in SUBCOMMANDS)):
        assert cli.blender_command(argv) == 0
        out = capfd.readouterr().out
        assert out.startswith("usage: blender -c orthoface"), out
    assert cli.blender_command(["no-such-command"]) == 2


def test_unregister_removes_the_command(cli, capfd):
    cli.unregister()
    try:
        assert cli._handle is None
        capfd.readouterr()
        probe = bpy.utils.register_cli_command("orthoface", lambda argv: 0)
        bpy.utils.unregister_cli_command(probe)
        assert "duplicate" not in capfd.readouterr().err
    finally:
        cli.register()
    assert cli._handle is not None


# --------------------------------------------------------------------------------------------- farm job

def figures_frame(stderr: str) -> str:
    """The frame `run` rendered preview.png at (its progress line on stderr)."""
    return next(line for line in stderr.splitlines() if "preview.png: frame " in line).split("frame ")[1].split(",")[0]


def _pixels(path):
    image = bpy.data.images.load(str(path))
    try:
        pixels = np.empty(image.size[0] * image.size[1] * 4, np.float32)
        image.pixels.foreach_get(pixels)
        return pixels.reshape(image.size[1], image.size[0], 4)[:, :, :3]
    finally:
        bpy.data.images.remove(image)


def test_run_on_an_animface_take_writes_the_blend_and_the_report(tmp_path, addon):
    take = animface_path("JawMoCap.c3d")
    out = tmp_path / "job"
    result = python_cli("run", take, "--out", out)
    assert result.returncode == 0, result.stderr
    assert "Traceback" not in result.stderr
    assert "[1/" in result.stderr and "quality report" in result.stderr          # progress on stderr
    written = [line.removeprefix("wrote ") for line in result.stdout.splitlines()]
    assert all(line.startswith("wrote ") for line in result.stdout.splitlines())  # stdout: results only
    expected = {"JawMoCap.blend", "report.md", "report.json", "variance.png", "held_out.png", "propagation.png",
                "naturalness.png", "preview.png"}
    assert {os.path.basename(path) for path in written} == expected
    for name in expected:
        assert (out / name).stat().st_size > 0

    figures = json.loads((out / "report.json").read_text())
    assert figures["take"]["name"] == "JawMoCap" and figures["take"]["frames"] == 1590
    assert figures["model"]["components"] == 30
    assert min(figures["variance"]["regions"].values()) > 0.5
    assert 0.1 < figures["held_out"]["rmse_mm"] < 10.0                            # millimetres, not metres
    two_seconds = figures["propagation"]["2s"]
    assert two_seconds["rmse_mm"]["conditional"] < two_seconds["rmse_mm"]["none"]
    assert two_seconds["fidelity"]["conditional"] == pytest.approx(1.0)
    assert len(figures["naturalness"]["distance"]) == 1590
    markdown = (out / "report.md").read_text()
    assert "![naturalness](naturalness.png)" in markdown
    assert "(preview.png)" in markdown.split("## Variance kept")[0]                # the report links the preview
    # preview.png shows faces, not points: it covers far more of the image than the markers alone do.
    points = tmp_path / "points.png"
    result = python_cli("render", "--blend", out / "JawMoCap.blend", "--out", points, "--display", "POINTS",
                        "--frame", figures_frame(result.stderr))
    assert result.returncode == 0, result.stderr
    covered = {name: (_pixels(path).max(axis=2) > 0.08).mean() for name, path in (("faces", out / "preview.png"),
                                                                                   ("points", points))}
    print(f"covered pixel fraction: faces {covered['faces']:.3f}, points only {covered['points']:.3f}")
    assert covered["faces"] > 0.15 and covered["faces"] > 5 * covered["points"]

    # The saved .blend holds the take, the model and its curves.
    bpy.ops.wm.open_mainfile(filepath=str(out / "JawMoCap.blend"))
    model_ops = addon_module("operators.model")
    models = addon_module("operators.base").model_objects()
    assert [obj.name for obj in models] == ["JawMoCap Model"]
    assert bpy.data.collections["JawMoCap"].get("orthoface_stabilized")
    assert len(model_ops.model_key(models[0]).key_blocks) == 31
    bpy.ops.wm.read_homefile(use_empty=True)


def test_plots_decode_in_blender_as_written(demo_files, addon):
    """Blender's own PNG reader sees the pixels core.plot wrote (an independent decoder)."""
    plot = sys.modules[addon.__name__ + ".core.plot"]
    path = demo_files["out"] / "variance.png"
    ours = plot.read_png(path)
    image = bpy.data.images.load(str(path))
    try:
        width, height = image.size
        pixels = np.empty(width * height * 4, np.float32)
        image.pixels.foreach_get(pixels)
    finally:
        bpy.data.images.remove(image)
    theirs = np.round(pixels.reshape(height, width, 4)[::-1, :, :3] * 255).astype(np.uint8)   # bottom row first
    assert (height, width) == ours.shape[:2]
    np.testing.assert_array_equal(theirs, ours)


# --------------------------------------------------------------------------------------------- bad input

def test_truncated_take_exits_with_one_line(tmp_path):
    source = animface_path("JawMoCap.c3d")
    truncated = tmp_path / "JawMoCap.c3d"
    truncated.write_bytes(source.read_bytes()[:200_000])
    out = tmp_path / "job"
    result = python_cli("run", truncated, "--out", out)
    assert result.returncode == 1
    assert_one_line_error(result.stderr, "run", "truncated", "JawMoCap.c3d")
    assert result.stdout == ""
    assert not (out / "JawMoCap.blend").exists()


def test_corrupt_blend_exits_with_one_line(tmp_path, demo_files):
    broken = tmp_path / "broken.blend"
    broken.write_bytes(demo_files["blend"].read_bytes()[:5000])
    result = python_cli("report", "--blend", broken, "--out", tmp_path / "report")
    assert result.returncode == 1
    assert_one_line_error(result.stderr, "report", "broken.blend")
    assert not (tmp_path / "report" / "report.json").exists()


def test_missing_and_wrong_files(run_cli, tmp_path, demo_files):
    code, out, err = run_cli("report", "--blend", tmp_path / "nothing.blend", "--out", tmp_path)
    assert code == 1 and out == ""
    assert_one_line_error(err, "report", "does not exist")
    code, _, err = run_cli("build", "--blend", demo_files["c3d"], "--save", tmp_path / "x.blend")
    assert code == 1
    assert_one_line_error(err, "build", "should end in .blend")
    code, _, err = run_cli("export", tmp_path / "take.fbx", "--blend", demo_files["blend"])
    assert code == 1
    assert_one_line_error(err, "export", ".c3d")


def test_an_output_folder_that_cannot_be_made(run_cli, tmp_path, demo_files):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    code, out, err = run_cli("run", demo_files["c3d"], "--out", blocker / "job")
    assert code == 1 and out == ""
    assert_one_line_error(err, "run", str(blocker))


def _write_edit(path, document):
    path.write_text(json.dumps(document))
    return path


def test_unknown_region_in_the_edit(run_cli, tmp_path, demo_files):
    edit = _write_edit(tmp_path / "edit.json", {"changes": [{"region": "left_ear", "offset": [1, 0, 0],
                                                             "frames": [10, 40]}]})
    saved = tmp_path / "edited.blend"
    code, out, err = run_cli("propagate", "--blend", demo_files["blend"], "--edit", edit, "--save", saved)
    assert code == 1 and out == ""
    assert_one_line_error(err, "propagate", "unknown region 'left_ear'", "jaw")
    assert not saved.exists()


@pytest.mark.parametrize("document, fragment", [
    ({"changes": []}, "non-empty 'changes'"),
    ({"changes": [{"blendshape": "jaw.9", "offset": 1, "frames": [1, 5]}]}, "unknown blendshape 'jaw.9'"),
    ({"changes": [{"region": "jaw", "offset": [1, 2], "frames": [1, 5]}]}, "has 3 blendshapes"),
    ({"method": "magic", "changes": [{"region": "jaw", "offset": [1, 0, 0], "frames": [1, 5]}]}, "unknown method"),
    ({"locks": ["jaw"], "changes": [{"region": "jaw", "offset": [1, 0, 0], "frames": [1, 5]}]}, "which the edit locks"),
    ({"changes": [{"region": "jaw", "offset": [1, 0, 0], "frames": [5000, 6000]}]}, "miss the take's frames"),
    ({"changes": [{"region": "jaw", "offset": [1, 0, 0], "frames": [9, 2]}]}, "before the first"),
    ({"changes": [{"region": "jaw", "offset": [40, 0, 0], "frames": [300, 420]}]}, "40 σ is past the limit of ±10"),
    ({"changes": [{"region": "jaw", "offset": [1e4, 0, 0], "frames": [300, 420]}]}, "10000 σ is past the limit"),
    ({"changes": [{"blendshape": "jaw.1", "offset": 1e30, "frames": [300, 420]}]}, "1e+30 σ is past the limit"),
    ({"changes": [{"blendshape": "jaw.1", "offset": 8, "frames": [100, 160], "ease": "constant"},
                  {"blendshape": "jaw.1", "offset": 8, "frames": [100, 160], "ease": "constant"}]},
     "refused: jaw.1 would reach"),
])
def test_bad_edits_name_the_problem(run_cli, tmp_path, demo_files, document, fragment):
    edit = _write_edit(tmp_path / "edit.json", document)
    code, _, err = run_cli("propagate", "--blend", demo_files["blend"], "--edit", edit, "--save",
                           tmp_path / "out.blend")
    assert code == 1
    assert_one_line_error(err, "propagate", fragment)
    assert not (tmp_path / "out.blend").exists()


def test_edit_file_that_is_not_json(run_cli, tmp_path, demo_files):
    edit = tmp_path / "edit.json"
    edit.write_text('{"changes": [')
    code, _, err = run_cli("propagate", "--blend", demo_files["blend"], "--edit", edit, "--save",
                           tmp_path / "out.blend")
    assert code == 1
    assert_one_line_error(err, "propagate", "not valid JSON", "line 1")


def test_a_model_that_does_not_match_the_take(run_cli, tmp_path, demo_files):
    """Project a take whose markers are not the model's: the operator's error, as one line."""
    other = tmp_path / "other.csv"
    take = demo_files["take"]
    core = sys.modules[addon_module("core").__name__]
    renamed = core.mocap.Take(labels=[f"M{i}" for i in range(take.n_markers)], positions=take.positions,
                              rate=take.rate, first_frame=take.first_frame, source_path="")
    core.mocap.write(renamed, other)
    both = tmp_path / "both.blend"
    code, _, err = run_cli("import", other, "--blend", demo_files["blend"], "--save", both)
    assert code == 0, err
    code, _, err = run_cli("project", "--blend", both, "--take", "other", "--model", "demo Model", "--save",
                           tmp_path / "x.blend")
    assert code == 1
    assert_one_line_error(err, "project", "lacks", "demo Model")


# --------------------------------------------------------------------------------------------- edits

def test_propagate_applies_the_edit_with_locks_and_method(run_cli, tmp_path, demo_files):
    edit = _write_edit(tmp_path / "edit.json", {
        "method": "pinned", "strength": 0.8, "locks": ["forehead", "left_eyebrow", "right_eyebrow"],
        "changes": [{"blendshape": "jaw.1", "offset": 2.0, "frames": [100, 160], "ease": "smooth"}]})
    saved = tmp_path / "edited.blend"
    code, out, err = run_cli("propagate", "--blend", demo_files["dense"], "--edit", edit, "--save", saved)
    assert code == 0, err
    assert out.strip() == f"wrote {saved}"
    assert "Propagated edits of jaw" in err                           # the operator's report, on stderr

    blend_data = addon_module("operators.blend_data")
    model_ops = addon_module("operators.model")

    def weights(path):
        bpy.ops.wm.open_mainfile(filepath=str(path))
        obj = bpy.data.objects["demo Model"]
        model = model_ops.get_model(obj)
        frames = np.arange(1, 361, dtype=float)
        values = blend_data.read_shape_key_values(model_ops.model_key(obj), model.names, frames)
        return model, obj, values

    model, _, before = weights(demo_files["dense"])
    model, obj, after = weights(saved)
    assert obj.orthoface.method == "pinned" and obj.orthoface.lock_forehead and not obj.orthoface.lock_jaw
    assert obj.orthoface.strength == pytest.approx(0.8)
    jaw1 = model.names.index("jaw.1")
    change = after - before
    np.testing.assert_allclose(change[129, jaw1], 2.0, atol=1e-4)           # frame 130: the middle of the ease
    assert np.abs(change[:98]).max() < 1e-6 and np.abs(change[162:]).max() < 1e-6   # outside the edit
    for region in ("forehead", "left_eyebrow", "right_eyebrow"):
        assert np.abs(change[:, model.region_components[region]]).max() < 1e-6     # locked
    assert np.abs(change[:, model.region_components["lower_lip"]]).max() > 1e-3    # propagated
    bpy.ops.wm.read_homefile(use_empty=True)


def test_propagate_widens_the_edited_slider_so_the_viewport_shows_the_edit(run_cli, tmp_path, demo_files):
    edit = _write_edit(tmp_path / "edit.json", {
        "changes": [{"blendshape": "jaw.1", "offset": 7.5, "frames": [100, 160], "ease": "constant"}]})
    saved = tmp_path / "edited.blend"
    code, _, err = run_cli("propagate", "--blend", demo_files["dense"], "--edit", edit, "--save", saved)
    assert code == 0, err
    blend_data = addon_module("operators.blend_data")
    model_ops = addon_module("operators.model")
    bpy.ops.wm.open_mainfile(filepath=str(saved))
    obj = bpy.data.objects["demo Model"]
    model, key = model_ops.get_model(obj), model_ops.model_key(obj)
    frames = np.arange(1, 361, dtype=float)
    curves = blend_data.read_shape_key_values(key, model.names, frames)
    low, high = model_ops.slider_ranges(key, model.names)
    assert (curves.min(axis=0) >= low).all() and (curves.max(axis=0) <= high).all() and high.max() <= 10.0
    k = model.names.index("jaw.1")
    assert np.abs(curves[99:160, k]).max() > 5.0                     # past the slider Project Take gave it
    bpy.context.scene.frame_set(130)
    assert key.key_blocks["jaw.1"].value == pytest.approx(curves[129, k], rel=1e-6)
    bpy.ops.wm.read_homefile(use_empty=True)


def test_pipeline_step_by_step_then_bake_and_export(run_cli, tmp_path, demo_files):
    """import → stabilize → regions → build → project → bake → export, each step on the last one's .blend."""
    core = addon_module("core")
    steps = [
        ("import", demo_files["c3d"], "--save", tmp_path / "1.blend"),
        ("stabilize", "--blend", tmp_path / "1.blend", "--save", tmp_path / "2.blend"),
        ("regions", "--blend", tmp_path / "2.blend", "--save", tmp_path / "3.blend"),
        ("build", "--blend", tmp_path / "3.blend", "--save", tmp_path / "4.blend"),
        ("project", "--blend", tmp_path / "4.blend", "--save", tmp_path / "5.blend"),
        ("bake", "--blend", tmp_path / "5.blend", "--name", "demo edited", "--save", tmp_path / "6.blend"),
        ("export", tmp_path / "out.trc", "--blend", tmp_path / "6.blend", "--take", "demo edited",
         "--restore-head-motion"),
    ]
    for argv in steps:
        code, _, err = run_cli(*argv)
        assert code == 0, f"{argv[0]}: {err}"
    back = core.mocap.read(tmp_path / "out.trc")
    take = demo_files["take"]
    assert back.labels == take.labels and back.n_frames == take.n_frames
    # Unedited: bake and export with the head motion restored give the take back (TRC keeps ~1e-5 m).
    assert np.nanmax(np.abs(back.positions - take.positions)) < 1e-4
    code, _, err = run_cli("report", "--blend", tmp_path / "5.blend", "--out", tmp_path / "report")
    assert code == 0, err
    assert json.loads((tmp_path / "report" / "report.json").read_text())["take"]["name"] == "demo"
    bpy.ops.wm.read_homefile(use_empty=True)


def test_subcommands_waiting_for_their_operator_say_so(run_cli, tmp_path, demo_files, cli):
    for name, idname, extra in (("fit-curves", "orthoface.fit_curves", ["--save", tmp_path / "x.blend"]),
                                ("render", "orthoface.render_preview", ["--out", tmp_path / "png"])):
        if cli.operator_available(idname):
            continue
        code, _, err = run_cli(name, "--blend", demo_files["blend"], *extra)
        assert code == 1
        assert_one_line_error(err, name, "not available in this build")


def test_render_writes_the_comparison(run_cli, tmp_path, demo_files, cli):
    assert cli.operator_available("orthoface.render_preview")
    code, out, err = run_cli("render", "--blend", demo_files["blend"], "--out", tmp_path / "one.png", "--frame", "60",
                             "--size", "480", "160")
    assert code == 0, err
    assert out.strip() == f"wrote {tmp_path / 'one.png'}"
    image = bpy.data.images.load(str(tmp_path / "one.png"))
    try:
        assert tuple(image.size) == (480, 160)
        pixels = np.empty(480 * 160 * 4, np.float32)
        image.pixels.foreach_get(pixels)
        assert np.ptp(pixels.reshape(-1, 4)[:, :3]) > 0.2             # something drawn, not a blank frame
    finally:
        bpy.data.images.remove(image)
    code, out, err = run_cli("render", "--blend", demo_files["blend"], "--out", tmp_path / "seq_", "--frames", "60",
                             "62", "--size", "240", "80")
    assert code == 0, err
    assert len(out.splitlines()) == 3 and all(line.endswith(".png") for line in out.splitlines())
    code, _, err = run_cli("render", "--blend", demo_files["blend"], "--out", tmp_path / "x.png", "--frames", "9", "2")
    assert code == 1
    assert_one_line_error(err, "render", "before the first")


def test_bind_then_render_shows_the_face(run_cli, tmp_path, demo_files):
    """`bind` with the sample face by default, or a mesh of the file with an alignment; `render` draws faces."""
    bound = tmp_path / "bound.blend"
    code, out, err = run_cli("bind", "--blend", demo_files["dense"], "--save", bound)
    assert code == 0, err
    assert out.strip() == f"wrote {bound}"
    bpy.ops.wm.open_mainfile(filepath=str(bound))
    face = bpy.data.objects["demo Model Face"]
    assert "sample face" in face["orthoface_face_alignment"] and len(face.data.shape_keys.key_blocks) == 31
    png = tmp_path / "face.png"
    code, _, err = run_cli("render", "--blend", bound, "--out", png, "--frame", "60", "--size", "480", "160")
    assert code == 0, err
    faces = (_pixels(png).max(axis=2) > 0.08).mean()
    code, _, err = run_cli("render", "--blend", bound, "--out", tmp_path / "dots.png", "--frame", "60", "--size",
                           "480", "160", "--display", "POINTS")
    assert code == 0, err
    assert faces > 5 * (_pixels(tmp_path / "dots.png").max(axis=2) > 0.08).mean()
    code, _, err = run_cli("bind", "--blend", bound, "--mesh", "demo Model Face", "--alignment", "AS_PLACED",
                           "--save", tmp_path / "again.blend")
    assert code == 0, err                                    # a bound face is rebound in place
    code, _, err = run_cli("bind", "--blend", bound, "--mesh", "Nothing", "--save", tmp_path / "x.blend")
    assert code == 1 and not (tmp_path / "x.blend").exists()
    assert_one_line_error(err, "bind", "No object named 'Nothing'")
    bpy.ops.wm.read_homefile(use_empty=True)


def test_fit_curves_step_and_its_key_reduction_in_the_report(run_cli, tmp_path, demo_files, cli):
    assert cli.operator_available("orthoface.fit_curves")
    fitted = tmp_path / "fitted.blend"
    # The demo face's regions move in lockstep: in mm alone (no naturalness bound) the fit keeps far fewer keys.
    code, _, err = run_cli("fit-curves", "--blend", demo_files["dense"], "--tolerance", "0.5",
                           "--naturalness-bound", "0", "--save", fitted)
    assert code == 0, err
    code, _, err = run_cli("report", "--blend", fitted, "--out", tmp_path / "report")
    assert code == 0, err
    curves = json.loads((tmp_path / "report" / "report.json").read_text())["curve_fit"]
    assert curves is not None and curves["key_reduction"] > 0.5
    # run fits curves too (with the default bound: fewer keys dropped on this face), and its report says by how much.
    run_report = json.loads((demo_files["out"] / "report.json").read_text())
    assert run_report["curve_fit"] is not None
    assert 0.2 < run_report["curve_fit"]["key_reduction"] < curves["key_reduction"]


def test_an_edit_over_a_gap_leaves_the_gap_unkeyed(run_cli, tmp_path, demo_files):
    core = addon_module("core")
    take = demo_files["take"]
    positions = take.positions.copy()
    chin = take.labels.index(take.regions["jaw"][0])
    positions[100:106, chin] = np.nan                              # samples 100..105: frames 101..106
    gappy = core.mocap.Take(labels=take.labels, positions=positions, rate=take.rate, first_frame=1, source_path="")
    source = tmp_path / "gappy.c3d"
    core.mocap.write(gappy, source)
    code, _, err = run_cli("run", source, "--out", tmp_path / "job", "--no-curves")
    assert code == 0, err
    edit = _write_edit(tmp_path / "edit.json", {"changes": [{"blendshape": "jaw.1", "offset": 1.0,
                                                             "frames": [90, 120], "ease": "constant"}]})
    code, _, err = run_cli("propagate", "--blend", tmp_path / "job" / "gappy.blend", "--edit", edit, "--save",
                           tmp_path / "edited.blend")
    assert code == 0, err
    bpy.ops.wm.open_mainfile(filepath=str(tmp_path / "edited.blend"))
    blend_data = addon_module("operators.blend_data")
    key = bpy.data.objects["gappy Model"].data.shape_keys
    frames, values = blend_data.read_fcurve_keys(blend_data.find_fcurve(key, blend_data.shape_key_data_path("jaw.1")))
    assert not np.isin(np.arange(101, 107), np.round(frames)).any()      # still no keys in the gap
    assert np.isin(np.arange(90, 101), np.round(frames)).all()
    bpy.ops.wm.read_homefile(use_empty=True)


def test_fill_gaps_keys_the_gap_and_restore_takes_it_back(run_cli, tmp_path, demo_files):
    core = addon_module("core")
    take = demo_files["take"]
    positions = take.positions.copy()
    positions[50:60, 3] = np.nan
    source = tmp_path / "holes.trc"
    core.mocap.write(core.mocap.Take(labels=take.labels, positions=positions, rate=take.rate, first_frame=1,
                                     source_path=""), source)
    code, _, err = run_cli("fill-gaps", "--take-file", source, "--method", "spline", "--save", tmp_path / "f.blend")
    assert code == 0, err
    code, _, err = run_cli("export", tmp_path / "filled.trc", "--blend", tmp_path / "f.blend")
    assert code == 0, err
    filled = core.mocap.read(tmp_path / "filled.trc")
    assert np.isfinite(filled.positions).all()
    assert np.nanmax(np.abs(filled.positions[50:60, 3] - take.positions[50:60, 3])) < 0.01     # within 1 cm
    code, _, err = run_cli("fill-gaps", "--blend", tmp_path / "f.blend", "--restore", "--save", tmp_path / "r.blend")
    assert code == 0, err
    code, _, err = run_cli("export", tmp_path / "restored.trc", "--blend", tmp_path / "r.blend")
    assert code == 0, err
    assert np.isnan(core.mocap.read(tmp_path / "restored.trc").positions[50:60, 3]).all()
    code, _, err = run_cli("fill-gaps", "--blend", tmp_path / "f.blend", "--method", "magic", "--save",
                           tmp_path / "x.blend")
    assert code == 1
    assert_one_line_error(err, "fill-gaps", "unknown gap-fill method 'magic'", "spline")


def test_an_edit_of_fitted_curves_moves_control_keys(run_cli, tmp_path, demo_files, cli):
    """After Fit Curves, the edit is written as control keys (refitted over its span), as an animator moves them:
    the curves stay sparse, the edit lands within the fit's tolerance, and propagation still runs."""
    assert cli.operator_available("orthoface.fit_curves")
    edit = _write_edit(tmp_path / "edit.json", {"locks": ["forehead"], "changes": [
        {"blendshape": "jaw.1", "offset": 2.0, "frames": [100, 220], "ease": "smooth"}]})
    saved = tmp_path / "edited.blend"
    code, _, err = run_cli("propagate", "--blend", demo_files["blend"], "--edit", edit, "--save", saved)
    assert code == 0, err
    assert "Propagated edits of jaw" in err
    blend_data = addon_module("operators.blend_data")
    model_ops = addon_module("operators.model")

    def jaw_curve(path):
        bpy.ops.wm.open_mainfile(filepath=str(path))
        obj = bpy.data.objects["demo Model"]
        model = model_ops.get_model(obj)
        fcurve = blend_data.find_fcurve(model_ops.model_key(obj), blend_data.shape_key_data_path("jaw.1"))
        frames = np.arange(1, 361, dtype=float)
        values = blend_data.read_shape_key_values(model_ops.model_key(obj), model.names, frames)
        return len(fcurve.keyframe_points), values, model

    keys_before, before, _ = jaw_curve(demo_files["blend"])
    keys_after, after, model = jaw_curve(saved)               # the model of the file open now
    # Still control keys, not 360 dense ones (this lockstep face keeps many keys under the naturalness bound:
    # 283 of 360 on jaw.1; the refit adds few).
    assert keys_after <= keys_before + 20 and keys_after < 340
    jaw1 = model.names.index("jaw.1")
    sigma_mm = 1e3 * model.standard_deviations[jaw1]                          # mm of marker motion per slider unit
    tolerance_sigma = 0.5 / sigma_mm
    assert after[159, jaw1] - before[159, jaw1] == pytest.approx(2.0, abs=2 * tolerance_sigma + 1e-3)
    forehead = model.region_components["forehead"]
    assert np.abs(after[:, forehead] - before[:, forehead]).max() < 1e-6     # locked
    bpy.ops.wm.read_homefile(use_empty=True)
