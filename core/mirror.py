"""Mirror an edit of one side of the face onto the other, through the markers (the two regions' PCAs differ,
so their weights cannot be copied).

An edit of the source region is a marker displacement per frame (``Δweights @ basis``). It is reflected in the
plane halfway between the two regions along the face's lateral axis, carried to the target region's markers
(each takes the displacement of the reflected source marker nearest to it at rest) and projected onto the target
region's blendshapes (least squares: the basis rows are orthonormal). What the target's blendshapes cannot show
is left out; :attr:`MirroredEdit.lost` says how much (mm).
"""

from dataclasses import dataclass

import numpy as np

__all__ = ["MIRROR_PAIRS", "mirror_region", "MirroredEdit", "mirror_edit"]

#: Each sided region and its mirror.
MIRROR_PAIRS = {"left_eyebrow": "right_eyebrow", "left_eye": "right_eye", "left_cheek": "right_cheek"}
MIRROR_PAIRS.update({right: left for left, right in list(MIRROR_PAIRS.items())})


def mirror_region(region: str) -> str | None:
    """'left_eye' -> 'right_eye'; None for a region in the middle of the face."""
    return MIRROR_PAIRS.get(region)


@dataclass
class MirroredEdit:
    """``delta`` (F, k) change of the target region's weights; ``displacement`` (F, Mt, 3) the mirrored marker
    motion it aims at; ``lost`` the largest distance (m) between that and what ``delta`` shows."""

    target: str
    columns: np.ndarray
    delta: np.ndarray
    displacement: np.ndarray
    lost: float


def _lateral(up, forward) -> np.ndarray:
    up = np.asarray(up, dtype=float) / np.linalg.norm(up)
    forward = np.asarray(forward, dtype=float) / np.linalg.norm(forward)
    left = np.cross(up, forward)
    return left / np.linalg.norm(left)


def mirror_edit(model, delta_weights, source: str, up=(0.0, 0.0, 1.0), forward=(0.0, -1.0, 0.0),
                target: str | None = None) -> MirroredEdit:
    """The target region's weight change mirroring ``delta_weights`` ((F, K) or (F, k_source): the change of
    the ``source`` region's weights) across the face's midline."""
    target = target or mirror_region(source)
    if target is None:
        raise ValueError(f"{source} is in the middle of the face: it has no mirror region")
    for region in (source, target):
        if region not in model.region_components:
            raise ValueError(f"the model has no {region} region")
    delta = np.atleast_2d(np.asarray(delta_weights, dtype=np.float64))
    src_rows, tgt_rows = model.region_components[source], model.region_components[target]
    if delta.shape[1] == len(model.names):
        delta = delta[:, src_rows]
    if delta.shape[1] != src_rows.size:
        raise ValueError(f"a {source} edit has {src_rows.size} weights per frame, got {delta.shape[1]}")
    src_cols, tgt_cols = model.region_columns[source], model.region_columns[target]
    normal = _lateral(up, forward)
    rest = model.mean.reshape(-1, 3)
    src_rest, tgt_rest = rest[src_cols[::3] // 3], rest[tgt_cols[::3] // 3]
    plane = 0.5 * (src_rest.mean(axis=0) + tgt_rest.mean(axis=0)) @ normal
    reflected = src_rest - 2.0 * ((src_rest @ normal) - plane)[:, None] * normal
    nearest = np.argmin(((tgt_rest[:, None, :] - reflected[None]) ** 2).sum(axis=2), axis=1)
    moved = (delta @ model.basis[np.ix_(src_rows, src_cols)]).reshape(len(delta), -1, 3)
    moved = moved - 2.0 * (moved @ normal)[..., None] * normal
    displacement = moved[:, nearest]
    target_basis = model.basis[np.ix_(tgt_rows, tgt_cols)]
    target_delta = displacement.reshape(len(delta), -1) @ target_basis.T
    shown = (target_delta @ target_basis).reshape(displacement.shape)
    lost = float(np.linalg.norm(shown - displacement, axis=2).max(initial=0.0))
    return MirroredEdit(target=target, columns=tgt_rows, delta=target_delta, displacement=displacement, lost=lost)
