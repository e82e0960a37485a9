"""core.align: Umeyama, ICP, automatic alignment from the placement, the templates, and the acceptance test."""

import numpy as np
import pytest
from meshes import cylinder_over, mediapipe_over, sphere_over

from bench.bench_preview import ICT_PATH, ict_virtual_markers, load_ict
from core import align, axes, mocap, sample_face, surface, synth
from core.regions import auto_assign
from testdata import ANIMFACE_TAKES, animface_path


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
def ict():
    data = load_ict()
    if data is None:
        pytest.skip(f"shared data not found: {ICT_PATH}")
    return data


def animface_markers(name):
    """(labels, regions, mean region markers in Blender axes and metres) of an AnimFace take: what a model built
    on it holds."""
    take = mocap.read(animface_path(name))
    regions = auto_assign(take.labels).region_map()
    labels = [label for members in regions.values() for label in members]
    mean = np.nanmean(take.positions, axis=0)[[take.labels.index(label) for label in labels]]
    return labels, regions, axes.to_blender(mean)


def test_umeyama_recovers_a_similarity_and_refuses_degenerate_input():
    rng = np.random.default_rng(2)
    source = rng.normal(size=(30, 3))
    truth = align.Similarity(1.7, _rotation((1, 2, 3), 40), np.array([0.3, -2.0, 5.0]))
    fitted = align.umeyama(source, truth.apply(source))
    assert abs(fitted.scale - 1.7) < 1e-9 and np.allclose(fitted.rotation, truth.rotation, atol=1e-9)
    assert np.allclose(fitted.apply(source), truth.apply(source), atol=1e-9)
    with pytest.raises(ValueError, match="at least 3"):
        align.umeyama(source[:2], source[:2])
    with pytest.raises(ValueError, match="collinear"):
        line = np.outer(np.arange(5.0), [1, 2, 3])
        align.umeyama(line, line)
    with pytest.raises(ValueError, match="NaN"):
        align.umeyama(np.full((4, 3), np.nan), source[:4])


def test_correspondence_alignment_puts_markers_back_on_their_vertices(head):
    labels, rest = synth.demo_rest_pose()
    # Markers as a capture sees them: another frame (millimetres, turned, shifted); targets: their skin points.
    captured = align.Similarity(1000.0, _rotation((0, 1, 0.2), 25), np.array([10.0, 1600.0, -40.0])).apply(rest)
    index = surface.SurfaceIndex(head.vertices, head.triangles)
    vertex = np.argmin(np.linalg.norm(head.vertices[None] - rest[:, None], axis=2), axis=1)
    alignment = align.align_correspondences(captured, head.vertices, vertex)
    assert alignment.rms < 1.5e-3 and abs(alignment.transform.scale - 1e-3) < 2e-5       # mm → m, ≤ 1.5 mm
    del index


def test_auto_alignment_recovers_a_roughly_placed_head(head):
    labels, rest = synth.demo_rest_pose()
    # The mesh is roughly placed: the markers are off by 12°, 8% in scale and 1 cm.
    rough = align.Similarity(1.08, _rotation((0.3, 1, 0), 12), np.array([0.01, -0.006, 0.008]))
    alignment = align.align_auto(rough.apply(rest), head.vertices, head.triangles)
    recovered = alignment.transform.apply(rough.apply(rest))
    assert alignment.rms < 2e-4                                          # markers back on the skin (< 0.2 mm)
    assert np.linalg.norm(recovered - rest, axis=1).max() < 2e-3          # and where they belong (< 2 mm)


def test_region_alignment_recovers_any_pose_and_units(head):
    """Region centroids fix the pose a rough placement cannot: markers in mm, turned 150°, far away."""
    labels, rest = _region_markers()
    regions = synth.demo_take(seconds=0.1, rate=10.0).regions
    captured = align.Similarity(1000.0, _rotation((0.2, 1, 0.4), 150), np.array([500.0, 1600.0, -900.0])
                                 ).apply(rest)
    skin = head.triangles[head.parts[head.triangles[:, 0]] == 0]
    centroids = synth.demo_region_centroids()
    alignment = align.align_regions(captured, labels, regions, centroids, head.vertices, skin)
    assert "10 region centroids" in alignment.method
    assert alignment.rms < 2e-4 and abs(alignment.transform.scale - 1e-3) < 1e-5           # < 0.2 mm, mm → m
    assert np.linalg.norm(alignment.transform.apply(captured) - rest, axis=1).max() < 2e-3
    with pytest.raises(ValueError, match="at least 3 regions"):
        align.align_regions(captured, labels, {"jaw": regions["jaw"], "forehead": regions["forehead"]},
                             centroids, head.vertices, skin)


def test_auto_alignment_of_virtual_markers_on_the_ict_face(ict):
    neutral, triangles, _ = ict
    _, indices = ict_virtual_markers(neutral)
    truth = neutral[indices]
    rough = align.Similarity(0.95, _rotation((1, 0.2, 0), 10), np.array([0.5, 0.3, -0.4]))      # cm
    alignment = align.align_auto(rough.apply(truth), neutral, triangles)
    error_mm = np.linalg.norm(alignment.transform.apply(rough.apply(truth)) - truth, axis=1) * 10
    print(f"ICT auto alignment: residual RMS {alignment.rms * 10:.3f} mm, marker error max {error_mm.max():.2f} mm")
    assert alignment.rms * 10 < 0.5 and error_mm.max() < 3.0


