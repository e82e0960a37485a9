"""core.report: naturalness, the time split and held-out error, propagation figures, and the written report."""

import json

import numpy as np
import pytest
from scipy.stats import chi2

import core
from core import plot, report
from core.evaluate import propagation_quality
from core.model import OrthoBlendshapeModel
from core.synth import demo_take


@pytest.fixture(scope="module")
def demo():
    take = demo_take(seconds=10.0, rate=60.0, seed=5)
    reference = [take.labels.index(label) for label in take.reference_labels]
    stable = core.stabilize.remove_rigid_motion(take.positions, reference).positions
    model = OrthoBlendshapeModel.fit(stable, take.labels, take.regions)
    return take, stable, model


def test_naturalness_is_the_mahalanobis_distance(demo):
    _, stable, model = demo
    weights = model.project(stable)
    distance = report.weight_naturalness(model, weights)
    inverse = np.linalg.inv(model.weight_covariance)
    expected = np.sqrt(np.einsum("fi,ij,fj->f", weights, inverse, weights))
    np.testing.assert_allclose(distance, expected, rtol=1e-6)
    # On the fit take itself, the mean squared distance is exactly (F - 1) / F · K (weights have mean zero and
    # covariance weight_covariance there).
    n = len(weights)
    assert np.mean(distance ** 2) == pytest.approx((n - 1) / n * model.n_components, rel=1e-6)


def test_gaussian_threshold_is_the_chi_quantile():
    rng = np.random.default_rng(1)
    k = 12
    distance = np.linalg.norm(rng.normal(size=(20000, k)), axis=1)
    threshold = report.gaussian_threshold(k, 0.99)
    assert threshold == pytest.approx(np.sqrt(chi2.ppf(0.99, k)))
    assert np.mean(distance > threshold) == pytest.approx(0.01, abs=0.003)


def test_threshold_is_the_models_own_else_the_gaussians(demo):
    _, _, model = demo
    value, meaning = report.naturalness_threshold(model)
    assert value == model.naturalness_threshold and "99.9th percentile" in meaning
    stored_before_thresholds = OrthoBlendshapeModel.from_dict(
        {k: v for k, v in model.to_dict().items() if k != "naturalness_threshold"})
    value, meaning = report.naturalness_threshold(stored_before_thresholds)
    assert value == report.gaussian_threshold(model.n_components) and "Gaussian" in meaning


def test_naturalness_marks_gaps_and_checks_the_width(demo):
    _, stable, model = demo
    weights = model.project(stable[:5])
    weights[2, 4] = np.nan
    distance = report.weight_naturalness(model, weights)
    assert np.isnan(distance[2]) and np.isfinite(distance[[0, 1, 3, 4]]).all()
    with pytest.raises(ValueError, match="components"):
        report.weight_naturalness(model, weights[:, :-1])


def test_an_exaggerated_face_is_less_natural(demo):
    _, stable, model = demo
    weights = model.project(stable)
    assert np.median(report.weight_naturalness(model, 4 * weights)) == pytest.approx(
        4 * np.median(report.weight_naturalness(model, weights)))


def test_split_in_time_keeps_order_and_skips_gaps():
    positions = np.arange(100 * 2 * 3, dtype=float).reshape(100, 2, 3)
    positions[[10, 11, 80], 1] = np.nan
    train, starts, tests = report.split_in_time(positions, 0.7)
    assert len(train) == 68                                        # frames 0..69 without 10 and 11
    np.testing.assert_array_equal(train[:10], positions[:10])
    np.testing.assert_array_equal(train[10], positions[12])
    np.testing.assert_array_equal(starts, [10])                    # the gap starts a new piece
    assert [len(t) for t in tests] == [10, 19]                      # 70..79 and 81..99
    np.testing.assert_array_equal(tests[0][0], positions[70])
    with pytest.raises(ValueError, match="train_fraction"):
        report.split_in_time(positions, 1.0)


