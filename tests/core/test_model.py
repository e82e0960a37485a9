"""OrthoBlendshapeModel: fit against a plain numpy SVD, projection round trips, residual edits, storage, errors."""

import numpy as np
import pytest

import core
from core import model as model_module
from core.model import OrthoBlendshapeModel
from core.regions import REGION_NAMES
from core.synth import demo_take


@pytest.fixture(scope="module")
def demo():
    take = demo_take(seconds=8.0, rate=60.0, seed=3)
    reference = [take.labels.index(label) for label in take.reference_labels]
    stable = core.stabilize.remove_rigid_motion(take.positions, reference).positions
    return take, stable


@pytest.fixture(scope="module")
def fitted(demo):
    take, stable = demo
    return OrthoBlendshapeModel.fit(stable, take.labels, take.regions)


def _svd_reference(data):
    """Eigenvalues (descending) and right singular vectors of centred (F, D) data: the textbook PCA."""
    centred = data - data.mean(axis=0)
    _, singular, vt = np.linalg.svd(centred, full_matrices=False)
    return singular ** 2 / (len(data) - 1), vt


def test_names_components_and_orthonormal_basis(fitted):
    assert fitted.names[:4] == ["forehead.1", "forehead.2", "forehead.3", "left_eyebrow.1"]
    assert fitted.names[-1] == "jaw.3"
    assert len(fitted.names) == 30 and fitted.basis.shape == (30, 3 * 86)
    assert fitted.region_names == list(REGION_NAMES)
    assert np.allclose(fitted.basis @ fitted.basis.T, np.eye(30), atol=1e-12)
    assert set(fitted.components) == set(REGION_NAMES) | {"upper_face", "lower_face", "whole_face"}
    assert fitted.components["upper_face"] == 10 and fitted.components["whole_face"] == 20
    for node, basis in fitted.node_bases.items():
        assert np.allclose(basis @ basis.T, np.eye(len(basis)), atol=1e-12), node


def test_region_and_node_pca_match_numpy_svd(demo, fitted):
    take, stable = demo
    index = [take.labels.index(label) for label in fitted.model_labels]
    flat = stable[:, index].reshape(len(stable), -1)
    assert np.allclose(fitted.mean, flat.mean(axis=0), atol=1e-12)
    for node in list(fitted.regions) + list(fitted.node_bases):
        columns = fitted.node_columns[node]
        values, vt = _svd_reference(flat[:, columns])
        k = fitted.components[node]
        assert fitted.variance_retained[node] == pytest.approx(values[:k].sum() / values.sum(), rel=1e-9)
        ours = fitted.basis[fitted.region_components[node]] if node in fitted.regions else fitted.node_bases[node]
        assert np.allclose(ours[:, np.setdiff1d(np.arange(flat.shape[1]), columns)], 0.0)
        # Same vectors up to sign (eigenvalues here are well separated).
        cosines = np.abs(np.sum(ours[:, columns] * vt[:k], axis=1))
        assert np.allclose(cosines, 1.0, atol=1e-6), node
        if node in fitted.regions:
            assert np.allclose(fitted.explained_variance[fitted.region_components[node]], values[:k], rtol=1e-8)


def test_weight_covariance_is_that_of_the_projected_take(demo, fitted):
    _, stable = demo
    weights = fitted.project(stable)
    assert np.allclose(weights.mean(axis=0), 0.0, atol=1e-12)
    assert np.allclose(fitted.weight_covariance, np.cov(weights.T), atol=1e-14)


@pytest.mark.parametrize("n_extra", [3, 200])        # few extra markers: carried along; many: gathered out
def test_unmodelled_markers_do_not_change_the_fit_even_with_gaps(demo, n_extra):
    take, stable = demo
    rng = np.random.default_rng(7)
    extra = rng.normal(0, 0.05, (len(stable), n_extra, 3))
    extra[::5, 0] = np.nan                               # a reference marker with gaps, say
    positions = np.concatenate([stable, extra], axis=1)
    labels = take.labels + [f"extra{i}" for i in range(n_extra)]
    with_extra = OrthoBlendshapeModel.fit(positions, labels, take.regions)
    plain = OrthoBlendshapeModel.fit(stable, take.labels, take.regions)
    assert np.allclose(with_extra.basis, plain.basis, atol=1e-9)
    assert np.allclose(with_extra.mean, plain.mean, atol=1e-12)
    assert np.allclose(with_extra.weight_change_covariance, plain.weight_change_covariance, rtol=1e-8)
    assert np.isfinite(with_extra.weight_covariance).all()


def _psd(matrix):
    values, vectors = np.linalg.eigh((matrix + matrix.T) / 2)
    return (vectors * np.clip(values, 0, None)) @ vectors.T


