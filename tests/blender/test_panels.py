"""Draw every OrthoFace panel with a recording layout that checks each ``prop`` / ``operator`` / list call
against Blender's RNA, so a typo in a property or operator name fails here (headless: no real UI)."""

import sys

import bpy
import pytest
from test_register import addon_operator_classes


class RecordingError(AssertionError):
    pass


class OperatorProps:
    """What ``layout.operator`` returns: assignments are checked against the operator's properties."""

    def __init__(self, idname):
        category, name = idname.split(".")
        op = getattr(getattr(bpy.ops, category), name)
        try:
            self.__dict__["_props"] = set(op.get_rna_type().properties.keys())
        except KeyError as error:
            raise RecordingError(f"unknown operator {idname!r}") from error
        self.__dict__["_idname"] = idname

    def __setattr__(self, name, value):
        if name not in self._props:
            raise RecordingError(f"operator {self._idname} has no property {name!r}")
        self.__dict__[name] = value


class RecordingLayout:
    """Records calls; checks names. Sub-layouts share one log."""

    def __init__(self, log=None):
        self.__dict__["log"] = [] if log is None else log

    def __setattr__(self, name, value):      # enabled, active, alert, alignment, use_property_split, ...
        if name not in bpy.types.UILayout.bl_rna.properties:
            raise RecordingError(f"UILayout has no attribute {name!r}")
        self.__dict__[name] = value

    def _sub(self, *args, **kwargs):
        return RecordingLayout(self.log)

    row = column = box = split = column_flow = grid_flow = _sub

    @staticmethod
    def _check(data, name):
        if name not in data.bl_rna.properties:
            raise RecordingError(f"{data.bl_rna.identifier} has no property {name!r}")

    def prop(self, data, name, **kwargs):
        self._check(data, name)
        self.log.append(("prop", data.bl_rna.identifier, name))

    def prop_search(self, data, name, search_data, search_name, **kwargs):
        self._check(data, name)
        self._check(search_data, search_name)
        self.log.append(("prop_search", data.bl_rna.identifier, name))

    def operator(self, idname, **kwargs):
        self.log.append(("operator", idname))
        return OperatorProps(idname)

    def operator_menu_enum(self, idname, property, **kwargs):
        props = OperatorProps(idname)
        if property not in props._props:
            raise RecordingError(f"operator {idname} has no property {property!r}")
        self.log.append(("operator_menu_enum", idname, property))
        return props

    def template_list(self, list_type, list_id, data, name, active_data, active_name, **kwargs):
        if not hasattr(bpy.types, list_type):
            raise RecordingError(f"UIList {list_type!r} is not registered")
        self._check(data, name)
        self._check(active_data, active_name)
        self.log.append(("template_list", list_type, name))

    def label(self, text="", **kwargs):
        self.log.append(("label", text))

    def progress(self, factor=0.0, text="", **kwargs):
        assert 0.0 <= factor <= 1.0
        self.log.append(("progress", text))

    def separator(self, **kwargs):
        pass

    def template_node_socket(self, color=(0.0, 0.0, 0.0, 1.0)):
        assert len(color) == 4 and all(0.0 <= c <= 1.0 for c in color), color
        self.log.append(("colour", tuple(color)))

    def panel(self, idname, default_closed=False, **kwargs):
        """``layout.panel`` (Blender 4.1+): a header and a body layout (the body drawn open)."""
        assert isinstance(idname, str) and idname, idname
        self.log.append(("panel", idname))
        return RecordingLayout(self.log), RecordingLayout(self.log)


#: The tab's main panels in workflow order, then the sub-panels.
WORKFLOW = ("VIEW3D_PT_orthoface_take", "VIEW3D_PT_orthoface_regions", "VIEW3D_PT_orthoface_model",
            "VIEW3D_PT_orthoface_curves", "VIEW3D_PT_orthoface_weights", "VIEW3D_PT_orthoface_preview",
            "VIEW3D_PT_orthoface_output")
PANELS = ("VIEW3D_PT_orthoface", *WORKFLOW, "VIEW3D_PT_orthoface_gaps", "VIEW3D_PT_orthoface_model_advanced",
          "VIEW3D_PT_orthoface_model_variance")


class _Self:
    def __init__(self, layout):
        self.layout = layout


def draw(panel_name):
    cls = getattr(bpy.types, panel_name)
    layout = RecordingLayout()
    cls.draw(_Self(layout), bpy.context)
    return layout.log


@pytest.fixture
def pipeline(scene, run_op, core, tmp_path):
    take = core.synth.demo_take(seconds=1.0, rate=60.0)
    path = tmp_path / "demo.c3d"
    core.mocap.write(take, str(path))
    assert run_op(bpy.ops.import_anim.facial_mocap, filepath=str(path)).finished
    assert run_op(bpy.ops.orthoface.auto_regions).finished
    assert run_op(bpy.ops.orthoface.build_model).finished
    assert run_op(bpy.ops.orthoface.project_take).finished
    assert run_op(bpy.ops.orthoface.bake_markers, name="baked").finished
    return take