def test_held_out_error_refits_on_the_first_part(demo):
    take, stable, model = demo
    figures, trained, tests, train_runs = report.held_out_figures(model, stable, take.labels, 0.7)
    split = int(round(0.7 * len(stable)))
    assert figures["train_frames"] == split and figures["test_frames"] == len(stable) - split
    direct = OrthoBlendshapeModel.fit(stable[:split], take.labels, take.regions)
    np.testing.assert_allclose(trained.basis, direct.basis, atol=1e-9)
    test = stable[split:][:, model.marker_indices(take.labels)]
    error = direct.reconstruct(direct.project(test, direct.model_labels)) - test
    assert figures["rmse_mm"] == pytest.approx(np.sqrt(np.mean(np.sum(error ** 2, axis=-1))) * 1e3, rel=1e-9)
    assert set(figures["per_region_mm"]) == set(model.region_names)
    assert all(v > 0 for v in figures["per_region_mm"].values())
    # The whole-face PCA has as many components and is unconstrained: it reconstructs no worse overall.
    assert figures["whole_face_pca_components"] == model.n_components
    assert figures["whole_face_pca_rmse_mm"] <= figures["rmse_mm"] + 1e-9
    assert len(tests) == 1 and tests[0].shape == (len(stable) - split, len(model.model_labels), 3)
    assert len(train_runs) == 1 and train_runs[0].shape == (split, len(model.model_labels), 3)


def test_held_out_error_is_zero_when_each_region_moves_in_three_dimensions():
    rng = np.random.default_rng(2)
    regions = {"forehead": ["a", "b"], "jaw": ["c", "d"]}
    labels = ["a", "b", "c", "d"]
    frames = 300
    positions = np.zeros((frames, 4, 3))
    for r in range(len(regions)):
        shapes = rng.normal(size=(3, 2, 3))
        weights = rng.normal(size=(frames, 3))
        positions[:, 2 * r:2 * r + 2] = np.einsum("fk,kmd->fmd", weights, shapes) + rng.normal(size=(2, 3))
    model = OrthoBlendshapeModel.fit(positions, labels, regions, mid_components=6, root_components=6)
    figures, _, _, _ = report.held_out_figures(model, positions, labels)
    assert figures["rmse_mm"] < 1e-9


def test_held_out_needs_enough_frames(demo):
    take, stable, model = demo
    gappy = stable.copy()
    gappy[1:] = np.nan
    with pytest.raises(ValueError, match="too few gap-free frames"):
        report.held_out_figures(model, gappy, take.labels)


def test_propagation_figures_are_the_shared_protocol_in_mm(demo):
    take, stable, model = demo
    _, trained, tests, train_runs = report.held_out_figures(model, stable, take.labels)
    figures = report.propagation_figures(trained, tests, take.rate, lags_seconds=(0.5, 100.0),
                                         train_runs=train_runs)
    direct = propagation_quality(trained, tests, trained.model_labels, 30, forecast_takes=train_runs)
    assert "forecast" in figures["0.5s"]["rmse_mm"]
    lag = figures["0.5s"]
    assert lag["lag_frames"] == 30
    for name, value in direct["rmse"].items():
        assert lag["rmse_mm"][name] == pytest.approx(value * 1e3)
    for name in ("hierarchical", "pinned", "conditional"):
        assert lag["reduction"][name] == pytest.approx(1 - direct["rmse"][name] / direct["rmse"]["none"])
        assert lag["fidelity"][name] == pytest.approx(direct["fidelity"][name])
    assert lag["fidelity"]["conditional"] == pytest.approx(1.0)
    assert lag["drift_mm"]["conditional"] == 0.0
    assert "skipped" in figures["100s"]


def test_curve_fit_figures():
    figures = report.curve_fit_figures({"keys_before": 1000, "keys_after": 50, "max_error_mm": 0.1})
    assert figures["key_reduction"] == pytest.approx(0.95)
    assert figures["keys_ratio"] == pytest.approx(20.0)
    assert figures["max_error_mm"] == 0.1
    assert report.curve_fit_figures(None) is None
    with pytest.raises(ValueError, match="keys_before"):
        report.curve_fit_figures({"keys_after": 3})


def test_quality_figures_are_strict_json(demo):
    take, stable, model = demo
    gappy = stable.copy()
    gappy[100, 3] = np.nan
    figures = report.quality_figures(model, gappy, take.labels, take.rate, take_name="demo",
                                     frames=np.arange(len(gappy)) + 1, curve_fit={"keys_before": 10,
                                                                                  "keys_after": 2})
    text = json.dumps(figures, allow_nan=False)
    back = json.loads(text)
    assert back["take"] == {"name": "demo", "frames": len(gappy), "rate": take.rate, "gap_frames": 1,
                            "first_frame": 1.0}
    assert back["naturalness"]["distance"][100] is None
    assert len(back["naturalness"]["distance"]) == len(gappy)
    assert back["variance"]["regions"] == pytest.approx(
        {r: model.variance_retained[r] for r in model.region_names})
    assert set(back["variance"]["nodes"]) == {"upper_face", "lower_face", "whole_face"}
    assert set(back["propagation"]) == {"0.5s", "2s"}
    assert back["curve_fit"]["key_reduction"] == pytest.approx(0.8)
    with pytest.raises(ValueError, match="rate"):
        report.quality_figures(model, stable, take.labels, 0.0)


