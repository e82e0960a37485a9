"""`make demo`'s Blender job (bench/demo.py) on a short take: every step runs through the operators, writes its
files, and the edits do what the demo says (brow up, jaw down, locked halves still, the panels differ)."""

import json

import bpy
import numpy as np
import pytest

from bench import demo


def _panels(path):
    """The three panels (thirds) of a comparison PNG as (H, W/3, 3) float arrays."""
    image = bpy.data.images.load(str(path))
    try:
        width, height = image.size
        pixels = np.empty(width * height * 4, np.float32)
        image.pixels.foreach_get(pixels)
    finally:
        bpy.data.images.remove(image)
    rgb = pixels.reshape(height, width, 4)[..., :3]
    third = width // 3
    return [rgb[:, k * third:(k + 1) * third] for k in range(3)]


@pytest.fixture(scope="module")
def short_demo(addon, tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    lines = []
    result = demo.run(out, seconds=8.0, rate=30.0, render_size=(360, 120), echo=lines.append)
    yield result, lines
    bpy.ops.wm.read_homefile(use_empty=True)


def test_every_step_runs_and_writes_its_files(short_demo):
    result, lines = short_demo
    assert [what for what, _, _ in result.steps] == [
        "write take", "import", "auto regions", "build", "project", "fit curves", "raise brow", "open jaw",
        "bake, export", "figure 6", "bind face", "render", "report", "save"]
    assert len(lines) == len(result.steps)
    assert {"take", "edited take", "brow comparison", "jaw comparison", "report", "report data",
            "blend"} <= set(result.files)
    assert sum(what.startswith("plot ") for what in result.files) >= 4
    for what, path in result.files.items():
        assert path.is_file() and path.stat().st_size > 0, what
        assert path.parent == result.out
    report = json.loads(result.files["report data"].read_text())
    assert report["model"]["components"] == 30
    assert 0 < report["curve_fit"]["keys_after"] < report["curve_fit"]["keys_before"]     # the fit's key reduction
    assert "keys ->" in result.figures["curve_fit"]


def test_live_propagation_moves_the_free_half_and_never_the_locked_one(short_demo):
    result, _ = short_demo
    brow, jaw = result.figures["right_eyebrow"], result.figures["jaw"]
    assert brow["live"].startswith("Propagated edits of right_eyebrow ") and "to forehead" in brow["live"]
    assert "locked" not in brow["live"]
    assert jaw["live"].startswith("Propagated edits of jaw ") and "lower_lip" in jaw["live"]
    assert "locked: forehead, left_eyebrow, right_eyebrow, left_eye, right_eye" in jaw["live"]
    assert jaw["locked_change_sigma"] == 0.0                                # the lock is bit-exact
    assert brow["frames_changed"] > 0 and jaw["frames_changed"] > 0
    # Keying the span re-splines the control curve a little beyond it (Catmull-Rom: two keys either side).
    assert brow["outside_window_sigma"] < 0.1 and jaw["outside_window_sigma"] < 0.1


def test_the_exported_take_carries_the_edits(short_demo):
    result, _ = short_demo
    travel = result.figures["travel_mm"]
    assert travel["right_eyebrow"] > 0.8 * demo.BROW_RAISE_MM
    assert travel["jaw"] > 0.8 * demo.JAW_OPEN_MM
    # Away from the edits: the fit's error, plus the refit of the propagated control keys' spans.
    assert travel["elsewhere"] < 2 * demo.CURVE_TOLERANCE_MM
    lift = result.figures["lift_mm"]
    assert lift["brow"]["right_eyebrow"] > 0.8 * demo.BROW_RAISE_MM
    assert lift["jaw"]["jaw"] < -0.8 * demo.JAW_OPEN_MM
    assert lift["jaw"]["lower_lip"] < -1.0                              # the lip follows the jaw
    assert abs(lift["jaw"]["right_eyebrow"]) < demo.CURVE_TOLERANCE_MM  # upper face locked for the jaw


def test_the_brow_raise_does_figure_6(short_demo):
    """The paper's Figure 6: raising the right brow lifts the left with it, and the frames stay natural."""
    result, lines = short_demo
    six = result.figures["figure_6"]
    right, left = np.array(six["right_mm"]), np.array(six["left_mm"])
    assert len(right) >= 5 and (right > 0.4 * demo.BROW_RAISE_MM).all()
    assert (left >= demo.FIGURE_6_SHARE * right).all(), left / right
    assert six["max_naturalness"] < six["threshold"]                 # the propagation stays natural
    # ... and so do the curves live mode wrote (the span refit keeps its naturalness bound) and the curves now
    # (the curve fit with it).
    assert six["max_naturalness_written"] < six["threshold"], six
    assert six["max_naturalness_curves"] < six["threshold"], six
    line = next(line for what, line, _ in result.steps if what == "figure 6")
    assert "follows the right" in line and "NOT MET" not in line


@pytest.mark.parametrize("what", ["brow comparison", "jaw comparison"])
def test_the_three_panels_differ_where_the_edit_was_made(short_demo, what):
    original, edit_only, final = _panels(short_demo[0].files[what])
    assert original.max() > 0.2                                        # a face was drawn
    # Shifts are whole panels, so the edit alone and the propagation each change some pixels.
    assert np.abs(edit_only - original).max() > 0.05
    assert np.abs(final - edit_only).max() > 0.05