# ------------------------------------------------------------------------------------------ placed meshes

@pytest.mark.parametrize("mesh", [sphere_over, cylinder_over, mediapipe_over])
def test_a_smooth_mesh_placed_over_the_markers_binds_automatically_and_as_placed(mesh):
    """The collapse the issue saw: free-scale ICP shrank the markers to a point on a smooth mesh placed over them.
    The bounded refinement keeps the placement; the acceptance test trusts it (a warning at most)."""
    _, _, markers = animface_markers("JawMoCap.c3d")
    vertices, triangles = mesh(markers)
    result = align.align_auto(markers, vertices, triangles)
    warning = align.check_alignment(result, markers, unit_mm=1000 / result.transform.scale)
    assert 1 / align.SCALE_RANGE ** 2 <= result.transform.scale <= align.SCALE_RANGE ** 2
    assert result.method.startswith("auto (as placed")
    assert align.turn_degrees(result.transform) <= align.PLACED_TURN
    assert warning == "" or "kept as placed" in warning
    placed = align.align_as_placed(markers, vertices, triangles)
    assert placed.transform.scale == 1.0 and placed.rms == pytest.approx(result.placed.rms)
    print(f"{mesh.__name__}: auto {result.summary(1000, ' mm')}; as placed {placed.rms * 1000:.1f} mm RMS")
    bind_markers = result.transform.apply(markers)
    from core import bind

    binding = bind.bind(vertices, triangles, bind_markers)
    assert binding.anchor_error() < 0.05


def test_a_mesh_far_from_the_markers_is_refused_saying_what_was_measured():
    _, _, markers = animface_markers("JawMoCap.c3d")
    vertices, triangles = sphere_over(markers)
    vertices = vertices + np.array([0.5, 0.0, 0.0])                         # half a metre to the side
    result = align.align_auto(markers, vertices, triangles)
    with pytest.raises(ValueError) as refusal:
        align.check_alignment(result, markers, unit_mm=1000 / result.transform.scale)
    message = str(refusal.value)
    assert "mm RMS off the surface" in message and "at scale" in message and "as placed they were" in message
    placed_mm = float(message.split("as placed they were ")[1].split(" mm")[0])
    assert 400 < placed_mm < 520
    assert "move" not in message and "place the mesh" not in message          # no advice to redo what was done


@pytest.mark.parametrize("take", ANIMFACE_TAKES)
def test_the_sample_face_aligns_to_every_animface_take(take):
    """By its AnimFace landmarks (the default bind), and automatically from where it is shipped (the origin)."""
    labels, regions, markers = animface_markers(take)
    face = sample_face.load_sample_face()
    result = align.place_on_template(markers, labels, regions, sample_face.template(face))
    mm = 1000 / result.transform.scale
    print(f"{take}: {result.summary(mm, ' mm')}")
    assert "marker correspondences" in result.method
    assert result.rms * mm < 3.5 and result.max * mm < 8.0      # measured: 2.5-2.8 mm RMS, max 5.4-6.0 mm
    assert align.turn_degrees(result.transform) < 15                         # the face looks the markers' way
    assert 0.85 < result.transform.scale < 1.15                              # the size of a real face
    auto = align.align_auto(markers, face.vertices, face.triangles)
    assert align.check_alignment(auto, markers, unit_mm=1000 / auto.transform.scale) == ""
    assert auto.rms * 1000 / auto.transform.scale < 3.0 and align.turn_degrees(auto.transform) < 15
    # Both agree on where the markers go (within a centimetre).
    assert np.linalg.norm(auto.transform.apply(markers) - result.transform.apply(markers), axis=1).max() < 0.01


def test_templates_fall_back_to_regions_then_to_centring():
    labels, regions, markers = animface_markers("JawMoCap.c3d")
    tpl = sample_face.template()
    renamed = [f"m{i}" for i in range(len(labels))]
    rename = dict(zip(labels, renamed, strict=True))
    by_regions = align.place_on_template(markers, renamed, {r: [rename[m] for m in ms] for r, ms in regions.items()},
                                         tpl)
    assert "region centroids" in by_regions.method and by_regions.rms / by_regions.transform.scale < 0.005
    centred = align.place_on_template(markers, renamed, {}, tpl)
    assert "centred" in centred.method and align.turn_degrees(centred.transform) < 20


def test_capture_mm_relates_mesh_units_to_the_captures_millimetres():
    # A mesh in cm (an OBJ as imported) beside markers in m: the fit scales the markers by 100.
    assert align.capture_mm(mesh_scale=1.0, markers_scale=1.0, alignment_scale=100.0) == pytest.approx(10.0)
    # The same mesh object scaled by 0.01 in Blender: one mesh unit is then 0.01 m of world, the fit's scale 1.
    assert align.capture_mm(mesh_scale=0.01, markers_scale=1.0, alignment_scale=1.0) == pytest.approx(10.0)
    # Markers imported at scale 2 (a model object scaled by 2): the capture's mm are half the world's.
    assert align.capture_mm(mesh_scale=1.0, markers_scale=2.0, alignment_scale=1.0) == pytest.approx(500.0)
