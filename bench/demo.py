"""`make demo`: the main job on the embedded demo face, end to end, with what happened printed.

Generate the demo take → remove head motion → fit the 30 orthogonal blendshapes → project → open the jaw on a
stretch of frames and propagate with every method → keep residuals → write the edited take as C3D, TRC and CSV
into ``build/demo/``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from bench.common import REPO_ROOT

import core
from core.model import OrthoBlendshapeModel
from core.propagate import DEFAULT_METHOD, METHODS

OUT = REPO_ROOT / "build" / "demo"


def main():
    OUT.mkdir(parents=True, exist_ok=True)
    take = core.synth.demo_take()
    print(f"demo take: {take.n_frames} frames at {take.rate:g} Hz, {take.n_markers} markers, "
          f"{len(take.regions)} regions")
    reference = [take.labels.index(label) for label in take.reference_labels]
    rigid = core.stabilize.remove_rigid_motion(take.positions, reference)
    print(f"head motion removed with {len(reference)} reference markers; invalid frames: {rigid.invalid_frames.size}")

    model = OrthoBlendshapeModel.fit(rigid.positions, take.labels, take.regions)
    model.save(OUT / "demo_model.npz")
    print(f"model: {len(model.names)} blendshapes; variance retained per region: "
          + ", ".join(f"{r} {model.variance_retained[r]:.3f}" for r in model.region_names))
    weights = model.project(rigid.positions)

    # The animator opens the jaw by two standard deviations over one second and locks the forehead.
    edited = weights.copy()
    frames = slice(int(5 * take.rate), int(6 * take.rate))
    jaw = model.region_components["jaw"]
    edited[frames, jaw[0]] += 2.0 * model.standard_deviations[jaw[0]]
    for method in METHODS:
        result = model.propagate(weights, edited, locked=["forehead"], method=method)
        moved = model.apply_edit(rigid.positions, weights, result)
        displacement = np.linalg.norm(moved - rigid.positions, axis=-1)[frames] * 1e3
        per_region = {r: displacement[:, [take.labels.index(m) for m in take.regions[r]]].max()
                      for r in ("jaw", "lower_lip", "upper_lip", "left_cheek", "forehead")}
        print(f"  {method:>12}: max marker motion (mm) " + ", ".join(f"{r} {v:.2f}" for r, v in per_region.items()))
    result = model.propagate(weights, edited, locked=["forehead"])
    edited_world = core.stabilize.apply_rigid_motion(model.apply_edit(rigid.positions, weights, result),
                                                     rigid.rotations, rigid.translations)
    unedited_world = core.stabilize.apply_rigid_motion(
        model.apply_edit(rigid.positions, weights, weights), rigid.rotations, rigid.translations)
    print(f"round trip of unedited weights (residuals kept): max error "
          f"{np.abs(unedited_world - take.positions).max():.2e} m")
    edited_take = core.mocap.Take(labels=take.labels, positions=edited_world, rate=take.rate,
                                  first_frame=take.first_frame, source_path="demo (edited)")
    for suffix in (".c3d", ".trc", ".csv"):
        path = OUT / f"demo_edited{suffix}"
        core.mocap.write(edited_take, path)
        back = core.mocap.read(path)
        print(f"wrote {path.relative_to(REPO_ROOT)} ({back.n_frames} frames, max round-trip error "
              f"{np.nanmax(np.abs(back.positions - edited_world)):.1e} m)")
    print(f"default propagation method: {DEFAULT_METHOD}")


if __name__ == "__main__":
    main()
