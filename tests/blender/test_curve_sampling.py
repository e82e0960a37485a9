"""Sampling F-curves in numpy agrees with Blender's own evaluation, for the curves animators make."""

import bpy
import numpy as np
import pytest


@pytest.mark.parametrize("handle_type", ["AUTO_CLAMPED", "AUTO", "VECTOR", "FREE"])
def test_bezier_sampling_matches_fcurve_evaluate(scene, blend_data, handle_type):
    rng = np.random.default_rng(len(handle_type))
    obj = bpy.data.objects.new("probe", None)
    scene.collection.objects.link(obj)
    frames = np.cumsum(rng.uniform(0.5, 12.0, 15))
    values = rng.normal(0, 1, 15)
    codes = np.full(15, blend_data.interpolation_code("BEZIER"), dtype=np.uint8)
    (fcurve,) = blend_data.write_fcurves(obj, [blend_data.FCurveSpec("location", 0, frames, values, "", codes)],
                                         recalc_handles=True)
    for point in fcurve.keyframe_points:
        point.handle_left_type = point.handle_right_type = handle_type
    if handle_type == "FREE":         # wild handles, some reaching past the neighbouring keys
        for point in fcurve.keyframe_points:
            x, y = point.co
            point.handle_left = (x - rng.uniform(0, 15), y + rng.normal(0, 2))
            point.handle_right = (x + rng.uniform(0, 15), y + rng.normal(0, 2))
    fcurve.update()
    probe = np.linspace(frames[0] - 3, frames[-1] + 3, 2000)
    expected = np.array([fcurve.evaluate(f) for f in probe])
    np.testing.assert_allclose(blend_data.sample_fcurve(fcurve, probe), expected, atol=2e-5)