def _reference_change_statistics(segments, lag):
    """The change statistics written out on whole takes: lag changes and second differences within each."""
    changes = np.concatenate([w[lag:] - w[:-lag] for w in segments])
    curvature = np.concatenate([w[2:] - 2 * w[1:-1] + w[:-2] for w in segments])
    noise = _psd(curvature.T @ curvature / len(curvature) / 6)
    return _psd(changes.T @ changes / len(changes) - 2 * noise), noise


def test_weight_change_covariance_skips_take_boundaries_and_jumps(demo, monkeypatch):
    take, stable = demo
    first, second = stable[:200], stable[300:480] + 0.01          # two takes; the second is offset 1 cm
    joined = np.concatenate([first, second])
    model = OrthoBlendshapeModel.fit(joined, take.labels, take.regions, take_starts=[200], rate=60)
    assert model.change_lag_frames == 6 and model.fit_rate == 60
    weights = model.project(joined)
    motion, noise = _reference_change_statistics([weights[:200], weights[200:]], lag=6)
    assert np.allclose(model.weight_change_covariance, motion, rtol=1e-8, atol=1e-12 * np.abs(motion).max())
    assert np.allclose(model.weight_noise_covariance, noise, rtol=1e-8, atol=1e-12 * np.abs(noise).max())
    # Without take_starts the 1 cm cut is recognised as a jump, not motion: every span across it is left out.
    unmarked = OrthoBlendshapeModel.fit(joined, take.labels, take.regions, rate=60)
    assert np.allclose(unmarked.weight_change_covariance, model.weight_change_covariance, rtol=1e-8,
                       atol=1e-12 * np.abs(motion).max())
    # The same in blocks shorter than the span, with the jump inside one: spans across it found and taken out.
    monkeypatch.setattr(model_module, "CHUNK_FRAMES", 4)
    blocked = OrthoBlendshapeModel.fit(joined, take.labels, take.regions, rate=60)
    assert np.allclose(blocked.weight_change_covariance, model.weight_change_covariance, rtol=1e-8,
                       atol=1e-12 * np.abs(motion).max())
    assert np.allclose(blocked.weight_noise_covariance, noise, rtol=1e-8, atol=1e-12 * np.abs(noise).max())
    with pytest.raises(ValueError, match="take_starts"):
        OrthoBlendshapeModel.fit(joined, take.labels, take.regions, take_starts=[1000])


def test_leaf_variance_picks_the_fewest_components(demo):
    take, stable = demo
    model = OrthoBlendshapeModel.fit(stable, take.labels, take.regions, leaf_variance=0.995)
    for region, members in take.regions.items():
        index = [take.labels.index(label) for label in members]
        values, _ = _svd_reference(stable[:, index].reshape(len(stable), -1))
        expected = int(np.argmax(np.cumsum(values) / values.sum() >= 0.995)) + 1
        assert model.components[region] == expected, region
        assert model.variance_retained[region] >= 0.995
    assert len(model.names) == sum(model.components[r] for r in take.regions)


def test_chunked_accumulation_matches_one_block_and_float32(demo, monkeypatch):
    take, stable = demo
    whole = OrthoBlendshapeModel.fit(stable, take.labels, take.regions)
    monkeypatch.setattr(model_module, "CHUNK_FRAMES", 37)
    chunked = OrthoBlendshapeModel.fit(stable, take.labels, take.regions)
    assert np.allclose(chunked.basis, whole.basis, atol=1e-8)
    assert np.allclose(chunked.weight_covariance, whole.weight_covariance, rtol=1e-7, atol=1e-16)
    # The lag's span is carried across blocks: the change statistics do not depend on the block size.
    scale = np.abs(whole.weight_change_covariance).max()
    assert np.allclose(chunked.weight_change_covariance, whole.weight_change_covariance, atol=1e-9 * scale)
    monkeypatch.setattr(model_module, "CHUNK_FRAMES", 5)                     # blocks shorter than the lag
    tiny = OrthoBlendshapeModel.fit(stable, take.labels, take.regions)
    assert np.allclose(tiny.weight_change_covariance, whole.weight_change_covariance, atol=1e-9 * scale)
    single = OrthoBlendshapeModel.fit(stable.astype(np.float32), take.labels, take.regions)
    assert np.allclose(single.mean, whole.mean, atol=1e-6)
    assert all(abs(single.variance_retained[n] - whole.variance_retained[n]) < 1e-3 for n in whole.components)


