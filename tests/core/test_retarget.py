"""core.retarget: ARKit names and mappings, the bounded weight solve, and weights → virtual-marker takes."""

import json

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from bench.bench_retarget import (
    LIVELINK_PATH,
    animface_to_sample_face,
    livelink_markers,
    mesh_errors,
    sample_face_problem,
)
from core import retarget
from core.retarget import ARKIT_NAMES, MappingError, arkit_name, map_shapes, solve_weights, solve_weights_scipy
from core.sample_face import load_sample_face
from testdata import animface_path

# ---------------------------------------------------------------------------------------------------- names

ICT_NAMES = load_sample_face().ict_names


def test_every_arkit_name_matches_itself_in_three_spellings():
    for name in ARKIT_NAMES:
        assert arkit_name(name) == name
        assert arkit_name(name[0].upper() + name[1:]) == name                   # Live Link: JawOpen
        assert arkit_name(name.upper()) == name                                 # case-insensitive


@pytest.mark.parametrize(("spelling", "expected"), [
    ("eyeBlink_L", "eyeBlinkLeft"), ("eyeBlink_R", "eyeBlinkRight"), ("eyeBlink.L", "eyeBlinkLeft"),
    ("EyeBlink_Left", "eyeBlinkLeft"), ("mouthSmile-R", "mouthSmileRight"), ("jawOpen", "jawOpen"),
    ("jaw_open", "jawOpen"), ("JawLeft", "jawLeft"), ("mouthRollLower", "mouthRollLower"),
    ("browInnerUp_L", "browInnerUp"), ("browInnerUp_R", "browInnerUp"), ("cheekPuff_R", "cheekPuff"),
    ("Basis", None), ("smile", None), ("eyeBlink_X", None), ("tongueOut", "tongueOut"),
])
def test_name_rules(spelling, expected):
    assert arkit_name(spelling) == expected


def test_ict_expressions_map_onto_51_arkit_shapes():
    mapping = map_shapes(ICT_NAMES)
    assert len(mapping) == 53 and not mapping.unmapped
    assert set(mapping.arkit) == set(ARKIT_NAMES) - {"tongueOut"}
    assert mapping.arkit.count("browInnerUp") == 2 and mapping.arkit.count("cheekPuff") == 2
    assert len(mapping.eye_indices()) == 14


def test_a_user_mapping_overrides_the_rules_and_can_leave_shapes_out():
    names = ["Basis", "MouthOpenWide", "blink_left_custom", "jawOpen"]
    mapping = map_shapes(names, {"MouthOpenWide": "JawOpen", "blink_left_custom": "eyeBlink_L", "jawOpen": None})
    assert mapping.shapes == ["MouthOpenWide", "blink_left_custom"]
    assert mapping.arkit == ["jawOpen", "eyeBlinkLeft"]
    assert mapping.unmapped == ["Basis", "jawOpen"]


def test_mapping_errors_name_the_problem(tmp_path):
    with pytest.raises(MappingError, match="none of the 2 shape keys is an ARKit shape"):
        map_shapes(["Basis", "Smile"])
    with pytest.raises(MappingError, match="does not have: Missing"):
        map_shapes(["Smile"], {"Missing": "jawOpen"})
    with pytest.raises(MappingError, match="not ARKit names: 'Smile': 'grin'"):
        map_shapes(["Smile"], {"Smile": "grin"})
    bad = tmp_path / "bad.json"
    bad.write_text("{oops")
    with pytest.raises(MappingError, match="not valid JSON"):
        retarget.read_mapping(bad)
    bad.write_text(json.dumps(["jawOpen"]))
    with pytest.raises(MappingError, match="must be a JSON object"):
        retarget.read_mapping(bad)
    with pytest.raises(MappingError, match="cannot read"):
        retarget.read_mapping(tmp_path / "absent.json")
    good = tmp_path / "good.json"
    good.write_text(json.dumps({"Smile": "mouthSmileLeft"}))
    assert retarget.read_mapping(good) == {"Smile": "mouthSmileLeft"}


def test_arkit_and_character_weights_convert_both_ways():
    mapping = map_shapes(ICT_NAMES)
    rng = np.random.default_rng(1)
    arkit = rng.uniform(0, 1, (5, len(ARKIT_NAMES)))
    character = mapping.character_weights(arkit)
    back = mapping.arkit_weights(character)
    present = [i for i, name in enumerate(ARKIT_NAMES) if name != "tongueOut"]
    np.testing.assert_allclose(back[:, present], arkit[:, present])
    assert (back[:, ARKIT_NAMES.index("tongueOut")] == 0).all()


