"""A property test of issue 23's promises: random sequences of edits (keys and slider drags), locks, duplicates
(Shift+D and Alt+D, the real operator), renames, live mode, Propagate and bakes on a short take. After every step:

* locked regions never move: on every set of shape keys, the regions any of its model objects lock keep their
  curves bit-identical, except a curve the step itself edited (a refused edit is left as the animator made it);
* a bake is what the viewport plays (the baked markers less the residual equal the evaluated mesh), or a refusal;
* nothing gives a traceback: no operator, and no live-mode handler ("Live propagation failed").

Derandomized (the ``ci`` hypothesis profile): the same sequences every run.
"""

import sys

import bpy
import numpy as np
import pytest
from conftest import import_and_project
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cli.headless import addon_module

REGIONS = ["jaw", "forehead", "lower_lip", "left_eyebrow", "upper_lip"]
N_FRAMES = 15
FRAMES = np.arange(1, N_FRAMES + 1, dtype=float)
TOLERANCE_M = 1e-5

_BASE: dict = {}


def _base_file(tmp_path_factory, run_op, core) -> str:
    """The projected short take, saved once per session from an empty file."""
    if "path" not in _BASE:
        bpy.ops.wm.read_homefile(use_empty=True)
        take = core.synth.demo_take(seconds=N_FRAMES / 30.0, rate=30.0, seed=7)
        folder = tmp_path_factory.mktemp("property")
        path = folder / "prop.csv"
        core.mocap.write(take, str(path))
        import_and_project(run_op, path)
        _BASE["path"] = str(folder / "base.blend")
        bpy.ops.wm.save_as_mainfile(filepath=_BASE["path"], copy=True)
    return _BASE["path"]


amounts = st.floats(min_value=-1.5, max_value=1.5, allow_nan=False).filter(lambda a: abs(a) > 0.05)
edit = st.tuples(st.just("edit"), st.sampled_from(REGIONS), amounts, st.integers(0, N_FRAMES - 4), st.integers(1, 4))
drag = st.tuples(st.just("drag"), st.sampled_from(REGIONS), amounts, st.integers(1, N_FRAMES))
# Edits and what propagates them come up most; the rest changes the situation they meet.
steps = st.one_of(
    edit, edit, drag, st.tuples(st.just("propagate")), st.tuples(st.just("propagate")),
    st.tuples(st.just("lock"), st.sampled_from(REGIONS), st.booleans(), st.integers(0, 2)),
    st.tuples(st.just("duplicate"), st.booleans()),
    st.tuples(st.just("rename"), st.sampled_from(["model", "take"])),
    st.tuples(st.just("bake")),
    st.tuples(st.just("live"), st.booleans()),
)


