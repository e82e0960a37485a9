"""Edit detection: the one rule (1e-6 σ plus float32 rounding), which regions changed, on which frames."""

import numpy as np
import pytest

from core import synth
from core.edits import (
    EDIT_TOLERANCE,
    changed_values,
    changed_weights,
    detect_edits,
    edited_frames,
    flagged_regions,
    regions_that_differ,
)
from core.model import OrthoBlendshapeModel


@pytest.fixture(scope="module")
def model():
    take = synth.demo_take(seconds=2.0, rate=60.0)
    return OrthoBlendshapeModel.fit(take.positions, take.labels, take.regions)


def test_detects_the_edited_regions_and_frames(model):
    sigma = model.standard_deviations
    before = np.zeros((6, len(model.names)))
    after = before.copy()
    jaw, eye = model.region_components["jaw"][0], model.region_components["left_eye"][1]
    after[2, jaw] = 0.1 * sigma[jaw]
    after[4, eye] = -0.1 * sigma[eye]
    edits = detect_edits(model, before, after)
    assert edits.regions == ["left_eye", "jaw"]                   # model order
    assert edits.frames.tolist() == [False, False, True, False, True, False] and edits.n_frames == 2
    assert regions_that_differ(model, before, after) == edits.regions
    assert edited_frames(model, before, after).tolist() == edits.frames.tolist()


def test_no_edit(model):
    weights = np.random.default_rng(1).normal(size=(4, len(model.names))) * model.standard_deviations
    edits = detect_edits(model, weights, weights.copy())
    assert edits.regions == [] and edits.n_frames == 0


def test_the_tolerance_is_in_sigma_and_float32_round_trips_are_not_edits(model):
    sigma = model.standard_deviations
    rng = np.random.default_rng(2)
    weights = rng.normal(size=(50, len(model.names))) * sigma
    keyed = (weights / sigma).astype(np.float32).astype(np.float64) * sigma     # what curves read back
    assert not changed_weights(model, weights, keyed).any()
    before = np.zeros((3, len(model.names)))
    after = before.copy()
    jaw, forehead = model.region_components["jaw"][0], model.region_components["forehead"][0]
    after[0, jaw] = 0.5 * EDIT_TOLERANCE * sigma[jaw]            # below 1e-6 σ: residue
    after[1, forehead] = 3 * EDIT_TOLERANCE * sigma[forehead]    # above: an edit, however small
    assert detect_edits(model, before, after).regions == ["forehead"]
    assert detect_edits(model, before, after, tolerance=0.0).regions == ["forehead", "jaw"]
    with pytest.raises(ValueError, match="tolerance"):
        changed_weights(model, before, after, tolerance=-1.0)


def test_nan_on_one_side_counts_as_changed_on_both_sides_not():
    a = np.array([[0.0, np.nan, np.nan]])
    b = np.array([[0.0, 1.0, np.nan]])
    assert changed_values(a, b).tolist() == [[False, True, False]]


def test_shapes_must_match():
    with pytest.raises(ValueError, match="shapes"):
        changed_values(np.zeros((2, 3)), np.zeros((3, 3)))


def test_flagged_regions_names_each_region_with_a_flagged_component_once_in_model_order(model):
    flags = np.zeros(len(model.names), bool)
    assert flagged_regions(model, flags) == []
    assert flagged_regions(model, np.zeros(0, bool)) == []
    jaw, eye = model.region_components["jaw"], model.region_components["left_eye"]
    flags[jaw[-1]] = True
    flags[eye] = True                                  # every component of a region: still named once
    assert flagged_regions(model, flags) == ["left_eye", "jaw"]
    assert flagged_regions(model, np.ones(len(model.names), bool)) == model.region_names