# ---------------------------------------------------------------------------------------------------- solve

def _random_problem(rng, n_frames=40, n_markers=12, n_shapes=8):
    rest = rng.normal(0, 0.05, (n_markers, 3))
    deltas = rng.normal(0, 0.004, (n_shapes, n_markers, 3))
    truth = np.clip(rng.normal(0.3, 0.5, (n_frames, n_shapes)), 0, 1)
    positions = rest + np.einsum("fk,kmj->fmj", truth, deltas) + rng.normal(0, 2e-4, (n_frames, n_markers, 3))
    return rest, rest + deltas, positions


@given(seed=st.integers(0, 2 ** 31 - 1), ridge=st.sampled_from([0.0, 0.01, 0.1]),
       temporal=st.sampled_from([0.0, 0.03, 0.3]))
def test_solve_matches_scipy_bvls_on_the_same_objective(seed, ridge, temporal):
    rng = np.random.default_rng(seed)
    rest, targets, positions = _random_problem(rng)
    ours = solve_weights(positions, targets, rest, ridge=ridge, temporal=temporal)
    theirs = solve_weights_scipy(positions, targets, rest, ridge=ridge, temporal=temporal, method="bvls")
    np.testing.assert_allclose(ours.weights, theirs, atol=1e-7)
    assert ours.fallbacks == 0


def test_per_shape_bounds_and_exclusion():
    rng = np.random.default_rng(3)
    rest, targets, positions = _random_problem(rng, n_shapes=6)
    lower = np.array([0, 0, -0.5, 0, 0, 0.0])
    upper = np.array([1, 0.2, 1, 1, 1, 1.0])
    ours = solve_weights(positions, targets, rest, lower=lower, upper=upper, exclude=[3])
    theirs = solve_weights_scipy(positions, targets, rest, lower=lower, upper=upper, exclude=[3], method="bvls")
    np.testing.assert_allclose(ours.weights, theirs, atol=1e-7)
    assert (ours.weights[:, 3] == 0).all()
    assert (ours.weights >= lower - 1e-12).all() and (ours.weights <= upper + 1e-12).all()
    assert (ours.weights[:, 1] > 0.2 - 1e-9).any()          # the tight bound is reached, so it matters


def test_missing_markers_solve_on_the_present_ones_and_empty_frames_stay_unsolved():
    rng = np.random.default_rng(4)
    rest, targets, positions = _random_problem(rng, n_frames=10)
    full = solve_weights(positions, targets, rest, ridge=0.0, temporal=0.0)
    holed = positions.copy()
    holed[3, 2] = np.nan
    holed[6] = np.nan
    solve = solve_weights(holed, targets, rest, ridge=0.0, temporal=0.0)
    assert np.isnan(solve.weights[6]).all() and np.isnan(solve.residual[6]).all()
    assert np.isnan(solve.residual[3, 2]) and np.isfinite(solve.residual[3, :2]).all()
    keep = [m for m in range(positions.shape[1]) if m != 2]
    alone = solve_weights(positions[3:4, keep], targets[:, keep], rest[keep], ridge=0.0, temporal=0.0)
    np.testing.assert_allclose(solve.weights[3], alone.weights[0], atol=1e-9)
    others = [f for f in range(10) if f not in (3, 6)]
    np.testing.assert_allclose(solve.weights[others], full.weights[others], atol=1e-9)


def test_solve_refuses_bad_shapes_and_options():
    rest = np.zeros((4, 3))
    with pytest.raises(ValueError, match="positions must be"):
        solve_weights(np.zeros((2, 4)), np.zeros((1, 4, 3)), rest)
    with pytest.raises(ValueError, match="targets must be"):
        solve_weights(np.zeros((2, 4, 3)), np.zeros((1, 5, 3)), rest)
    with pytest.raises(ValueError, match="lower bound must be <="):
        solve_weights(np.zeros((2, 4, 3)), np.ones((1, 4, 3)), rest, lower=1, upper=0)
    with pytest.raises(ValueError, match="ridge and temporal"):
        solve_weights(np.zeros((2, 4, 3)), np.ones((1, 4, 3)), rest, ridge=-1)


# ------------------------------------------------------------------------- round trip on the shared recording

@pytest.fixture(scope="module")
def recording_round_trip():
    if not LIVELINK_PATH.exists():
        pytest.skip(f"shared data not found: {LIVELINK_PATH}")
    face, mapping, rest, deltas = sample_face_problem()
    truth, markers = livelink_markers()
    return face, mapping, rest, deltas, truth, markers