class Run:
    """One sequence on a fresh copy of the projected take's file."""

    def __init__(self, blend_data, take_data):
        self.blend_data, self.take_data = blend_data, take_data
        self.live = addon_module("operators.live")
        self.model_ops = addon_module("operators.model")
        self.model = bpy.data.objects["prop Model"]
        self.take = bpy.data.collections["prop"]
        self.names = self.model_ops.get_model(self.model).names
        self.region_columns = self.model_ops.get_model(self.model).region_components
        self.bakes = 0

    def models(self):
        schema = addon_module("schema")
        return [obj for obj in bpy.data.objects if schema.is_model_object(obj)]

    def curves(self) -> dict:
        """{Key datablock: (F, K) curve values} of every model's shape keys."""
        return {obj.data.shape_keys.as_pointer(): self.blend_data.read_shape_key_values(obj.data.shape_keys, self.names,
                                                                                 FRAMES)
                for obj in self.models() if obj.data.shape_keys is not None}

    def locked_columns(self) -> dict:
        locked = {}
        props = addon_module("props")
        for obj in self.models():
            if obj.data.shape_keys is None:
                continue
            columns = locked.setdefault(obj.data.shape_keys.as_pointer(), set())
            for region in props.locked_regions(obj):
                columns.update(int(c) for c in self.region_columns.get(region, ()))
        return locked

    def call(self, op, **kwargs) -> bool:
        try:
            return op('EXEC_DEFAULT', **kwargs) == {'FINISHED'}
        except RuntimeError as error:
            assert "Traceback" not in str(error), str(error)
            return False

    def update(self):
        bpy.context.view_layer.update()
        assert not self.live.last_live_message.startswith("Live propagation failed"), self.live.last_live_message

    def step(self, step) -> set:
        """Run ``step``; returns the (Key name, column) pairs it edited directly."""
        kind, *args = step
        obj = self.model
        key = obj.data.shape_keys
        if kind == "edit":
            region, amount, first, count = args
            column = int(self.region_columns[region][0])
            fcurve = self.blend_data.find_fcurve(key, self.blend_data.shape_key_data_path(self.names[column]))
            for point in fcurve.keyframe_points:
                if first + 1 <= point.co[0] <= first + count:
                    point.co = (point.co[0], point.co[1] + amount)
            self.update()
            return {(key.as_pointer(), column)}
        if kind == "drag":
            region, amount, frame = args
            column = int(self.region_columns[region][0])
            bpy.context.scene.frame_set(frame)
            block = key.key_blocks[self.names[column]]
            block.value = block.value + amount
            self.update()
            return {(key.as_pointer(), column)}
        if kind == "lock":
            region, on, which = args
            models = self.models()
            setattr(models[which % len(models)].orthoface, f"lock_{region}", on)
        elif kind == "duplicate":
            for other in bpy.context.view_layer.objects:
                other.select_set(False)
            bpy.context.view_layer.objects.active = obj
            obj.select_set(True)
            assert bpy.ops.object.duplicate(linked=args[0]) == {'FINISHED'}
        elif kind == "rename":
            target = obj if args[0] == "model" else self.take
            target.name = target.name + " R"
        elif kind == "bake":
            self.bakes += 1
            name = f"bake {self.bakes}"
            if self.call(bpy.ops.orthoface.bake_markers, model=obj.name, name=name):
                self.check_bake(name)
        elif kind == "live":
            if args[0] != self.live.is_live(bpy.context.scene):
                assert self.call(bpy.ops.orthoface.live_propagation)
        elif kind == "propagate":
            self.call(bpy.ops.orthoface.propagate_edits, model=obj.name)
        return set()

    def check_bake(self, name):
        """The bake's reconstruction (markers less the residual) equals the evaluated mesh on every frame."""
        obj, model = self.model, self.model_ops.get_model(self.model)
        baked = bpy.data.collections[name]
        markers = self.take_data.take_markers(baked)
        labels = [m.get("orthoface_label") for m in markers]
        positions = self.take_data.read_take_positions(baked, markers, FRAMES)
        residual = self.blend_data.load_arrays(obj, "orthoface_projection")["residual"]
        reconstruction = positions[:, [labels.index(label) for label in model.model_labels]] - residual
        was_live = self.live.is_live(bpy.context.scene)
        if was_live:
            self.live.stop_live(bpy.context.scene)          # frame_set below is playback, never an edit anyway
        played = []
        for frame in FRAMES:
            bpy.context.scene.frame_set(int(frame))
            evaluated = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
            mesh = evaluated.to_mesh()
            co = np.empty(3 * len(mesh.vertices), np.float32)
            mesh.vertices.foreach_get("co", co)
            evaluated.to_mesh_clear()
            played.append(co.reshape(-1, 3))
        if was_live:
            self.live.start_live(bpy.context.scene)
        np.testing.assert_allclose(reconstruction, np.array(played, np.float64), atol=TOLERANCE_M)


@pytest.mark.filterwarnings("ignore")
@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                  HealthCheck.too_slow])
@given(duplicate=st.sampled_from([True, False, None]), locks=st.lists(st.sets(st.sampled_from(REGIONS), max_size=2),
       min_size=2, max_size=2), live_on=st.booleans(), sequence=st.lists(steps, min_size=1, max_size=6))
def test_random_sequences_keep_locks_bake_playback_and_never_raise(addon, run_op, core, blend_data, take_data,
                                                                  tmp_path_factory, duplicate, locks, live_on,
                                                                  sequence):
    """``duplicate`` (None, Alt+D True, Shift+D False), the two objects' ``locks`` and live mode start each
    sequence, so shared shape keys with equal and different locks come up in every run."""
    path = _base_file(tmp_path_factory, run_op, core)
    live = addon_module("operators.live")
    live.stop_live(bpy.context.scene)
    bpy.ops.wm.open_mainfile(filepath=path)
    run = Run(blend_data, take_data)
    prefix = [] if duplicate is None else [("duplicate", duplicate)]
    prefix += [("lock", region, True, which) for which, regions in enumerate(locks) for region in sorted(regions)]
    prefix += [("live", live_on)]
    try:
        for step in prefix + sequence:
            before, locked = run.curves(), run.locked_columns()
            edited = run.step(step)
            after = run.curves()
            for key, columns in locked.items():
                if key not in before or key not in after:
                    continue
                kept = sorted(c for c in columns if (key, c) not in edited)
                np.testing.assert_array_equal(after[key][:, kept], before[key][:, kept],
                                              err_msg=f"a locked region moved at step {step}")
    finally:
        if live.is_live(bpy.context.scene):
            live.stop_live(bpy.context.scene)
        sys.stdout.flush()
