"""core.bind: the marker → mesh map (default head and ICT face)."""

import numpy as np
import pytest

from bench.bench_preview import (
    ICT_EXPRESSIONS,
    ICT_PATH,
    ict_errors,
    ict_expression,
    ict_face_vertices,
    ict_virtual_markers,
    load_ict,
)
from core import bind, synth
from core.regions import auto_assign


def _rotation(axis, degrees):
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(np.radians(degrees) * np.asarray(axis, dtype=float) / np.linalg.norm(axis)
                                ).as_matrix()


@pytest.fixture(scope="module")
def head():
    return synth.default_head()


def _region_markers():
    """The demo markers a model moves (the region markers; the rigid reference markers are not modelled)."""
    labels, rest = synth.demo_rest_pose()
    keep = [i for i, label in enumerate(labels) if label not in synth.REFERENCE_LABELS]
    return [labels[i] for i in keep], rest[keep]


@pytest.fixture(scope="module")
def head_binding(head):
    labels, rest = _region_markers()
    return labels, rest, bind.bind(head.vertices, head.triangles, rest)


@pytest.fixture(scope="module")
def ict():
    data = load_ict()
    if data is None:
        pytest.skip(f"shared data not found: {ICT_PATH}")
    return data


@pytest.fixture(scope="module")
def ict_bound(ict):
    neutral, triangles, _ = ict
    labels, indices = ict_virtual_markers(neutral)
    return labels, indices, bind.bind(neutral, triangles, neutral[indices])


def _lip_regions(labels):
    return {"upper_lip": [m for m in labels if m.startswith("UpperLip")],
            "lower_lip": [m for m in labels if m.startswith("LowerLip")]}


def test_binding_can_project_markers_onto_the_skin_only(head):
    labels, rest = _region_markers()
    eye = np.array(synth.EYE_CENTRES[0] + (0.0,))
    eyeball = head.vertices[head.parts == 1]
    # A marker just in front of the eyeball, inside the eye opening: its nearest surface point is the eyeball.
    marker = eyeball[np.argmax(eyeball[:, 2])] + np.array([0.0, 0.0, 0.001])
    assert np.linalg.norm(marker[:2] - eye[:2]) < 0.005
    markers = np.vstack([rest, marker])
    skin = np.flatnonzero(head.parts[head.triangles[:, 0]] == 0)
    with pytest.raises(ValueError, match="disconnected parts"):
        bind.bind(head.vertices, head.triangles, markers)
    binding = bind.bind(head.vertices, head.triangles, markers, surface=skin)
    assert (head.parts[head.triangles[binding.anchor_triangles, 0]] == 0).all()
    assert binding.anchor_error() < 1e-2


# ------------------------------------------------------------------------------------------ the default head

def test_default_head_markers_sit_on_its_skin_and_the_lips_are_separate(head, head_binding):
    labels, rest, binding = head_binding
    assert binding.projection_distance.max() < 1e-9                      # demo markers lie on the skin
    assert len(head.upper_lip_edge) == len(head.lower_lip_edge) >= 15
    # The slit's two sides are different vertices at (nearly) the same place: a cut, not a crease.
    gap = np.linalg.norm(head.vertices[head.upper_lip_edge] - head.vertices[head.lower_lip_edge], axis=1)
    assert gap.max() < 1e-3 and not set(head.upper_lip_edge) & set(head.lower_lip_edge)
    edges = {tuple(sorted(e)) for t in head.triangles for e in ((t[0], t[1]), (t[1], t[2]), (t[2], t[0]))}
    crossing = [(u, w) for u in head.upper_lip_edge for w in head.lower_lip_edge if (min(u, w), max(u, w)) in edges]
    assert not crossing


def test_binding_is_one_linear_map_reproducing_the_markers(head, head_binding):
    labels, rest, binding = head_binding
    assert binding.weights.shape == (len(head.vertices), len(labels))
    assert binding.anchor_error() < 1e-3                                 # anchors follow their markers
    rng = np.random.default_rng(3)
    d1, d2 = rng.normal(size=(2, len(labels), 3))
    assert np.allclose(binding.deform(2 * d1 - d2), 2 * binding.deform(d1) - binding.deform(d2))
    basis = rng.normal(size=(4, 3 * len(labels)))
    rotation = _rotation((0, 0, 1), 30)
    deltas = bind.shape_key_deltas(binding, basis, scales=[1, 2, 3, 4], rotation=rotation)
    for k in range(4):
        assert np.allclose(deltas[k], binding.deform((k + 1) * basis[k].reshape(-1, 3) @ rotation.T))


def test_still_parts_never_move(head, head_binding):
    labels, rest, binding = head_binding
    assert np.abs(binding.weights[head.parts != 0]).max() == 0.0          # eyeballs, mouth cavity
    back = head.vertices[:, 2] < -0.02                                   # behind the ears
    assert np.abs(binding.weights[back]).max() == 0.0
    ears = np.abs(head.vertices[:, 0]) > 0.075                            # only the ear flaps reach this far out
    assert np.abs(binding.weights[ears]).max() == 0.0


