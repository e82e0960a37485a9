"""The Write Quality Report operator: the same figures as core.report on the take's keys, the files, the
refusals (no model, no folder for an unsaved file, a take that is gone), and the Output panel's button."""

import json
import sys

import bpy
import numpy as np
import pytest
from conftest import scene_state
from test_panels import draw


@pytest.fixture
def projected(scene, run_op, core, tmp_path):
    take = core.synth.demo_take(seconds=5.0, rate=60.0, seed=4)
    path = tmp_path / "demo.c3d"
    core.mocap.write(take, str(path))
    assert run_op(bpy.ops.import_anim.facial_mocap, filepath=str(path), stabilize=True, scale=2.0).finished
    assert run_op(bpy.ops.orthoface.auto_regions).finished
    assert run_op(bpy.ops.orthoface.build_model).finished
    assert run_op(bpy.ops.orthoface.project_take).finished
    return take


def test_report_matches_core_on_the_take_in_millimetres(projected, run_op, addon, take_data, schema, tmp_path):
    out = run_op(bpy.ops.orthoface.write_report, directory=str(tmp_path / "report"))
    assert out.finished, out
    assert any("report.md" in message for message in out.messages("INFO"))
    figures = json.loads((tmp_path / "report" / "report.json").read_text())
    for name in ("report.md", "variance.png", "held_out.png", "propagation.png", "naturalness.png"):
        assert (tmp_path / "report" / name).is_file()

    core_report = sys.modules[addon.__name__ + ".core.report"]
    model_ops = sys.modules[addon.__name__ + ".operators.model"]
    obj = bpy.data.objects["demo Model"]
    coll = bpy.data.collections["demo"]
    markers = take_data.take_markers(coll)
    positions = take_data.read_take_positions(coll, markers)
    labels = [schema.marker_label(m) for m in markers]
    report_ops = sys.modules[addon.__name__ + ".operators.report"]
    model, frames = model_ops.get_model(obj), take_data.take_sample_frames(coll, markers)
    direct = core_report.quality_figures(model, positions, labels, 60.0, take_name="demo", frames=frames,
                                         scale=2.0, edited_weights=report_ops.edited_weights(obj, model, frames))
    assert figures == direct
    # Nothing edited yet: the curves as they are now are the take as captured.
    assert figures["naturalness"]["edited"]["frames_changed"] == 0
    assert figures["naturalness"]["edited"]["distance"] == pytest.approx(figures["naturalness"]["distance"],
                                                                         abs=1e-3)
    # The import scale is undone: the same take at scale 1 gives the same millimetres.
    unscaled = core_report.quality_figures(model_ops.get_model(obj), positions / 2.0, labels, 60.0, scale=1.0)
    assert figures["held_out"]["rmse_mm"] == pytest.approx(unscaled["held_out"]["rmse_mm"], rel=1e-3)
    assert 0.01 < figures["held_out"]["rmse_mm"] < 20.0
    assert figures["take"]["frames"] == projected.n_frames and figures["curve_fit"] is None


def test_the_curve_fit_reaches_the_report(projected, run_op, tmp_path):
    assert run_op(bpy.ops.orthoface.fit_curves, tolerance=0.5).finished
    assert run_op(bpy.ops.orthoface.write_report, directory=str(tmp_path)).finished
    curves = json.loads((tmp_path / "report.json").read_text())["curve_fit"]
    n_frames = projected.n_frames
    assert curves["keys_before"] == 30 * n_frames and 0 < curves["keys_after"] < curves["keys_before"]
    assert curves["key_reduction"] == pytest.approx(1 - curves["keys_after"] / curves["keys_before"])
    assert curves["tolerance_mm"] == pytest.approx(0.5) and curves["regions_fitted"] == 10
    assert "fewer" in (tmp_path / "report.md").read_text()
    # Baked back to dense keys: no curve fit to report.
    assert run_op(bpy.ops.orthoface.bake_curves).finished
    assert run_op(bpy.ops.orthoface.write_report, directory=str(tmp_path)).finished
    assert json.loads((tmp_path / "report.json").read_text())["curve_fit"] is None


