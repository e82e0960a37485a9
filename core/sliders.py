"""What each blendshape slider means to an animator: a name ("Open", "Raise"), a sign chosen so that positive is
the natural direction (the jaw opens, a brow raises, the lips part), and its share of its region's motion.

A PCA component's sign is arbitrary. Here it is measured from the component's marker displacements: for
``+1 σ`` of component ``k`` every marker of its region moves by ``σ_k · basis_k``; that displacement is scored
against the actions its region can make (:data:`ACTIONS`), each a unit pattern of marker motion:

* ``up`` / ``down`` / ``out`` / ``forward``: every marker translates along the face's up, lateral or forward
  axis (``out`` is away from the face's midline: toward the subject's left for left regions, right for right
  ones, the subject's left for the middle regions);
* ``open``: markers above the region's centre move up and those below move down (an eye or the lips part);
* ``wide``: markers left of the centre move left and those right move right (the lip corners spread);
* ``hinge``: every marker moves down and back at 45° (the chin as the jaw opens about its hinge).

The action whose pattern the displacement follows most (the cosine between the two, per marker, over the
region) names the slider; its sign makes the slider positive along the action. A component that follows no
action closely (cosine below :data:`MIN_MATCH`) keeps its sign and is called "Shape N": the panel's *Flip
Sign* is for those. Flipping a component (:func:`flip_components`) changes nothing the model does: the
weights, the basis rows and the covariances' rows and columns change sign together, so every reconstruction,
propagation and naturalness reading is the same pose.
"""

from collections.abc import Sequence

import numpy as np

__all__ = ["ACTIONS", "MIN_MATCH", "SliderMeaning", "measure", "natural_signs", "flip_components", "orient",
           "variance_shares"]

#: Actions each region can make, in order of preference when two fit equally: (name, pattern, sign).
#: A sign of -1 means the action is the pattern reversed (the jaw *opens* when its markers move *down*).
ACTIONS: dict[str, tuple[tuple[str, str, int], ...]] = {
    "forehead": (("Raise", "up", 1), ("Out", "out", 1), ("Forward", "forward", 1)),
    "left_eyebrow": (("Raise", "up", 1), ("Out", "out", 1), ("Forward", "forward", 1)),
    "right_eyebrow": (("Raise", "up", 1), ("Out", "out", 1), ("Forward", "forward", 1)),
    "left_eye": (("Open", "open", 1), ("Raise", "up", 1), ("Out", "out", 1), ("Forward", "forward", 1)),
    "right_eye": (("Open", "open", 1), ("Raise", "up", 1), ("Out", "out", 1), ("Forward", "forward", 1)),
    "left_cheek": (("Raise", "up", 1), ("Out", "out", 1), ("Puff", "forward", 1)),
    "right_cheek": (("Raise", "up", 1), ("Out", "out", 1), ("Puff", "forward", 1)),
    "upper_lip": (("Raise", "up", 1), ("Wide", "wide", 1), ("Left", "out", 1), ("Forward", "forward", 1)),
    "lower_lip": (("Lower", "up", -1), ("Wide", "wide", 1), ("Left", "out", 1), ("Forward", "forward", 1)),
    "jaw": (("Open", "hinge", 1), ("Left", "out", 1), ("Forward", "forward", 1)),
}
#: Generic actions for a region not listed above.
DEFAULT_ACTIONS = (("Raise", "up", 1), ("Out", "out", 1), ("Forward", "forward", 1))
#: The cosine below which a component follows no action: its sign stays, and it is called "Shape N".
MIN_MATCH = 0.5
#: How much less an earlier-listed action may match and still name the slider (so a blink that is as much
#: "Open" as "Raise" is "Open" on both eyes).
PREFERENCE = 0.1


class SliderMeaning:
    """Per component: ``label`` ("Open", "Raise 2", "Shape 3"), ``action`` (the pattern it follows, or ""),
    ``match`` (the cosine, 0-1) and ``sign`` (+1, or -1 if the stored sign runs against the action)."""

    def __init__(self, labels, actions, matches, signs):
        self.labels = list(labels)
        self.actions = list(actions)
        self.matches = np.asarray(matches, dtype=float)
        self.signs = np.asarray(signs, dtype=float)


def _side(region: str) -> float:
    return 1.0 if region.startswith("left") else -1.0 if region.startswith("right") else 1.0