def test_panels_registered_in_the_tab(addon):
    for name in PANELS:
        cls = getattr(bpy.types, name)
        assert cls.bl_space_type == 'VIEW_3D' and cls.bl_region_type == 'UI' and cls.bl_category == "OrthoFace"
    assert [getattr(bpy.types, n).bl_label for n in WORKFLOW] == ["Take", "Regions", "Model", "Curves", "Weights",
                                                                   "Preview", "Output"]


def test_panels_follow_the_workflow_and_preview_is_open(addon):
    orders = [getattr(bpy.types, name).bl_order for name in WORKFLOW]
    assert orders == sorted(orders) and len(set(orders)) == len(orders)
    for name in WORKFLOW:
        assert getattr(bpy.types, name).bl_parent_id == "VIEW3D_PT_orthoface"
    assert 'DEFAULT_CLOSED' not in getattr(bpy.types.VIEW3D_PT_orthoface_preview, "bl_options", set())
    assert 'DEFAULT_CLOSED' in bpy.types.VIEW3D_PT_orthoface_model_variance.bl_options
    assert 'DEFAULT_CLOSED' in bpy.types.VIEW3D_PT_orthoface_model_advanced.bl_options


@pytest.mark.parametrize("panel", PANELS)
def test_panels_draw_in_an_empty_file(scene, panel):
    draw(panel)


@pytest.mark.parametrize("panel", PANELS)
def test_panels_draw_with_a_model(pipeline, panel):
    log = draw(panel)
    assert log


def test_panel_contents(pipeline, addon):
    regions = draw("VIEW3D_PT_orthoface_regions")
    assert [entry for entry in regions if entry == ("operator", "orthoface.select_region")] == \
        [("operator", "orthoface.select_region")] * 10
    model = draw("VIEW3D_PT_orthoface_model")
    assert ("operator", "orthoface.build_model") in model and ("operator", "orthoface.set_neutral_frame") in model
    props = sys.modules[addon.__name__ + ".props"]
    shown = [entry[2] for entry in model if entry[:2] == ("prop", "OrthoFaceSceneSettings")]
    advanced = [entry[2] for entry in draw("VIEW3D_PT_orthoface_model_advanced") if entry[0] == "prop"]
    assert set(props.BUILD_OPTION_NAMES) == (set(shown) - {"model"}) | set(advanced)
    assert set(advanced) == {"mid_components", "root_components"}     # what the default method ignores
    bars = [entry for entry in draw("VIEW3D_PT_orthoface_model_variance") if entry[0] == "progress"]
    assert len(bars) == 3 + 10                        # whole/upper/lower face + 10 regions
    assert not [entry for entry in model if entry[0] == "progress"]
    weights = draw("VIEW3D_PT_orthoface_weights")
    sliders = [entry for entry in weights if entry[:2] == ("prop", "ShapeKey")]
    locks = [entry for entry in weights if entry[0] == "prop" and entry[2].startswith("lock_")]
    colours = [entry for entry in weights if entry[0] == "colour"]
    sections = [entry for entry in weights if entry[0] == "panel"]
    assert len(sliders) == 30 and len(locks) == 10 and len(sections) == 10
    regions_ops = sys.modules[addon.__name__ + ".operators.regions"]
    assert [c for _, c in colours] == list(regions_ops.REGION_COLORS.values())     # each region's own colour
    assert weights.count(("operator", "orthoface.flip_sign")) == 30
    assert weights.count(("operator", "orthoface.mirror_edit")) == 6          # brows, eyes, cheeks: both ways
    output = draw("VIEW3D_PT_orthoface_output")
    assert ("operator", "orthoface.bake_markers") in output and ("operator", "export_anim.facial_mocap") in output


def test_weights_filter_shows_the_upper_or_lower_face(pipeline):
    settings = bpy.context.scene.orthoface
    for choice, regions in (('UPPER', 5), ('LOWER', 5), ('ALL', 10)):
        settings.weights_filter = choice
        sections = [entry for entry in draw("VIEW3D_PT_orthoface_weights") if entry[0] == "panel"]
        assert len(sections) == regions, choice
    settings.weights_filter = 'UPPER'
    names = [entry[1] for entry in draw("VIEW3D_PT_orthoface_weights") if entry[0] == "panel"]
    assert names[0] == "orthoface_weights_forehead" and "orthoface_weights_jaw" not in names
    settings.weights_filter = 'ALL'


def _slider_labels(log):
    return [entry for entry in log if entry[0] == "label"]


