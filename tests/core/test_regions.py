"""Region names, the hierarchy, name hints and automatic assignment, without Blender."""

import numpy as np
import pytest

import core
from core.regions import DEFAULT_HIERARCHY, REGION_NAMES, Hierarchy, auto_assign, default_hierarchy_for, name_hint
from testdata import ANIMFACE_REFERENCE, ANIMFACE_REGIONS, ANIMFACE_TAKES, animface_path


def test_default_hierarchy():
    tree = Hierarchy(DEFAULT_HIERARCHY, REGION_NAMES)
    assert tree.root == "whole_face" and tree.leaves == REGION_NAMES
    assert tree.order[:3] == ["whole_face", "upper_face", "lower_face"]
    assert tree.leaves_under("upper_face") == REGION_NAMES[:5]
    assert tree.ancestors("jaw") == ["lower_face", "whole_face"]
    assert tree.depth["jaw"] == 2


@pytest.mark.parametrize("children, message", [
    ({"a": ("jaw",), "b": ("jaw",)}, "two parents"),
    ({"a": ("b",), "b": ("a",)}, "exactly one root"),
    ({"whole_face": ("jaw", "nose")}, "not regions"),
    ({"whole_face": ()}, "no children"),
])
def test_bad_hierarchies(children, message):
    with pytest.raises(ValueError, match=message):
        Hierarchy(children, ["jaw"])


def test_default_hierarchy_is_pruned_to_the_regions_present():
    assert default_hierarchy_for(["jaw", "lower_lip"]) == {"whole_face": ("lower_face",),
                                                           "lower_face": ("lower_lip", "jaw")}
    assert default_hierarchy_for(["jaw", "snout"]) == {"whole_face": ("jaw", "snout")}


def test_name_hints():
    assert name_hint("L_Cheek")["region"] == "left_cheek"
    assert name_hint("brow.R")["region"] == "right_eyebrow"
    assert name_hint("RightEyeLidUpper")["region"] == "right_eye"
    assert name_hint("lip_corner_L")["region"] == "upper_lip"
    assert name_hint("LowerLipMid")["region"] == "lower_lip"
    assert name_hint("ChinTip")["region"] == "jaw"
    assert name_hint("NoseTip")["reference"] and name_hint("Eyebrow_Center")["reference"]
    assert name_hint("Cheek3")["family"] == "cheek" and name_hint("Cheek3")["region"] is None  # side from geometry
    assert name_hint("Marker7")["family"] is None


def test_partial_names_use_geometry_for_side():
    """'Cheek1' says cheek but not which: the face frame puts it on the subject's left (+X)."""
    labels = ["ForeheadA", "LBrowA", "RBrowA", "Cheek1", "Cheek2", "UpperLipA", "LowerLipA", "JawA"]
    positions = np.array([[0, 0.08, 0.09], [0.03, 0.045, 0.09], [-0.03, 0.045, 0.09], [0.05, 0.0, 0.08],
                          [-0.05, 0.0, 0.08], [0, -0.03, 0.1], [0, -0.04, 0.1], [0, -0.07, 0.09]])
    result = auto_assign(labels, positions)
    assert result.regions["Cheek1"] == "left_cheek" and result.regions["Cheek2"] == "right_cheek"
    assert set(result.by_geometry) == {"Cheek1", "Cheek2"}


def test_demo_take_is_assigned_exactly():
    take = core.synth.demo_take(seconds=0.5, rate=60.0)
    result = auto_assign(take.labels, take.positions.mean(axis=0))
    assert result.region_map() == take.regions
    assert sorted(result.reference) == sorted(take.reference_labels) and not result.unplaced


@pytest.mark.parametrize("name", ANIMFACE_TAKES)
def test_animface_takes_are_assigned_as_the_data_readme_says(name):
    take = core.mocap.read(animface_path(name))
    result = auto_assign(take.labels, np.nanmean(take.positions, axis=0))
    assert {r: sorted(m) for r, m in result.region_map().items()} == \
        {r: sorted(m) for r, m in ANIMFACE_REGIONS.items()}
    assert sorted(result.reference) == sorted(ANIMFACE_REFERENCE) and not result.unplaced
