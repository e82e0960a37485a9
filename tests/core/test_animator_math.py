"""Sliders with meaning (names, natural signs, flips), a neutral pose as the rest, and mirrored edits: the math
the animator tools use, on the demo face (Y up, facing +Z: its left is +X)."""

import numpy as np
import pytest

import core
from core import axes, mirror, neutral, sliders
from core.model import OrthoBlendshapeModel
from core.synth import demo_take
from testdata import ANIMFACE_REFERENCE, ANIMFACE_REGIONS, ANIMFACE_TAKES, animface_path

UP, FORWARD = (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)


def _fit(seed=3):
    take = demo_take(seconds=10.0, rate=60.0, seed=seed)
    reference = [take.labels.index(label) for label in take.reference_labels]
    stable = core.stabilize.remove_rigid_motion(take.positions, reference).positions
    return OrthoBlendshapeModel.fit(stable, take.labels, take.regions), stable, take


@pytest.fixture(scope="module")
def fitted():
    return _fit()


def _region_motion(model, k):
    """(M, 3) motion of component k's region markers for +1 σ."""
    columns = model.region_columns[model.names[k].rsplit(".", 1)[0]]
    return (model.standard_deviations[k] * model.basis[k, columns]).reshape(-1, 3)


def test_oriented_sliders_open_the_jaw_raise_the_brows_and_lower_the_lip(fitted):
    model, _, _ = fitted
    model = OrthoBlendshapeModel.from_dict(model.to_dict())
    sliders.orient(model, UP, FORWARD)
    meaning = sliders.measure(model, UP, FORWARD)
    assert (meaning.signs == 1).all()                       # after orienting, nothing runs backwards
    first = {region: model.region_components[region][0] for region in model.region_names}
    assert meaning.labels[first["jaw"]] == "Open"
    assert _region_motion(model, first["jaw"])[:, 1].mean() < 0          # positive jaw: the chin goes down
    for brow in ("left_eyebrow", "right_eyebrow", "forehead"):
        assert meaning.labels[first[brow]] == "Raise"
        assert _region_motion(model, first[brow])[:, 1].mean() > 0       # positive brow: up
    assert meaning.labels[first["lower_lip"]] == "Lower"
    assert _region_motion(model, first["lower_lip"])[:, 1].mean() < 0
    # Mirrored regions get the same names.
    for left, right in (("left_eyebrow", "right_eyebrow"), ("left_eye", "right_eye"),
                        ("left_cheek", "right_cheek")):
        assert meaning.labels[first[left]] == meaning.labels[first[right]]


def test_orientation_does_not_depend_on_the_stored_sign(fitted):
    model, _, _ = fitted
    a = OrthoBlendshapeModel.from_dict(model.to_dict())
    b = OrthoBlendshapeModel.from_dict(model.to_dict())
    sliders.flip_components(b, np.arange(0, len(b.names), 2))   # arbitrary PCA signs
    sliders.orient(a, UP, FORWARD)
    sliders.orient(b, UP, FORWARD)
    measured = sliders.measure(a, UP, FORWARD).actions
    same = np.array([bool(action) for action in measured])
    np.testing.assert_allclose(a.basis[same], b.basis[same], atol=1e-12)


def test_a_flip_changes_no_pose_propagation_or_naturalness(fitted):
    model, stable, _ = fitted
    flipped = OrthoBlendshapeModel.from_dict(model.to_dict())
    columns = np.array([0, 4, 29])
    sliders.flip_components(flipped, columns)
    sign = np.ones(len(model.names))
    sign[columns] = -1
    weights = model.project(stable[:50])
    np.testing.assert_allclose(flipped.project(stable[:50]), weights * sign, atol=1e-12)
    np.testing.assert_allclose(flipped.reconstruct(weights * sign), model.reconstruct(weights), atol=1e-12)
    np.testing.assert_allclose(flipped.naturalness(weights * sign), model.naturalness(weights), rtol=1e-9)
    edited = weights.copy()
    edited[:, model.region_components["jaw"]] += model.standard_deviations[model.region_components["jaw"]]
    np.testing.assert_allclose(flipped.propagate(weights * sign, edited * sign) * sign,
                               model.propagate(weights, edited), atol=1e-12)


def test_variance_shares_add_up_to_what_each_region_keeps(fitted):
    model, _, _ = fitted
    shares = sliders.variance_shares(model)
    for region in model.region_names:
        columns = model.region_components[region]
        assert shares[columns].sum() == pytest.approx(model.variance_retained[region], rel=1e-9)
        assert (np.diff(shares[columns]) <= 1e-12).all()           # PCA order: largest first


def test_neutral_frame_is_slider_zero_and_every_pose_is_kept(fitted):
    model, stable, _ = fitted
    recentred = OrthoBlendshapeModel.from_dict(model.to_dict())
    modelled = recentred.marker_indices(recentred.fit_labels)
    frames = stable[:, modelled]
    weights = model.project(stable)
    residual = frames - model.reconstruct(weights)
    shift = neutral.recentred(recentred, frames[40])
    new_weights = weights - shift.weights
    new_residual = residual - shift.residual
    np.testing.assert_allclose(new_weights[40], 0.0, atol=1e-12)        # the neutral frame: every slider 0
    np.testing.assert_allclose(new_residual[40], 0.0, atol=1e-12)
    np.testing.assert_allclose(recentred.mean.reshape(-1, 3), frames[40], atol=0)   # rest = that pose
    np.testing.assert_allclose(recentred.project(stable), new_weights, atol=1e-10)
    poses = recentred.reconstruct(new_weights) + new_residual
    np.testing.assert_allclose(poses, frames, atol=1e-12)              # every frame's pose unchanged
    np.testing.assert_allclose(recentred.naturalness(new_weights), model.naturalness(weights), rtol=1e-9)
    stored = OrthoBlendshapeModel.from_dict(recentred.to_dict())      # the neutral survives storage
    np.testing.assert_allclose(stored.naturalness(new_weights), model.naturalness(weights), rtol=1e-9)


