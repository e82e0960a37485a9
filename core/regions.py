"""Face regions and the hierarchy that propagation walks.

A hierarchy maps each internal node to its children; leaves are region names. The default is the one of Li &
Deng (2008): whole_face → upper_face (forehead, eyebrows, eyes), lower_face (cheeks, lips, jaw).
"""

from __future__ import annotations

import re
from typing import Mapping, Sequence

REGION_NAMES = (
    "forehead", "left_eyebrow", "right_eyebrow", "left_eye", "right_eye",
    "left_cheek", "right_cheek", "upper_lip", "lower_lip", "jaw",
)
UPPER_FACE = REGION_NAMES[:5]
LOWER_FACE = REGION_NAMES[5:]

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

    def to_dict(self) -> dict[str, tuple[str, ...]]:
        return dict(self.children)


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


# Markers that move with the skull, not with expressions: good references for head stabilisation.
_REFERENCE_PATTERNS = (r"nose", r"bridge", r"nasion", r"eyebrow_?center", r"glabella", r"head_?(top|ref)",
                       r"forehead", r"^ref", r"temple")


def guess_reference_markers(labels: Sequence[str]) -> list[str]:
    """Labels whose names suggest a rigid skull point (nose bridge and tip, forehead, temples), in label order.

    Noses and the brow centre come first in priority; forehead markers are added too, as the AnimFace README
    recommends, since three or more well spread points make the rigid fit well posed.
    """
    picked = []
    for label in labels:
        key = label.lower()
        if any(re.search(pattern, key) for pattern in _REFERENCE_PATTERNS):
            picked.append(label)
    return picked