def test_sliders_say_what_they_do_with_their_share(scene, run_op, addon):
    """Slider labels name the action (positive = that way) and the share of the region's motion, on the demo
    take the quick start uses (Import Demo Take, its defaults)."""
    model_ops = sys.modules[addon.__name__ + ".operators.model"]
    tools = sys.modules[addon.__name__ + ".operators.animator_tools"]
    assert run_op(bpy.ops.orthoface.import_demo_take).finished
    assert run_op(bpy.ops.orthoface.auto_regions).finished
    assert run_op(bpy.ops.orthoface.build_model).finished
    obj = bpy.context.scene.orthoface.model
    model = model_ops.get_model(obj)
    labels, shares = tools.slider_labels(obj, model)
    jaw = model.region_components["jaw"][0]
    assert labels[jaw] == "Open" and shares[jaw] > 0.5
    for brow in ("left_eyebrow", "right_eyebrow"):
        assert labels[model.region_components[brow][0]] == "Raise"
    # Positive jaw "Open" moves the chin down (Blender: Z up), a positive brow "Raise" moves it up.
    key = obj.data.shape_keys
    blend_data = sys.modules[addon.__name__ + ".operators.blend_data"]
    basis = blend_data.shape_key_coordinates(key.key_blocks["Basis"])
    rows = [model.model_labels.index(label) for label in model.regions["jaw"]]
    opened = blend_data.shape_key_coordinates(key.key_blocks[model.names[jaw]])
    assert (opened - basis)[rows, 2].mean() < 0
    brow = model.region_components["left_eyebrow"][0]
    rows = [model.model_labels.index(label) for label in model.regions["left_eyebrow"]]
    raised = blend_data.shape_key_coordinates(key.key_blocks[model.names[brow]])
    assert (raised - basis)[rows, 2].mean() > 0
    assert key.key_blocks.get("jaw.1") is not None          # the shape key's identity stays region.k


def test_regions_panel_draws_each_region_with_its_count(pipeline, addon):
    regions_ops = sys.modules[addon.__name__ + ".operators.regions"]
    counts = regions_ops.region_counts(bpy.data.collections["demo"])
    log = draw("VIEW3D_PT_orthoface_regions")
    labels = [entry[1] for entry in log if entry[0] == "label"]
    assert labels == [str(count) for count in counts.values()] and len(labels) == 10
    assert counts == {region: len(pipeline.regions.get(region, ())) for region in counts}
    assert counts["jaw"] == 10


def test_recorder_catches_typos(pipeline):
    layout = RecordingLayout()
    with pytest.raises(RecordingError):
        layout.prop(bpy.context.scene.orthoface, "leaf_component")
    with pytest.raises(RecordingError):
        layout.operator("orthoface.build_modle")
    with pytest.raises(RecordingError):
        layout.operator("orthoface.build_model").leaf = 3


def test_every_button_has_a_tooltip_and_explains_a_failing_poll(scene, addon):
    """In an empty file every operator that cannot run says why: Blender puts the poll message in the error."""
    refused = 0
    for cls in addon_operator_classes(addon):
        assert (cls.__doc__ or "").strip(), cls
        assert 'REGISTER' in cls.bl_options, cls
        category, name = cls.bl_idname.split(".")
        operator = getattr(getattr(bpy.ops, category), name)
        if operator.poll():
            continue
        refused += 1
        with pytest.raises(RuntimeError) as error:
            operator()
        message = str(error.value).split(".poll()", 1)[1].strip()
        assert message and "context is incorrect" not in message, (cls, message)
    assert refused >= 8


STATES = ("empty", "take", "model", "projection", "live", "refused")


@pytest.fixture
def state(request, scene, run_op, core, tmp_path, addon):
    """The file in one of :data:`STATES`: nothing, a take, a built model, a projection, live mode on, a refused
    edit of a locked region (live on)."""
    name = request.param
    live = sys.modules[addon.__name__ + ".operators.live"]
    if name != "empty":
        take = core.synth.demo_take(seconds=1.0, rate=60.0)
        path = tmp_path / "demo.c3d"
        core.mocap.write(take, str(path))
        assert run_op(bpy.ops.import_anim.facial_mocap, filepath=str(path)).finished
        assert run_op(bpy.ops.orthoface.auto_regions).finished
    if name in ("model", "projection", "live", "refused"):
        assert run_op(bpy.ops.orthoface.build_model).finished
    if name in ("projection", "live", "refused"):
        assert run_op(bpy.ops.orthoface.project_take).finished
    if name in ("live", "refused"):
        assert run_op(bpy.ops.orthoface.live_propagation).finished
    if name == "refused":
        obj = bpy.context.scene.orthoface.model
        obj.orthoface.lock_jaw = True
        bpy.context.scene.frame_set(20)
        block = obj.data.shape_keys.key_blocks["jaw.1"]
        block.value = block.value + 1.0
        bpy.context.view_layer.update()
        assert live.status(obj)["refused"] == ["jaw"]
    yield name
    if live.is_live(bpy.context.scene):
        live.stop_live(bpy.context.scene)


@pytest.mark.parametrize("state", STATES, indirect=True)
def test_every_panel_draws_in_every_state(state):
    logs = {panel: draw(panel) for panel in PANELS}
    weights = logs["VIEW3D_PT_orthoface_weights"]
    if state in ("empty", "take"):
        assert ("label", "Build a model first") in weights
    else:
        assert len([entry for entry in weights if entry[:2] == ("prop", "ShapeKey")]) == 30
    if state == "refused":
        assert weights.count(("operator", "orthoface.resolve_refused_edit")) == 2
    if state == "empty":
        assert ("operator", "orthoface.import_demo_take") in logs["VIEW3D_PT_orthoface"]