def test_a_neutral_pose_with_a_gap_is_refused(fitted):
    model, stable, _ = fitted
    copy = OrthoBlendshapeModel.from_dict(model.to_dict())
    pose = copy.mean.copy()
    pose[4] = np.nan
    with pytest.raises(ValueError, match="gap"):
        neutral.recentred(copy, pose)
    np.testing.assert_array_equal(copy.mean, model.mean)


def test_a_mirrored_left_brow_raise_moves_the_right_brow_by_the_mirrored_displacement(fitted):
    model, _, _ = fitted
    left, right = model.region_components["left_eyebrow"], model.region_components["right_eyebrow"]
    delta = np.zeros((4, len(model.names)))
    delta[:, left[0]] = np.array([0.5, 1.0, 2.0, -1.0]) * model.standard_deviations[left[0]]
    edit = mirror.mirror_edit(model, delta, "left_eyebrow", UP, FORWARD)
    assert edit.target == "right_eyebrow" and list(edit.columns) == list(right)
    shown = (edit.delta @ model.basis[np.ix_(right, model.region_columns["right_eyebrow"])]).reshape(4, -1, 3)
    source = (delta[:, left] @ model.basis[np.ix_(left, model.region_columns["left_eyebrow"])]).reshape(4, -1, 3)
    # The demo face is symmetric: the right brow's markers move as the left's, x mirrored.
    np.testing.assert_allclose(np.sort(shown[..., 1], axis=1), np.sort(source[..., 1], axis=1),
                               atol=0.05 * np.abs(source).max())
    # Measured on the demo face: the right brow's 3 blendshapes show the mirrored motion to within 2% of it
    # (0.04 mm of 4.5 mm).
    assert edit.lost <= 0.02 * np.abs(source).max()
    assert np.sign(shown[..., 1].mean(axis=1)).tolist() == [1, 1, 1, -1]    # raise mirrored as raise


def test_a_middle_region_has_no_mirror(fitted):
    model, _, _ = fitted
    with pytest.raises(ValueError, match="middle"):
        mirror.mirror_edit(model, np.zeros((1, 3)), "jaw")
    assert mirror.mirror_region("left_eye") == "right_eye" and mirror.mirror_region("right_cheek") == "left_cheek"


def test_on_real_capture_the_jaw_slider_opens_the_jaw():
    """AnimFace JawMoCap (the actor opens and closes the jaw): its main jaw blendshape is named Open, and positive
    moves the chin down and back (Blender axes: Z up, the face toward -Y), as the jaw does about its hinge."""
    from core import axes
    from testdata import ANIMFACE_REFERENCE, ANIMFACE_REGIONS, animface_path
    take = core.mocap.read(str(animface_path("JawMoCap.c3d")))
    positions = axes.to_blender(take.positions, "Y", 1.0)
    reference = [take.labels.index(label) for label in ANIMFACE_REFERENCE]
    stable = core.stabilize.remove_rigid_motion(positions, reference).positions
    model = OrthoBlendshapeModel.fit(stable, take.labels, ANIMFACE_REGIONS)
    sliders.orient(model, axes.BLENDER_UP, axes.BLENDER_FORWARD)
    jaw = model.region_components["jaw"][0]
    assert sliders.measure(model, axes.BLENDER_UP, axes.BLENDER_FORWARD).labels[jaw] == "Open"
    motion = _region_motion(model, jaw).mean(axis=0)
    assert motion[2] < 0 and motion[1] > 0                         # down, and back (away from the viewer)


def _half_correlation_lag(curve: np.ndarray) -> int:
    """Frames until a curve's autocorrelation first drops below one half."""
    x = curve - curve.mean()
    correlation = np.correlate(x, x, "full")[x.size - 1:]
    return int(np.argmax(correlation / correlation[0] < 0.5))


def test_the_default_edit_falloff_is_shorter_than_any_regions_own_motion():
    """Edit Falloff's default (12 frames either side) against the AnimFace takes (60 Hz): each region's main
    blendshape stays half-correlated with itself for 17 to 90 frames, so a drag blends over less than any
    region's own movement."""
    default = 12                     # props.DEFAULT_EDIT_FALLOFF (props needs bpy)
    lags = []
    for name in ANIMFACE_TAKES:
        take = core.mocap.read(str(animface_path(name)))
        positions = axes.to_blender(take.positions, "Y", 1.0)
        reference = [take.labels.index(label) for label in ANIMFACE_REFERENCE]
        stable = core.stabilize.remove_rigid_motion(positions, reference).positions
        model = OrthoBlendshapeModel.fit(stable, take.labels, ANIMFACE_REGIONS)
        weights = model.project(stable)
        lags += [_half_correlation_lag(weights[:, model.region_components[r][0]]) for r in model.region_names]
    assert min(lags) >= 17 and max(lags) <= 90, (min(lags), max(lags))
    assert default < min(lags)