def _patterns(points: np.ndarray, region: str, up, left, forward) -> dict[str, np.ndarray]:
    """Unit (per-marker) motion patterns of ``region``'s markers at rest positions ``points`` (M, 3)."""
    centre = points.mean(axis=0)
    height = (points - centre) @ up
    across = (points - centre) @ left
    ones = np.ones(len(points))
    patterns = {
        "up": ones[:, None] * up,
        "out": ones[:, None] * left * _side(region),
        "forward": ones[:, None] * forward,
        "open": np.sign(height)[:, None] * up,
        "wide": np.sign(across)[:, None] * left,
        # The jaw hinges behind and above the chin: opening moves the chin down and back.
        "hinge": ones[:, None] * (-(up + forward) / np.sqrt(2.0)),
    }
    return patterns


def _cosine(a: np.ndarray, b: np.ndarray) -> float:
    norm = np.linalg.norm(a) * np.linalg.norm(b)
    return float((a * b).sum() / norm) if norm > 0 else 0.0


def measure(model, up=(0.0, 0.0, 1.0), forward=(0.0, -1.0, 0.0), left=None) -> SliderMeaning:
    """What each of ``model``'s components does, the face's axes being ``up``, ``forward`` (toward the viewer)
    and ``left`` (the subject's left; default ``up × forward``: +X for Blender's Z up and -Y forward)."""
    up = np.asarray(up, dtype=float) / np.linalg.norm(up)
    forward = np.asarray(forward, dtype=float) / np.linalg.norm(forward)
    left = np.cross(up, forward) if left is None else np.asarray(left, dtype=float) / np.linalg.norm(left)
    mean = model.mean.reshape(-1, 3)
    labels, actions, matches, signs = [], [], [], []
    for region in model.region_names:
        columns = model.region_columns[region]
        markers = columns[::3] // 3
        points = mean[markers]
        patterns = _patterns(points, region, up, left, forward)
        used: dict[str, int] = {}
        shapes = 0
        for k in model.region_components[region]:
            motion = model.basis[k, columns].reshape(-1, 3)
            scores = [(name, direction * _cosine(motion, patterns[pattern]))
                      for name, pattern, direction in ACTIONS.get(region, DEFAULT_ACTIONS)]
            top = max(abs(score) for _, score in scores)
            # The first listed action within PREFERENCE of the best: mirrored regions get the same names.
            name, score = next((n, s) for n, s in scores if abs(s) >= top - PREFERENCE)
            if abs(score) < MIN_MATCH:
                shapes += 1
                labels.append(f"Shape {shapes}")
                actions.append("")
                signs.append(1.0)
            else:
                used[name] = used.get(name, 0) + 1
                labels.append(name if used[name] == 1 else f"{name} {used[name]}")
                actions.append(name)
                signs.append(1.0 if score > 0 else -1.0)
            matches.append(abs(score))
    return SliderMeaning(labels, actions, matches, signs)


def natural_signs(model, up=(0.0, 0.0, 1.0), forward=(0.0, -1.0, 0.0)) -> np.ndarray:
    """(K,) +1 or -1: multiply component k by it and its slider is positive in the natural direction."""
    return measure(model, up, forward).signs


def flip_components(model, columns: Sequence[int]) -> None:
    """Reverse the sign of components ``columns`` of ``model`` in place: basis rows, the weight covariances'
    (poses, changes, noise) rows and columns, and the mean weights if the model keeps them. Weights of the
    flipped components must be negated with them (the pose ``mean + weights @ basis`` is unchanged)."""
    columns = np.asarray(columns, dtype=int)
    if columns.size == 0:
        return
    sign = np.ones(len(model.names))
    sign[columns] = -1.0
    model.basis = model.basis * sign[:, None]
    for name in ("weight_covariance", "weight_change_covariance", "weight_noise_covariance"):
        matrix = getattr(model, name, None)
        if matrix is not None:
            setattr(model, name, matrix * np.outer(sign, sign))
    mean_weights = getattr(model, "mean_weights", None)
    if mean_weights is not None:
        model.mean_weights = mean_weights * sign
    model._operator_cache = {}


def orient(model, up=(0.0, 0.0, 1.0), forward=(0.0, -1.0, 0.0)) -> np.ndarray:
    """Flip ``model``'s components whose sign runs against their natural direction (in place); returns the
    indices flipped."""
    flipped = np.flatnonzero(natural_signs(model, up, forward) < 0)
    flip_components(model, flipped)
    return flipped


def variance_shares(model) -> np.ndarray:
    """(K,) each component's share (0-1) of its region's total motion (variance) in the training take."""
    shares = np.zeros(len(model.names))
    for region in model.region_names:
        columns = model.region_components[region]
        retained = float(model.variance_retained.get(region, 1.0)) or 1.0
        total = model.explained_variance[columns].sum() / retained
        if total > 0:
            shares[columns] = model.explained_variance[columns] / total
    return shares