def test_jaw_opens_the_lips_and_brows_do_not_drag_the_eyes(head, head_binding):
    labels, rest, binding = head_binding
    expressions = {name: value[:len(labels)] for name, value in synth.demo_expressions().items()}
    opened = binding.deform(expressions["jaw_open"])
    lip_gap = opened[head.upper_lip_edge, 1] - opened[head.lower_lip_edge, 1]
    assert lip_gap.mean() > 0.010                                        # the mouth opens by over 1 cm
    assert np.linalg.norm(opened[head.upper_lip_edge], axis=1).max() < 0.004   # the upper lip stays put
    raised = binding.deform(expressions["brow_raise_left"] + expressions["brow_raise_right"])
    brow = np.array([labels.index(m) for m in labels if "Brow" in m])
    assert np.linalg.norm(raised[np.isin(binding.nearest_anchor(), brow)], axis=1).max() > 0.006
    # The opening's lower rim stays within 1 mm (the upper lid follows its own marker, which the brow lifts 2 mm).
    lower_rim = _eye_rim(head, lower=True)
    assert np.linalg.norm(raised[lower_rim], axis=1).max() < 0.001


def _eye_rim(head, lower):
    skin = head.parts == 0
    rims = []
    for cx, cy in synth.EYE_CENTRES:
        rho = np.hypot((head.vertices[:, 0] - cx) / synth.EYE_OPENING[0],
                       (head.vertices[:, 1] - cy) / synth.EYE_OPENING[1])
        side = head.vertices[:, 1] < cy - 0.5 * synth.EYE_OPENING[1] if lower else head.vertices[:, 1] > cy
        rims.append(np.flatnonzero(skin & (np.abs(rho - 1) < 1e-6) & side))
    return np.concatenate(rims)


def test_lip_leakage_geodesic_versus_euclidean(head, head_binding):
    labels, rest, binding = head_binding
    regions = _lip_regions(labels)
    leak = bind.region_leakage(binding, labels, regions)
    euclidean = bind.bind(head.vertices, head.triangles, rest, method="rbf", metric="euclidean")
    geodesic = bind.bind(head.vertices, head.triangles, rest, method="rbf")
    leak_euclidean = bind.region_leakage(euclidean, labels, regions)
    leak_geodesic = bind.region_leakage(geodesic, labels, regions)
    print(f"default head lip leakage upper → lower: biharmonic {leak:.3f}, geodesic RBF {leak_geodesic:.3f}, "
          f"Euclidean RBF {leak_euclidean:.3f}")
    assert leak < 0.1 and leak_geodesic < 0.15 and leak_euclidean > 3 * leak


def test_bind_refuses_bad_input(head):
    labels, rest = _region_markers()
    with pytest.raises(ValueError, match="no faces"):
        bind.bind(head.vertices, np.zeros((0, 3), dtype=int), rest)
    with pytest.raises(ValueError, match="NaN"):
        bad = rest.copy()
        bad[3] = np.nan
        bind.bind(head.vertices, head.triangles, bad)
    with pytest.raises(ValueError, match="same surface point"):
        bind.bind(head.vertices, head.triangles, np.vstack([rest, rest[:1]]))
    eyeball = head.vertices[head.parts == 1][:1]
    with pytest.raises(ValueError, match="disconnected"):
        bind.bind(head.vertices, head.triangles, np.vstack([rest, eyeball]))
    with pytest.raises(ValueError, match="at least 4"):
        bind.bind(head.vertices, head.triangles, rest[:3])
    with pytest.raises(ValueError, match="outside"):
        bind.bind(head.vertices, head.triangles + len(head.vertices), rest)


# ------------------------------------------------------------------------------------------ the ICT face

# Bounds: RMS error (mm) over the face the 41 virtual markers span, as measured (biharmonic: jaw open 1.32,
# smile 0.84, inner brow 0.37, outer brow 0.54, pucker 1.53), with ~25% headroom.
ICT_RMS_BOUNDS_MM = {"jaw open": 1.7, "smile": 1.05, "brow raise (inner)": 0.5, "brow raise (outer)": 0.7,
                     "lip pucker": 1.9}


def test_ict_expressions_through_virtual_markers(ict, ict_bound):
    neutral, triangles, deltas = ict
    labels, indices, binding = ict_bound
    assert 40 <= len(labels) <= 90 and len(set(indices)) == len(labels)
    face = ict_face_vertices(binding)
    assert face.sum() > 3000
    errors = ict_errors(binding, neutral, deltas, indices, face)
    for name, (rms, worst) in errors.items():
        size = np.linalg.norm(ict_expression(deltas, name)[face], axis=1).max() * 10
        print(f"ICT {name}: RMS {rms:.2f} mm, max {worst:.1f} mm (the expression moves up to {size:.1f} mm)")
        assert rms < ICT_RMS_BOUNDS_MM[name], name
    assert set(errors) == set(ICT_EXPRESSIONS)


def test_ict_biharmonic_beats_the_euclidean_rbf_where_the_lips_part(ict, ict_bound):
    neutral, triangles, deltas = ict
    labels, indices, binding = ict_bound
    baseline = bind.bind(neutral, triangles, neutral[indices], method="rbf", metric="euclidean")
    face = ict_face_vertices(binding)
    ours, theirs = (ict_errors(b, neutral, deltas, indices, face)["jaw open"][0] for b in (binding, baseline))
    assert ours < 0.5 * theirs
    regions = auto_assign(labels).region_map()
    assert bind.region_leakage(binding, labels, regions) < 0.5 * bind.region_leakage(baseline, labels, regions)


def test_ict_eye_openings_and_back_stay_still(ict, ict_bound):
    neutral, triangles, deltas = ict
    labels, indices, binding = ict_bound
    back = neutral[:, 2] < 0.0                                           # behind the ears (ICT: cm, +Z front)
    assert np.abs(binding.weights[back]).max() == 0.0
    raised = binding.deform(ict_expression(deltas, "brow raise (inner)")[indices])
    assert np.linalg.norm(raised[back], axis=1).max() == 0.0