def test_project_reconstruct_round_trip_and_label_selection(demo, fitted):
    take, stable = demo
    weights = fitted.project(stable)
    assert weights.shape == (len(stable), 30)
    back = fitted.project(fitted.reconstruct(weights), labels=fitted.model_labels)
    assert np.allclose(back, weights, atol=1e-12)
    # Any order, as a superset: picked by name.
    order = np.random.default_rng(0).permutation(len(take.labels))
    shuffled = fitted.project(stable[:, order], labels=[take.labels[i] for i in order])
    assert np.allclose(shuffled, weights, atol=1e-12)
    assert fitted.project(stable[5]).shape == (30,)
    assert np.allclose(fitted.project(stable[5]), weights[5])
    assert fitted.reconstruct(weights[5]).shape == (86, 3)


def test_apply_edit_keeps_residuals(demo, fitted):
    take, stable = demo
    weights = fitted.project(stable)
    unchanged = fitted.apply_edit(stable, weights, weights, labels=take.labels)
    assert np.array_equal(unchanged, stable)
    edited = weights.copy()
    edited[:, fitted.region_components["jaw"]] += 0.01
    moved = fitted.apply_edit(stable, weights, edited, labels=take.labels)
    jaw = [take.labels.index(label) for label in take.regions["jaw"]]
    others = np.setdiff1d(np.arange(len(take.labels)), jaw)
    assert np.array_equal(moved[:, others], stable[:, others])
    in_model = [fitted.model_labels.index(label) for label in take.regions["jaw"]]
    expected = stable[:, jaw] + fitted.reconstruct(edited)[:, in_model] - fitted.reconstruct(weights)[:, in_model]
    assert np.allclose(moved[:, jaw], expected, atol=1e-12)
    # Residuals are what the model misses, and they survive the edit.
    residual = fitted.residuals(stable)
    assert np.allclose(fitted.residuals(moved, labels=take.labels), residual, atol=1e-12)


def test_nothing_is_mutated(demo, fitted):
    take, stable = demo
    positions = stable.copy()
    weights = fitted.project(positions)
    saved_weights = weights.copy()
    OrthoBlendshapeModel.fit(positions, take.labels, take.regions)
    edited = weights.copy()
    edited[:, 0] += 1e-3
    saved_edit = edited.copy()
    fitted.apply_edit(positions, weights, edited, labels=take.labels)
    fitted.propagate(weights, edited, locked=["jaw"])
    assert np.array_equal(positions, stable)
    assert np.array_equal(weights, saved_weights) and np.array_equal(edited, saved_edit)


def test_save_load_and_dict_round_trip(tmp_path, demo, fitted):
    _, stable = demo
    path = tmp_path / "model.npz"
    fitted.save(path)
    with np.load(path, allow_pickle=False) as stored:
        assert all(stored[key].dtype != object for key in stored.files)
    loaded = OrthoBlendshapeModel.load(path)
    assert loaded.names == fitted.names and loaded.model_labels == fitted.model_labels
    assert loaded.regions == fitted.regions and loaded.components == fitted.components
    assert loaded.hierarchy.order == fitted.hierarchy.order
    assert np.array_equal(loaded.project(stable), fitted.project(stable))
    weights = fitted.project(stable[:50])
    edited = weights.copy()
    edited[:, fitted.region_components["jaw"]] += 0.002
    for method in core.propagate.METHODS:
        assert np.array_equal(loaded.propagate(weights, edited, method=method),
                              fitted.propagate(weights, edited, method=method))
    again = OrthoBlendshapeModel.from_dict(fitted.to_dict())
    assert np.array_equal(again.basis, fitted.basis)


def test_weight_value_scale(fitted):
    weights = np.linspace(-0.01, 0.01, 30)
    values = fitted.weights_to_values(weights)
    assert np.allclose(values * fitted.standard_deviations, weights)
    assert np.allclose(fitted.values_to_weights(values), weights)
    assert np.allclose(fitted.weights_to_values(fitted.standard_deviations), 1.0)   # slider 1.0 is one σ


def test_instance_fit_refits_in_place(demo):
    take, stable = demo
    model = OrthoBlendshapeModel()
    assert model.fit(stable, take.labels, take.regions) is model
    assert len(model.names) == 30


def test_missing_regions_prune_the_hierarchy(demo):
    take, stable = demo
    regions = {r: m for r, m in take.regions.items() if r not in ("forehead", "left_eye", "right_eye",
                                                                   "left_eyebrow", "right_eyebrow")}
    model = OrthoBlendshapeModel.fit(stable, take.labels, regions)
    assert model.hierarchy.order[:2] == ["whole_face", "lower_face"]
    assert "upper_face" not in model.components


