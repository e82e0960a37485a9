"""Face regions and the hierarchy that propagation walks.

A hierarchy maps each internal node to its children; leaves are region names. The default is the one of Li &
Deng (2008): whole_face → upper_face (forehead, eyebrows, eyes), lower_face (cheeks, lips, jaw).
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence

REGION_NAMES = (
    "forehead", "left_eyebrow", "right_eyebrow", "left_eye", "right_eye",
    "left_cheek", "right_cheek", "upper_lip", "lower_lip", "jaw",
)
UPPER_FACE = REGION_NAMES[:5]
LOWER_FACE = REGION_NAMES[5:]

#: Each region's colour (RGBA): its markers' object colour and the swatch beside its sliders.
REGION_COLORS = {
    "forehead": (0.95, 0.85, 0.25, 1.0),
    "left_eyebrow": (0.95, 0.55, 0.10, 1.0),
    "right_eyebrow": (0.80, 0.35, 0.05, 1.0),
    "left_eye": (0.25, 0.65, 1.00, 1.0),
    "right_eye": (0.10, 0.35, 0.90, 1.0),
    "left_cheek": (0.45, 0.90, 0.35, 1.0),
    "right_cheek": (0.15, 0.65, 0.20, 1.0),
    "upper_lip": (1.00, 0.35, 0.55, 1.0),
    "lower_lip": (0.80, 0.10, 0.30, 1.0),
    "jaw": (0.65, 0.40, 0.95, 1.0),
}
UNASSIGNED_COLOR = (0.6, 0.6, 0.6, 1.0)

DEFAULT_HIERARCHY: dict[str, tuple[str, ...]] = {
    "whole_face": ("upper_face", "lower_face"),
    "upper_face": UPPER_FACE,
    "lower_face": LOWER_FACE,
}


class Hierarchy:
    """A validated tree over region names: one root, every region a leaf exactly once.

    ``order`` lists every node breadth-first from the root, children in the order given; it is the one order
    all traversals use, so they are reproducible.
    """

    def __init__(self, children: Mapping[str, Sequence[str]], regions: Sequence[str]):
        self.children = {node: tuple(kids) for node, kids in children.items()}
        regions = tuple(regions)
        self.parent: dict[str, str] = {}
        for node, kids in self.children.items():
            if not kids:
                raise ValueError(f"hierarchy node {node!r} has no children")
            for kid in kids:
                if kid in self.parent:
                    raise ValueError(f"hierarchy node {kid!r} has two parents: "
                                     f"{self.parent[kid]!r} and {node!r}")
                self.parent[kid] = node
        roots = [node for node in self.children if node not in self.parent]
        if len(roots) != 1:
            raise ValueError(f"hierarchy must have exactly one root, found {roots}")
        self.root = roots[0]
        self.order: list[str] = []
        frontier = [self.root]
        while frontier:
            self.order.extend(frontier)
            frontier = [kid for node in frontier for kid in self.children.get(node, ())]
        if len(set(self.order)) != len(self.order):
            raise ValueError("hierarchy has a cycle")
        self.leaves = tuple(node for node in self.order if node not in self.children)
        missing = [r for r in regions if r not in self.leaves]
        if missing:
            raise ValueError(f"regions not in the hierarchy: {missing}")
        unknown = [leaf for leaf in self.leaves if leaf not in regions]
        if unknown:
            raise ValueError(f"hierarchy leaves that are not regions: {unknown}")
        self.internal = tuple(node for node in self.order if node in self.children)
        self.depth = {self.root: 0}
        for node in self.order[1:]:
            self.depth[node] = self.depth[self.parent[node]] + 1

    def leaves_under(self, node: str) -> tuple[str, ...]:
        """Leaf regions below ``node``, in ``order``."""
        if node not in self.children:
            return (node,)
        return tuple(leaf for kid in self.children[node] for leaf in self.leaves_under(kid))

    def ancestors(self, node: str) -> list[str]:
        """Parents of ``node`` up to the root, nearest first."""
        chain = []
        while node in self.parent:
            node = self.parent[node]
            chain.append(node)
        return chain


def default_hierarchy_for(regions: Sequence[str]) -> dict[str, tuple[str, ...]]:
    """The default hierarchy pruned to ``regions`` (a face without forehead markers still has its halves), or a
    flat one (whole_face over all regions) when some region is not one of the default 10."""
    present = set(regions)
    if not present <= set(REGION_NAMES):
        return {"whole_face": tuple(regions)}
    pruned: dict[str, tuple[str, ...]] = {}

    def keep(node: str) -> bool:
        if node not in DEFAULT_HIERARCHY:
            return node in present
        kids = tuple(kid for kid in DEFAULT_HIERARCHY[node] if keep(kid))
        if kids:
            pruned[node] = kids
        return bool(kids)

    keep("whole_face")
    return {node: pruned[node] for node in DEFAULT_HIERARCHY if node in pruned}


# ==========================================================================================================
# Automatic region assignment: name heuristics first, then geometry in a frontal face frame.
# (Section owned by the model/regions operators; pure numpy, no bpy.)

import numpy as _np  # noqa: E402  (kept local to this section)

_LIP_LOWER = ("lower", "down", "bottom", "btm", "inferior")
_LIP_UPPER = ("upper", "up", "top", "superior")
_LIP_CORNER = ("corner", "end", "commissure")
_SIDE_ROOTS = ("eyebrow", "brow", "eyelid", "eye", "lid", "cheek")
_REFERENCE_NAME = re.compile(r"nose|bridge|nasion|glabella|temple|skull|headtop|headband|helmet|^ref|brow_?cent|"
                             r"between_?brow|ear(lobe|tragus)?$")


def _tokens(label: str) -> list[str]:
    """'Leyebrow_M' -> ['leyebrow', 'm']; 'LBrow01' -> ['l', 'brow', '01']; 'Mouth_UpL1' -> [..., 'up', 'l', '1']."""
    return [t.lower() for t in re.findall(r"[A-Z]+(?=[A-Z][a-z])|[A-Z]?[a-z]+|[A-Z]+|\d+", label)]


def _name_side(label: str, tokens: list[str]) -> str | None:
    """'left' / 'right' from a label, or None when the name does not say (or says both)."""
    found = set()
    for t in tokens:
        if t in ("l", "left", "lft", "lt"):
            found.add("left")
        elif t in ("r", "right", "rgt", "rt"):
            found.add("right")
        elif t.startswith("left"):
            found.add("left")
        elif t.startswith("right"):
            found.add("right")
        elif len(t) > 1 and t[0] in "lr" and any(t[1:].startswith(root) for root in _SIDE_ROOTS):
            found.add("left" if t[0] == "l" else "right")
    return found.pop() if len(found) == 1 else None


def name_hint(label: str) -> dict:
    """What a marker's name says: ``{"reference": bool, "family": 'forehead'|'eyebrow'|'eye'|'cheek'|'lip'|
    'jaw'|None, "side": 'left'|'right'|None, "part": 'upper'|'lower'|None, "region": full region or None}``."""
    tokens = _tokens(label)
    flat = re.sub(r"[^a-z0-9]", "", label.lower())
    snake = "_".join(tokens)
    hint = {"reference": False, "family": None, "side": None, "part": None, "region": None}
    if _REFERENCE_NAME.search(flat) or _REFERENCE_NAME.search(snake):
        hint["reference"] = True
        return hint
    if "forehead" in flat or "fronta" in flat:
        family = "forehead"
    elif "brow" in flat:
        family = "eyebrow"
    elif "eye" in flat or "lid" in flat or "lash" in flat:
        family = "eye"
    elif "cheek" in flat or "zygo" in flat:
        family = "cheek"
    elif "lip" in flat or "mouth" in flat or "oris" in flat:
        family = "lip"
    elif "jaw" in flat or "chin" in flat or "mandib" in flat or "mentum" in flat:
        family = "jaw"
    else:
        return hint
    hint["family"] = family
    if family in ("eyebrow", "eye", "cheek"):
        hint["side"] = _name_side(label, tokens)
        if hint["side"]:
            hint["region"] = f"{hint['side']}_{family}"
    elif family == "lip":
        words = set(tokens)
        if any(w in flat for w in _LIP_LOWER[:3]) or words & set(_LIP_LOWER):
            hint["part"] = "lower"
        elif any(w in flat for w in ("upper", "top")) or words & set(_LIP_UPPER):
            hint["part"] = "upper"
        elif any(w in flat for w in _LIP_CORNER):
            hint["part"] = "upper"      # mouth corners belong to the upper lip (the AnimFace region map)
        if hint["part"]:
            hint["region"] = f"{hint['part']}_lip"
    else:
        hint["region"] = family
    return hint


def guess_reference_markers(labels: Sequence[str], modelled: Sequence[str] = ()) -> list[str]:
    """Labels good for head stabilisation, in label order: those whose names say they move with the skull (nose
    bridge and tip, temples, brow centre, ears, a headband: what auto-assignment leaves out of every region).

    Never a marker of a modelled region (``modelled`` lists the markers in regions, or pass none): stabilising to
    markers the face moves (the forehead, say) would take real facial motion out as if it were head motion. When
    fewer than 3 markers qualify, the caller must ask the user to pick reference markers.
    """
    excluded = set(modelled)
    return [label for label in labels if label not in excluded and name_hint(label)["reference"]]


class AutoAssignment:
    """Result of :func:`auto_assign`: ``regions`` label → region, ``reference`` labels (no region by design),
    ``by_geometry`` labels placed (wholly or partly) from their position, ``unplaced`` labels with a reason."""

    def __init__(self):
        self.regions: dict[str, str] = {}
        self.reference: list[str] = []
        self.by_geometry: list[str] = []
        self.unplaced: dict[str, str] = {}

    def region_map(self) -> dict[str, list[str]]:
        """region → labels (in the canonical region order, empty regions left out)."""
        out = {region: [] for region in REGION_NAMES}
        for label, region in self.regions.items():
            out.setdefault(region, []).append(label)
        return {region: labels for region, labels in out.items() if labels}


def _unit(v) -> _np.ndarray:
    v = _np.asarray(v, dtype=_np.float64)
    n = _np.linalg.norm(v)
    if not _np.isfinite(n) or n < 1e-12:
        raise ValueError(f"degenerate direction {v}")
    return v / n


def face_frame(positions, hints, up=(0.0, 1.0, 0.0), forward=(0.0, 0.0, 1.0)):
    """(left, up, forward) orthonormal axes of the face. Named markers refine the given ``up``/``forward``
    hints: up from lower-face to upper-face centroids, left from right-side to left-side centroids."""
    up, forward = _unit(up), _unit(forward)
    pts = _np.asarray(positions, dtype=_np.float64)
    ok = _np.isfinite(pts).all(axis=1)

    def centroid(pred):
        rows = [i for i, h in enumerate(hints) if ok[i] and pred(h)]
        return (pts[rows].mean(axis=0), len(rows)) if rows else (None, 0)

    upper, n_up = centroid(lambda h: h["family"] in ("forehead", "eyebrow", "eye"))
    lower, n_low = centroid(lambda h: h["family"] in ("lip", "jaw"))
    if n_up >= 2 and n_low >= 2 and _np.linalg.norm(upper - lower) > 1e-9:
        up = _unit(upper - lower)
    forward = forward - forward.dot(up) * up
    forward = _unit(forward) if _np.linalg.norm(forward) > 1e-9 else _unit(_np.cross(up, [1.0, 0, 0]))
    left = _np.cross(up, forward)
    lefts, n_l = centroid(lambda h: h["side"] == "left")
    rights, n_r = centroid(lambda h: h["side"] == "right")
    if n_l >= 2 and n_r >= 2:
        d = lefts - rights
        d = d - d.dot(up) * up
        if _np.linalg.norm(d) > 1e-9:
            left = _unit(d)
            forward = _np.cross(left, up)
    return left, up, forward


# Heights are fractions of the face's height (chin 0 .. top of forehead 1).
GEOMETRY_BANDS = {"forehead": 0.83, "eyebrow": 0.735, "eye": 0.58}
MOUTH_HEIGHT = 0.30          # where the mouth is when no lip is named
LIP_HALF_WIDTH = 0.20        # ellipse around the mouth centre holding the lips, in face heights
LIP_HALF_HEIGHT = 0.07
MIDLINE_HALF_WIDTH = 0.09    # markers this close to the midline between eyes and mouth: the nose


def auto_assign(labels, positions=None, up=(0.0, 1.0, 0.0), forward=(0.0, 0.0, 1.0)) -> AutoAssignment:
    """Assign face regions to markers: by name where the name says enough, by position otherwise.

    ``positions`` (M, 3): a rest pose (e.g. each marker's mean over the take; NaN rows allowed), in any
    coordinates whose up and forward (the direction the face looks) are roughly ``up`` and ``forward``.
    Reference-looking names (nose, bridge, temples, brow centre) get no region. In the face frame the
    geometric fallback places markers left/right by side, forehead/brows/eyes by height bands, lips by
    closeness to the mouth (upper/lower by height), jaw below the mouth and cheeks between eyes and mouth.
    """
    labels = [str(label) for label in labels]
    result = AutoAssignment()
    hints = [name_hint(label) for label in labels]
    pts = None if positions is None else _np.asarray(positions, dtype=_np.float64).reshape(len(labels), 3)
    need_geometry = []
    for i, (label, hint) in enumerate(zip(labels, hints, strict=True)):
        if hint["reference"]:
            result.reference.append(label)
        elif hint["region"]:
            result.regions[label] = hint["region"]
        else:
            need_geometry.append(i)
    if not need_geometry:
        return result
    if pts is None:
        for i in need_geometry:
            result.unplaced[labels[i]] = "its name names no region and no positions were given"
        return result
    ok = _np.isfinite(pts).all(axis=1)
    face = [i for i in range(len(labels)) if ok[i] and not hints[i]["reference"]]
    if len(face) < 3:
        for i in need_geometry:
            result.unplaced[labels[i]] = "too few markers with positions to find the face"
        return result
    try:
        left, upv, fwd = face_frame(pts, hints, up, forward)
    except ValueError as error:
        for i in need_geometry:
            result.unplaced[labels[i]] = f"no face frame ({error})"
        return result
    centre = pts[face].mean(axis=0)
    local = (pts - centre) @ _np.stack([left, upv, fwd], axis=1)
    x, y = local[:, 0], local[:, 1]
    y_min, y_max = y[face].min(), y[face].max()
    height = y_max - y_min
    if height <= 1e-9:
        for i in need_geometry:
            result.unplaced[labels[i]] = "the markers have no height in the face frame"
        return result
    x0 = 0.5 * (x[face].min() + x[face].max())
    lips = [i for i in face if hints[i]["family"] == "lip"]
    if lips:
        mouth_x, mouth_y = x[lips].mean(), y[lips].mean()
    else:
        mouth_x, mouth_y = x0, y_min + MOUTH_HEIGHT * height
    # Lip markers whose name gives no upper/lower: split them where their heights have the widest gap.
    lip_y = [y[i] for i in face if hints[i]["family"] == "lip" and hints[i]["part"] is None] + [
        y[i] for i in need_geometry if ok[i] and hints[i]["family"] is None and
        (((x[i] - mouth_x) / (LIP_HALF_WIDTH * height)) ** 2
         + ((y[i] - mouth_y) / (LIP_HALF_HEIGHT * height)) ** 2) <= 1.0]
    lip_split = mouth_y
    if len(lip_y) >= 4:
        ys = _np.sort(lip_y)
        inner = slice(1, len(ys) - 1)             # never split off a single extreme marker
        gaps = _np.diff(ys)[inner]
        if gaps.size:
            g = int(_np.argmax(gaps)) + 1
            lip_split = 0.5 * (ys[g] + ys[g + 1])
    for i in need_geometry:
        label, hint = labels[i], hints[i]
        if not ok[i]:
            result.unplaced[label] = "its name names no region and it has no position"
            continue
        h = (y[i] - y_min) / height
        dx = (x[i] - x0) / height
        side = hint["side"] or ("left" if x[i] >= x0 else "right")
        family = hint["family"]
        if family is None:
            in_lips = (((x[i] - mouth_x) / (LIP_HALF_WIDTH * height)) ** 2
                       + ((y[i] - mouth_y) / (LIP_HALF_HEIGHT * height)) ** 2) <= 1.0
            if in_lips:
                family = "lip"
            elif y[i] < mouth_y:
                family = "jaw"
            elif h >= GEOMETRY_BANDS["forehead"]:
                family = "forehead"
            elif h >= GEOMETRY_BANDS["eyebrow"]:
                family = "eyebrow"
            elif abs(dx) < MIDLINE_HALF_WIDTH:
                result.unplaced[label] = "on the midline between the eyes and the mouth (nose?)"
                continue
            elif h >= GEOMETRY_BANDS["eye"]:
                family = "eye"
            else:
                family = "cheek"
        if family == "lip":
            part = hint["part"] or ("upper" if y[i] >= lip_split else "lower")
            region = f"{part}_lip"
        elif family in ("eyebrow", "eye", "cheek"):
            region = f"{side}_{family}"
        else:
            region = family
        result.regions[label] = region
        result.by_geometry.append(label)
    return result