def test_livelink_round_trip_through_the_sample_face(recording_round_trip):
    """CSV → ICT → 41 virtual markers (0.5 mm noise) → solve → weights, eyes off (the default).

    Measured (seed 0, the sample face's AnimFace landmarks): mesh error 0.26 mm RMS / 0.79 mm p99 against 6.2 mm
    for no solve; mean weight errors: jaw 0.017, mouth 0.059, brow 0.019, cheek 0.059, nose 0.027."""
    face, mapping, rest, deltas, truth, markers = recording_round_trip
    eyes = mapping.eye_indices()
    solve = solve_weights(markers, rest + deltas, rest, exclude=eyes)
    reference = truth.copy()
    reference[:, eyes] = 0.0
    rms, p99 = mesh_errors(face, reference, solve.weights)
    nothing, _ = mesh_errors(face, truth, np.zeros_like(truth))
    assert rms < 0.35 and p99 < 1.25 and nothing > 5.0
    error = np.abs(solve.weights - truth)
    for group, bound in (("jaw", 0.04), ("mouth", 0.075), ("brow", 0.04), ("cheek", 0.075), ("nose", 0.05)):
        columns = [i for i, name in enumerate(mapping.arkit) if name.startswith(group)]
        assert error[:, columns].mean() < bound, group
    assert (solve.weights[:, eyes] == 0).all()
    labels, _, regions = retarget.sample_face_layout()
    away_from_eyes = [labels.index(m) for m in labels if m not in regions["left_eye"] + regions["right_eye"]]
    assert np.nanmax(solve.residual[:, away_from_eyes]) < 3e-3   # 0.5 mm noise: no marker off (eye shapes are off)


@pytest.mark.parametrize("include_eyes", [False, True])
def test_plain_nnls_and_clipping_are_worse(recording_round_trip, include_eyes):
    """The reasons for the bounded, regularised solve. Measured (weight error, mesh RMS): eyes off: ours 0.048 /
    0.26 mm, plain NNLS (no upper bound, no ridge, no pull) 0.058 / 0.31 mm, unbounded then clipped 0.100 /
    1.46 mm; eyes on: 0.061 / 0.28, 0.065 / 0.28, 0.103 / 1.00."""
    face, mapping, rest, deltas, truth, markers = recording_round_trip
    eyes = [] if include_eyes else mapping.eye_indices()
    reference = truth.copy()
    reference[:, eyes] = 0.0
    ours = solve_weights(markers, rest + deltas, rest, exclude=eyes).weights
    nnls = solve_weights(markers, rest + deltas, rest, exclude=eyes, upper=1e6, ridge=0, temporal=0).weights
    clipped = np.clip(solve_weights(markers, rest + deltas, rest, exclude=eyes, lower=-1e6, upper=1e6, ridge=0,
                                    temporal=0).weights, 0, 1)
    solved = [i for i in range(len(mapping)) if i not in eyes]

    def weight_error(weights):
        return np.abs(weights - truth)[:, solved].mean()

    assert weight_error(ours) < (0.98 if include_eyes else 0.9) * weight_error(nnls)
    assert weight_error(ours) < 0.7 * weight_error(clipped)
    assert mesh_errors(face, reference, clipped)[0] > 2.5 * mesh_errors(face, reference, ours)[0]


# ---------------------------------------------------------------------------------- real markers: AnimFace

@pytest.mark.parametrize(("name", "residual_mm"), [("JawMoCap.c3d", 2.3), ("CheeksMoCap.c3d", 3.4),
                                                   ("EyebrowsMoCap.c3d", 2.7)])
def test_animface_takes_drive_the_sample_face(name, residual_mm):
    """Measured: residual 2.04 / 3.06 / 2.35 mm RMS (4.9 / 5.8 / 3.5 mm with no solve); jawOpen follows the chin
    drop with correlation 0.976 (Jaw) and 0.968 (Cheeks)."""
    animface_path(name)
    labels, aligned, mapping, solve = animface_to_sample_face(name)
    rms = np.sqrt(np.nanmean(solve.residual ** 2)) * 1e3
    still = np.sqrt(np.nanmean(((aligned - aligned[0]) ** 2).sum(axis=2))) * 1e3
    assert rms < residual_mm and rms < 0.7 * still
    chin = labels.index("Chin")
    drop = aligned[0, chin, 2] - aligned[:, chin, 2]
    jaw = solve.weights[:, mapping.shapes.index("jawOpen")]
    if name != "EyebrowsMoCap.c3d":
        assert np.corrcoef(jaw, drop)[0, 1] > 0.93
    assert (solve.weights[:, mapping.eye_indices()] == 0).all()
    regions = retarget.region_residuals(solve.residual, labels, dict(retarget.sample_face_layout()[2]))
    assert set(regions) >= {"jaw", "upper_lip", "forehead", "all"}


