"""The demo take: deterministic, well formed, and moving the way a face does."""

import numpy as np

from core.regions import REGION_NAMES
from core.synth import demo_take


def test_layout_and_determinism():
    take = demo_take(seconds=2.0, rate=120.0, seed=4)
    assert take.positions.shape == (240, 90, 3) and len(take.labels) == 90
    assert list(take.regions) == list(REGION_NAMES)
    assert sum(len(m) for m in take.regions.values()) + len(take.reference_labels) == 90
    assert len(set(take.labels)) == 90 and np.isfinite(take.positions).all()
    assert np.array_equal(take.positions, demo_take(seconds=2.0, rate=120.0, seed=4).positions)
    assert not np.array_equal(take.positions, demo_take(seconds=2.0, rate=120.0, seed=5).positions)


def test_face_geometry_and_correlated_motion():
    take = demo_take(seconds=20.0, rate=60.0, seed=0)
    index = {label: i for i, label in enumerate(take.labels)}
    mean = take.positions.mean(axis=0)
    left = mean[[index[m] for m in take.regions["left_eye"]]].mean(axis=0)
    right = mean[[index[m] for m in take.regions["right_eye"]]].mean(axis=0)
    jaw = mean[[index[m] for m in take.regions["jaw"]]].mean(axis=0)
    assert left[0] > right[0]                    # subject's left is +X (facing +Z, Y up)
    assert jaw[1] < left[1]                      # the jaw is below the eyes
    extent = np.ptp(mean, axis=0)
    assert 0.10 < extent[0] < 0.20 and 0.12 < extent[1] < 0.25     # a face-sized face, in metres
    # Lower lip and jaw move together (speech); blinks are brief and large.
    jaw_y = take.positions[:, [index[m] for m in take.regions["jaw"]], 1].mean(axis=1)
    lip_y = take.positions[:, [index[m] for m in take.regions["lower_lip"]], 1].mean(axis=1)
    assert np.corrcoef(jaw_y, lip_y)[0, 1] > 0.8
    lid = take.positions[:, index["LEyelid03"], 1] - take.positions[:, index["NoseBridge"], 1]
    assert np.ptp(lid) > 0.005


def test_default_head_is_a_dense_closed_skin_with_still_parts():
    from core.synth import Head, default_head

    head = default_head()
    assert head is default_head() and not head.vertices.flags.writeable            # cached, read-only
    assert len(head.vertices) > 10_000 and head.triangles.dtype == np.int32
    assert set(np.unique(head.parts)) == set(range(len(Head.PART_NAMES)))
    for part in range(len(Head.PART_NAMES)):                                          # every part wound outward
        faces = head.triangles[head.parts[head.triangles[:, 0]] == part]
        a, b, c = (head.vertices[faces[:, i]] for i in range(3))
        assert (np.cross(a, b) * c).sum() / 6 > 0, Head.PART_NAMES[part]
    # Face-sized, facing +Z: the nose tip is the front-most skin point, near the midline.
    skin = head.vertices[head.parts == 0]
    assert 0.14 < np.ptp(skin[:, 0]) < 0.20 and 0.25 < np.ptp(skin[:, 1]) < 0.35
    tip = skin[np.argmax(skin[:, 2])]
    assert abs(tip[0]) < 1e-3 and -0.01 < tip[1] < 0.01
    # Looks for a preview: every one used; brows above the eyes, lips around the mouth slit.
    assert head.looks.shape == (len(head.triangles),) and set(np.unique(head.looks)) == set(range(6))
    centroid = head.vertices[head.triangles].mean(axis=1)
    brow, lip = Head.LOOK_NAMES.index("brow"), Head.LOOK_NAMES.index("lip")
    assert (centroid[head.looks == brow, 1] > 0.035).all()
    assert (np.abs(centroid[head.looks == lip, 1] + 0.035) < 0.01).all()


def test_demo_markers_rest_on_the_head_skin_and_match_the_take():
    from core import surface
    from core.synth import HEAD_OFFSET, default_head, demo_expressions, demo_rest_pose

    head = default_head()
    labels, rest = demo_rest_pose()
    skin = head.triangles[head.parts[head.triangles[:, 0]] == 0]
    _, _, _, distance = surface.SurfaceIndex(head.vertices, skin).nearest(rest)
    assert distance.max() < 1e-9
    take = demo_take(seconds=0.2, rate=60.0, seed=0)
    assert labels == take.labels
    # The take is the rest pose plus expressions, head motion (a few degrees, mm) and the standing offset.
    assert np.abs(take.positions.mean(axis=0) - (rest + HEAD_OFFSET)).max() < 0.02
    expressions = demo_expressions()
    assert set(expressions) >= {"jaw_open", "smile_left", "brow_raise_right", "blink_left"}
    jaw = [labels.index(m) for m in take.regions["jaw"]]
    assert expressions["jaw_open"][jaw, 1].max() < -0.005                          # the jaw drops
    assert np.abs(expressions["jaw_open"][[labels.index(m) for m in take.regions["forehead"]]]).max() == 0