def test_written_report_has_markdown_json_and_pictures(demo, tmp_path):
    take, stable, model = demo
    figures = report.quality_figures(model, stable, take.labels, take.rate, take_name="demo")
    paths = report.write_report(figures, tmp_path)
    assert json.loads(paths["json"].read_text()) == figures
    markdown = paths["markdown"].read_text()
    for heading in ("## Variance kept", "## Held-out reconstruction", "## Propagation quality", "## Naturalness",
                    "## Curve fit"):
        assert heading in markdown
    assert f"{figures['held_out']['rmse_mm']:.3f} mm" in markdown
    assert "conditional (default)" in markdown
    for name in report.PLOTS:
        assert f"![{name}]({report.PLOTS[name]})" in markdown
        image = plot.read_png(paths[name])
        assert image.shape[0] > 300 and image.shape[1] > 600
        data_ink = np.all(image == plot.PALETTE[0], axis=-1).mean()
        assert data_ink > 0.002, f"{name}: hardly any data drawn"       # bars or a line, not just axes
    assert report.PREVIEW_IMAGE not in markdown                          # no preview beside it: no link
    (tmp_path / report.PREVIEW_IMAGE).write_bytes(b"")                   # `cli run` renders one there
    markdown = report.write_report(figures, tmp_path)["markdown"].read_text()
    assert f"]({report.PREVIEW_IMAGE})" in markdown.split("## Variance kept")[0]      # linked, first


def test_protocol_stretches_cap_the_pairs_and_spread_over_the_runs():
    runs = [np.arange(30000, dtype=float).reshape(-1, 1, 1) * np.ones((1, 2, 3)),
            np.arange(5000, dtype=float).reshape(-1, 1, 1) * np.ones((1, 2, 3)) + 1e6]
    assert report.protocol_stretches(runs, 30, max_pairs=10**6) == runs
    stretches = report.protocol_stretches(runs, 30, max_pairs=4000)
    pairs = sum(len(s) - 30 for s in stretches)
    assert 2000 <= pairs <= 4000
    firsts = [s[0, 0, 0] for s in stretches]
    assert firsts[0] == 0 and firsts[-1] >= 1e6                      # from the start of the first to the last run
    for stretch in stretches:                                       # contiguous frames of one run
        assert np.all(np.diff(stretch[:, 0, 0]) == 1)
    assert report.protocol_stretches(runs, 40000) == []             # no run outlasts the lag


def test_the_naturalness_shows_the_curves_as_edited_beside_the_take(demo, tmp_path):
    take, stable, model = demo
    weights = model.project(stable, take.labels)
    edited = weights.copy()
    jaw = model.region_components["jaw"]
    edited[200:260, jaw] += 3 * model.standard_deviations[jaw]                  # a 3σ edit over 60 frames
    figures = report.quality_figures(model, stable, take.labels, take.rate, edited_weights=edited)
    nat = figures["naturalness"]
    assert nat["edited"]["frames_changed"] == 60
    original, now = np.array(nat["distance"]), np.array(nat["edited"]["distance"])
    assert (now[200:260] > original[200:260]).all()
    assert now[:200] == pytest.approx(original[:200], abs=1e-3)
    assert nat["edited"]["max"] == pytest.approx(float(np.max(model.naturalness(edited))), abs=1e-3)
    paths = report.write_report(figures, tmp_path)
    markdown = paths["markdown"].read_text()
    assert "| the take as captured |" in markdown and "| the curves now (60 frames changed" in markdown
    image = plot.read_png(paths["naturalness"])
    captured_ink, now_ink = (np.all(image == colour, axis=-1).mean() for colour in plot.PALETTE[:2])
    assert now_ink > 0.001 and captured_ink > 0      # the captured line shows where the edit left it (on top: now)
    with pytest.raises(ValueError, match="edited weights"):
        report.quality_figures(model, stable, take.labels, take.rate, edited_weights=edited[:-1])
    assert figures["model"]["statistics_note"] is None