def test_refusals_change_nothing_and_write_nothing(scene, run_op, projected, tmp_path):
    before = scene_state()
    out = run_op(bpy.ops.orthoface.write_report)                       # no folder, and the file was never saved
    assert not out.finished and "Save the .blend first" in out.messages("ERROR")[0]
    out = run_op(bpy.ops.orthoface.write_report, model="Nope", directory=str(tmp_path))
    assert not out.finished and "No object named 'Nope'" in out.messages("ERROR")[0]
    obj = bpy.data.objects["demo Model"]
    stored = {key: obj[key] for key in ("orthoface_projection_take", "orthoface_projection_take_id",
                                        "orthoface_model_take")}
    for key in stored:                                  # the take is gone (a renamed one is found by its id)
        obj[key] = "gone"
    out = run_op(bpy.ops.orthoface.write_report, directory=str(tmp_path))
    assert not out.finished and "no take to report on" in out.messages("ERROR")[0]
    for key, value in stored.items():
        obj[key] = value
    assert scene_state() == before
    assert not list(tmp_path.glob("report.*"))
    assert obj.name == "demo Model"


def test_report_next_to_a_saved_file(projected, run_op, tmp_path):
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "take.blend"))
    assert run_op(bpy.ops.orthoface.write_report).finished                 # default: //orthoface_report
    assert (tmp_path / "orthoface_report" / "report.md").is_file()


def test_no_model_no_report(scene, run_op):
    out = run_op(bpy.ops.orthoface.write_report)
    assert not out.finished
    assert "Build a model and project a take first" in " ".join(message for _, message in out.reports)


def test_output_panel_has_the_report_button(projected):
    assert ("operator", "orthoface.write_report") in draw("VIEW3D_PT_orthoface_output")


def test_report_figures_are_finite_numbers(projected, run_op, tmp_path):
    assert run_op(bpy.ops.orthoface.write_report, directory=str(tmp_path)).finished
    figures = json.loads((tmp_path / "report.json").read_text())
    distances = np.array(figures["naturalness"]["distance"], dtype=float)
    assert np.isfinite(distances).all() and distances.mean() > 1.0


def test_the_naturalness_shows_the_edits_beside_the_take(projected, run_op, addon, tmp_path):
    """A supervisor sees what the edits did: the curves as they are now beside the take as captured."""
    obj = bpy.data.objects["demo Model"]
    model = sys.modules[addon.__name__ + ".operators.model"].get_model(obj)
    name = model.names[model.region_components["jaw"][0]]
    blend_data = sys.modules[addon.__name__ + ".operators.blend_data"]
    fcurve = blend_data.find_fcurve(obj.data.shape_keys, blend_data.shape_key_data_path(name))
    edited = [point for point in fcurve.keyframe_points if 100 <= point.co[0] <= 140]
    for point in edited:
        point.co[1] += 4.0                                                 # a 4σ jaw edit over 41 frames
    fcurve.update()
    assert run_op(bpy.ops.orthoface.write_report, directory=str(tmp_path)).finished
    nat = json.loads((tmp_path / "report.json").read_text())["naturalness"]
    original = np.array(nat["distance"], dtype=float)
    now = np.array(nat["edited"]["distance"], dtype=float)
    rows = (np.array(nat["frames"]) >= 100) & (np.array(nat["frames"]) <= 140)
    assert nat["edited"]["frames_changed"] == len(edited) == rows.sum()
    assert (now[rows] > original[rows]).all()
    assert now[~rows] == pytest.approx(original[~rows], abs=1e-3)
    markdown = (tmp_path / "report.md").read_text()
    assert "the take as captured" in markdown and f"the curves now ({len(edited)} frames changed" in markdown
