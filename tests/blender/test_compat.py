"""operators/compat.py on the running Blender: each version difference it claims is checked against the real API,
so `make test-lts`, `test-45`, `test` and `test-52` prove it on 4.2, 4.5, 5.0 and 5.2."""

import sys

import pytest

from cli.headless import bpy


@pytest.fixture
def compat(addon):
    return sys.modules[addon.__name__ + ".operators.compat"]


@pytest.mark.parametrize("version, engine", [
    ((4, 2, 23), "BLENDER_EEVEE_NEXT"), ((4, 5, 17), "BLENDER_EEVEE_NEXT"),
    ((5, 0, 0), "BLENDER_EEVEE"), ((5, 2, 4), "BLENDER_EEVEE"),
])
def test_eevee_engine_name_by_version(compat, version, engine):
    assert compat.eevee_engine_name(version) == engine


def test_eevee_engine_name_is_the_running_blenders(compat, scene):
    scene.render.engine = compat.eevee_engine_name()
    assert scene.render.engine == compat.eevee_engine_name()
    other = {"BLENDER_EEVEE": "BLENDER_EEVEE_NEXT", "BLENDER_EEVEE_NEXT": "BLENDER_EEVEE"}[compat.eevee_engine_name()]
    with pytest.raises(TypeError):
        scene.render.engine = other


def test_layered_actions_flag_matches_the_version(compat):
    slotted_since_4_4 = bpy.app.version >= (4, 4, 0)
    assert compat.LAYERED_ACTIONS is slotted_since_4_4


@pytest.fixture
def slotted(compat, scene):
    if not compat.LAYERED_ACTIONS:
        pytest.skip(f"Blender {bpy.app.version_string} has legacy actions only (no slots, no channelbags)")
    obj = bpy.data.objects.new("probe", None)
    scene.collection.objects.link(obj)
    action = bpy.data.actions.new("probe")
    slot = action.slots.new(id_type='OBJECT', name="probe")
    return action, slot


def test_ensure_channelbag_creates_layer_strip_and_bag_once(compat, slotted):
    action, slot = slotted
    assert len(action.layers) == 0
    bag = compat.ensure_channelbag(action, slot)
    assert bag.slot == slot
    assert len(action.layers) == 1 and len(action.layers[0].strips) == 1
    again = compat.ensure_channelbag(action, slot)
    assert again == bag and len(action.layers) == 1 and len(action.layers[0].strips[0].channelbags) == 1


def test_new_channelbag_fcurve_groups_curves(compat, slotted):
    bag = compat.ensure_channelbag(*slotted)
    x = compat.new_channelbag_fcurve(bag, "location", 0, "Object Transforms")
    y = compat.new_channelbag_fcurve(bag, "location", 1, "Object Transforms")
    plain = compat.new_channelbag_fcurve(bag, "scale", 0)
    assert (x.data_path, x.array_index, y.array_index) == ("location", 0, 1)
    assert x.group.name == y.group.name == "Object Transforms"
    assert [group.name for group in bag.groups] == ["Object Transforms"]
    assert plain.group is None


def test_apis_documented_as_unchanged_are_there(compat):
    assert callable(bpy.utils.register_cli_command)
    install = bpy.ops.extensions.package_install_files.get_rna_type().properties.keys()
    assert {"filepath", "repo", "enable_on_install"} <= set(install)
    repo_new = bpy.types.UserExtensionRepoCollection.bl_rna.functions["new"].parameters.keys()
    assert {"name", "module", "custom_directory", "source"} <= set(repo_new)
