"""operators/progress.py: long operators report their steps; in the background (the CLI, a farm) on stderr."""

import bpy
from conftest import import_and_project


def test_build_project_and_bake_print_their_steps_in_the_background(scene, run_op, core, tmp_path, capfd):
    take = core.synth.demo_take(seconds=2.0, rate=60.0, seed=2)
    path = tmp_path / "demo.c3d"
    core.mocap.write(take, str(path))
    coll, obj = import_and_project(run_op, path)
    assert bpy.app.background
    capfd.readouterr()
    assert bpy.ops.orthoface.build_model(take=coll.name) == {'FINISHED'}
    assert bpy.ops.orthoface.project_take(take=coll.name, model=obj.name) == {'FINISHED'}
    assert bpy.ops.orthoface.bake_markers(model=obj.name, name="baked") == {'FINISHED'}
    err = capfd.readouterr().err
    for line in ("orthoface: Build Model 1/2: fitting the regions", "orthoface: Build Model 2/2: writing the model",
                 "orthoface: Project Take 1/3: projecting", "orthoface: Project Take 3/3: keying the weights",
                 "orthoface: Bake Markers 1/2: reconstructing the markers"):
        assert line in err, (line, err)
