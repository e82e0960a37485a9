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