def test_real_animface_takes_fit(animface_regions):
    from testdata import ANIMFACE_TAKES, animface_path
    takes = [core.mocap.read(animface_path(name)) for name in ANIMFACE_TAKES]
    positions = np.concatenate([t.positions for t in takes])
    model = OrthoBlendshapeModel.fit(positions, takes[0].labels, animface_regions)
    assert len(model.model_labels) == 36 and len(model.names) == 30
    assert np.allclose(model.basis @ model.basis.T, np.eye(30), atol=1e-12)
    # Three components keep most of each region's motion on real faces.
    assert min(model.variance_retained[r] for r in REGION_NAMES) > 0.85
    weights = model.project(positions)
    assert np.allclose(model.project(model.reconstruct(weights), labels=model.model_labels), weights, atol=1e-10)


# ------------------------------------------------------------------------------------------------ bad input
def _small():
    rng = np.random.default_rng(1)
    labels = [f"m{i}" for i in range(6)]
    positions = rng.normal(size=(40, 6, 3))
    regions = {"jaw": labels[:3], "forehead": labels[3:]}
    return positions, labels, regions


@pytest.mark.parametrize("change, message", [
    (lambda p, names, r: (p[:, :5], names, r), "5 markers but 6 labels"),
    (lambda p, names, r: (p[..., :2], names, r), "(frames, markers, 3)"),
    (lambda p, names, r: (p, names[:5] + ["m0"], r), "duplicate marker labels"),
    (lambda p, names, r: (p, names, {**r, "jaw": []}), "region 'jaw' has no markers"),
    (lambda p, names, r: (p, names, {**r, "jaw": ["m0", "nose"]}), "marker 'nose'"),
    (lambda p, names, r: (p, names, {**r, "forehead": ["m0", "m4"]}), "marker 'm0' is in two regions"),
    (lambda p, names, r: (p[:3], names, r), "needs more frames"),
    (lambda p, names, r: (np.where(np.arange(6)[None, :, None] == 4, np.nan, p), names, r), "marker 'm4'"),
])
def test_fit_rejects_bad_input(change, message):
    positions, labels, regions = change(*_small())
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        OrthoBlendshapeModel.fit(positions, labels, regions)


def test_fit_rejects_a_region_smaller_than_its_components():
    positions, labels, _ = _small()
    with pytest.raises(ValueError, match=r"region 'jaw' has 1 markers \(3 dimensions\), fewer dimensions than its 4"):
        OrthoBlendshapeModel.fit(positions, labels, {"jaw": ["m0"], "forehead": labels[3:]}, leaf_components=4)


def test_project_and_propagate_reject_bad_input():
    positions, labels, regions = _small()
    model = OrthoBlendshapeModel.fit(positions, labels, regions)
    with pytest.raises(ValueError, match=r"1 markers the model needs are missing: \['m5'\]"):
        model.project(positions[:, :5], labels=labels[:5])
    weights = model.project(positions)
    with pytest.raises(ValueError, match="shape"):
        model.reconstruct(weights[:, :4])
    with pytest.raises(ValueError, match="unknown propagation method 'magic'"):
        model.propagate(weights, weights, method="magic")
    with pytest.raises(ValueError, match="unknown locked regions"):
        model.propagate(weights, weights, locked=["chin"])
    edited = weights.copy()
    edited[3, model.region_components["jaw"][0]] += 1
    with pytest.raises(ValueError, match="region 'jaw' is both edited and locked"):
        model.propagate(weights, edited, locked=["jaw"])
    with pytest.raises(ValueError, match="not fitted"):
        OrthoBlendshapeModel().project(positions)
    with pytest.raises(ValueError, match="missing the array"):
        OrthoBlendshapeModel.from_dict({"format_version": np.array(1)})


def test_component_names_read_back_to_their_region(fitted):
    assert model_module.component_name("left_eye", 2) == "left_eye.2"
    assert model_module.component_region("left_eye.2") == "left_eye"
    assert model_module.component_region("upper.lip.10") == "upper.lip"      # a dotted region name
    for region, columns in fitted.region_components.items():
        assert {model_module.component_region(fitted.names[k]) for k in columns} == {region}


@pytest.mark.parametrize(("components", "needed"), [(1, 1), (3, 1), (4, 2), (6, 2), (7, 3)])
def test_a_region_needs_a_marker_per_three_components(components, needed):
    assert model_module.markers_needed(components) == needed


def test_too_few_markers_lists_the_regions_that_cannot_be_fitted_in_order():
    regions = {"jaw": ["J1", "J2"], "left_eye": ["E1"], "brow": ["B1", "B2", "B3"]}
    assert model_module.too_few_markers(regions, 3) == {}
    assert model_module.too_few_markers(regions, 4) == {"left_eye": 1}
    assert list(model_module.too_few_markers(regions, 7)) == ["jaw", "left_eye"]         # brow has its 3
    assert model_module.too_few_markers({"empty": []}, 1) == {"empty": 0}