# ------------------------------------------------------------------------------------------ weights → take

def test_virtual_markers_are_the_blendshape_sum_at_the_layout():
    face = load_sample_face()
    labels, vertices, regions = retarget.sample_face_layout()
    assert len(labels) == 41 and len(set(vertices)) == 41 and sum(map(len, regions.values())) == 36
    weights = np.zeros((2, len(face.expression_names)))
    weights[1, face.expression_names.index("jawOpen")] = 0.7
    markers = retarget.virtual_markers(weights, face.vertices, face.deltas, vertices)
    np.testing.assert_allclose(markers[0], face.vertices[vertices])
    np.testing.assert_allclose(markers[1], face.shaped({"jawOpen": 0.7})[vertices])
    assert markers[1, labels.index("Chin"), 2] < markers[0, labels.index("Chin"), 2] - 0.005   # the chin drops


def test_weights_to_take_makes_dropped_frames_gaps_and_keeps_the_head_apart():
    face = load_sample_face()
    labels, vertices, _ = retarget.sample_face_layout()
    rng = np.random.default_rng(5)
    weights = rng.uniform(0, 0.5, (4, len(face.expression_names)))
    head = rng.normal(0, 0.1, (4, 3))
    take = retarget.weights_to_take(weights, face.vertices, face.deltas, vertices, labels, 60.0,
                                    samples=np.array([0, 1, 4, 5]), head=head)
    assert take.n_frames == 6 and take.metadata["dropped_frames"] == 2
    assert np.isnan(take.positions[2:4]).all() and np.isfinite(take.positions[[0, 1, 4, 5]]).all()
    np.testing.assert_allclose(take.positions[4], retarget.virtual_markers(weights[2:3], face.vertices,
                                                                           face.deltas, vertices)[0])
    np.testing.assert_allclose(take.metadata["head_rotation"][[0, 1, 4, 5]], head)
    assert np.isnan(take.metadata["head_rotation"][2:4]).all()
    with pytest.raises(ValueError, match="samples must increase from 0"):
        retarget.weights_to_take(weights, face.vertices, face.deltas, vertices, labels, 60.0,
                                 samples=np.array([0, 2, 1, 3]))


def test_bound_points_interpolate_the_shapes_at_the_nearest_surface_points():
    face = load_sample_face()
    _, vertices, _ = retarget.sample_face_layout()
    markers = face.vertices[vertices] + np.array([0, -0.002, 0])       # 2 mm in front of the face
    bound = retarget.bound_points(face.vertices, face.triangles, face.deltas, markers)
    assert np.all(bound.distance < 0.0025)
    # 2 mm off the surface, a marker binds to a point near its vertex: the shapes agree there within 2 mm
    # (measured 1.6 mm at most, on the lips, where neighbouring vertices move differently).
    np.testing.assert_allclose(bound.deltas, face.deltas[:, vertices], atol=2e-3)
    np.testing.assert_allclose(bound.targets(markers) - markers, bound.deltas)


def test_marker_residuals_are_the_solves_own():
    rng = np.random.default_rng(6)
    rest, targets, positions = _random_problem(rng)
    positions[2, 1] = np.nan
    solve = solve_weights(positions, targets, rest)
    residual = retarget.marker_residuals(positions, targets, rest, solve.weights)
    np.testing.assert_allclose(residual, solve.residual, atol=1e-12)


def test_a_shape_whose_bounds_meet_is_held_there():
    rng = np.random.default_rng(7)
    rest, targets, positions = _random_problem(rng, n_shapes=5)
    lower, upper = np.zeros(5), np.ones(5)
    lower[2] = upper[2] = 0.4
    ours = solve_weights(positions, targets, rest, lower=lower, upper=upper)
    assert (ours.weights[:, 2] == 0.4).all() and ours.fallbacks == 0
    # The same as solving the other four with shape 2's motion at 0.4 taken off the markers.
    others = [0, 1, 3, 4]
    moved = positions - 0.4 * (targets[2] - rest)
    alone = solve_weights(moved, targets[others], rest)
    np.testing.assert_allclose(ours.weights[:, others], alone.weights, atol=1e-9)
    np.testing.assert_allclose(ours.residual, alone.residual, atol=1e-12)
