"""Constrained propagation: when the animator changes some regions' weights, move the rest of the face to match.

Three methods, all linear in the edit, so each (edited regions, locked regions, method) pattern compiles once into
a small matrix ``T`` (edited components × K) and a batch of frames costs one matrix product:

``"hierarchical"`` — Li & Deng (2008) Figure 7, after Zhang et al. (2003). Start at the edited leaf, go up to the
    root, then down breadth-first, visiting each node once (:func:`visit_order`). At each node the node's part of
    the marker change δV is orthogonally projected onto the node's retained components. Locked leaves are not
    processed and locked markers are never updated at parent nodes. Projection also rewrites the edited markers,
    so the animator's edit shrinks.
``"pinned"`` — the same traversal, but a node that holds known coordinates (edited and locked markers) solves
    for its component coefficients on those coordinates only and updates only the other markers; a node with
    none projects like ``"hierarchical"``. The edit stays exact. The solve is regularised least squares (MAP
    under a Gaussian prior on the node's coefficients, their variances those of the training take's
    changes, :data:`PINNED_RIDGE`): plain least squares on a few known markers is
    ill-conditioned, and a 1σ brow edit moved a free weight by 138σ on a real take.
``"conditional"`` — the Gaussian conditional expectation of the free regions' weight change given the edited
    regions' change and no change of the locked ones. The Gaussian is that of the training take's weight changes
    over :data:`core.model.CHANGE_SPAN_S` with the capture noise's share removed (ridge-regularised; a one-frame
    change at 60-120 Hz is mostly marker jitter): an edit is a change, and how regions change together is what predicts
    it (the static pose covariance also holds slow drifts between expressions, and predicts held-out edits
    worse). Statistically optimal for Gaussian motion, and the default: it predicts best on held-out real takes
    (README, benchmark).

Every method is then gain-limited (:func:`limit_gain`): a 1σ edit of one weight moves no free weight by more
than :data:`MAX_GAIN` σ, whatever the take. On the AnimFace takes the regularised methods stay well inside it
(worst 2.3σ, conditional on a stabilised take), so the limit is a guarantee, not the method.

Several edited regions are handled together: a frame's edited set is the regions whose weights differ there,
and frames are grouped by that set. For ``"hierarchical"`` and ``"pinned"`` the up phase visits all edited
leaves first (in hierarchy order), then their ancestors level by level, deepest first.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from .edits import EDIT_TOLERANCE, changed_weights

METHODS = ("hierarchical", "pinned", "conditional")
DEFAULT_METHOD = "conditional"
# Ridge added to the known-weights covariance, relative to its mean variance: keeps the solve well posed when
# regions are strongly correlated, and shrinks toward "no propagation" where the data says little.
CONDITIONAL_RIDGE = 0.1
# Tikhonov weight of "pinned"'s node solves, relative to the mean prior variance of the known coordinates: the
# noise we allow on the pinned coordinates is as large as their typical motion. Chosen on the quality protocol
# (README); 0.3-3 are within 2 points, 0.01 lets a brow edit move a cheek by 2.5σ.
PINNED_RIDGE = 1.0
# Largest change of a free weight, in its σ, per σ of edit of one weight. A single-predictor regression of
# standardised variables has a gain of at most 1 (a correlation); past 3 the solve is extrapolating from
# collinear constraints, far outside what the training motion supports, and the face flings.
MAX_GAIN = 3.0


def visit_order(hierarchy, edited: Iterable[str], locked: Iterable[str] = ()) -> list[str]:
    """Nodes in the order Figure 7 processes them: edited leaves and their ancestors deepest first (up), then
    every other node breadth-first from the root (down). Each node once; locked leaves never."""
    edited, locked = list(edited), set(locked)
    rank = {node: i for i, node in enumerate(hierarchy.order)}
    upward = set(edited)
    for leaf in edited:
        upward.update(hierarchy.ancestors(leaf))
    order = sorted(upward, key=lambda node: (-hierarchy.depth[node], rank[node]))
    seen = set(order)
    order += [node for node in hierarchy.order if node not in seen and node not in locked]
    return order


def _node_basis(model, node: str) -> np.ndarray:
    """(k, D) orthonormal rows of a node's subspace, zero outside its markers."""
    if node in model.node_bases:
        return model.node_bases[node]
    return model.basis[model.region_components[node]]


def _node_prior_variances(model, node_basis: np.ndarray) -> np.ndarray:
    """Variance of each node coefficient in the training take's changes (``weight_change_covariance``), as the model
    sees them (the node's components mapped onto the 30 weights): the prior of the pinned solve."""
    mapped = node_basis @ model.basis.T                                  # (k, K)
    return np.einsum("jk,kl,jl->j", mapped, model.weight_change_covariance, mapped, optimize=True)


def _pinned_coefficients(model, node_basis: np.ndarray, known: np.ndarray, delta_known: np.ndarray) -> np.ndarray:
    """(k, n) MAP coefficients of a node given its known coordinates' change ``delta_known`` (n, known).

    Minimises |A c − δ|² + ρ cᵀ P⁻¹ c with A the node basis on the known coordinates and P its prior
    variances: c = P Aᵀ (A P Aᵀ + ρ I)⁻¹ δ, so a component the data says little about is not amplified.
    """
    prior = _node_prior_variances(model, node_basis)
    design = node_basis[:, known].T                                     # (known, k)
    gram = (design * prior) @ design.T
    ridge = PINNED_RIDGE * np.trace(gram) / gram.shape[0]
    if ridge <= 0:                                       # nothing ever moved there: nothing to propagate
        return np.zeros((node_basis.shape[0], delta_known.shape[0]))
    solved = np.linalg.solve(gram + ridge * np.eye(gram.shape[0]), delta_known.T)
    return prior[:, None] * (design.T @ solved)


def _traversal_operator(model, edited: tuple, locked: tuple, pinned: bool) -> np.ndarray:
    """Run the traversal on the unit edits of every edited component at once (rows of ``delta``)."""
    n_dims = model.basis.shape[1]
    edited_rows = np.concatenate([model.region_components[r] for r in edited])
    delta = model.basis[edited_rows].copy()            # marker change of a unit step in each edited weight
    is_edited = np.zeros(n_dims, bool)
    is_locked = np.zeros(n_dims, bool)
    for region in edited:
        is_edited[model.region_columns[region]] = True
    for region in locked:
        is_locked[model.region_columns[region]] = True
    for node in visit_order(model.hierarchy, edited, locked):
        basis = _node_basis(model, node)
        in_node = np.zeros(n_dims, bool)
        in_node[model.node_columns[node]] = True
        known = in_node & (is_edited | is_locked)
        if pinned and known.any():
            unknown = in_node & ~known
            if unknown.any():
                coefficients = _pinned_coefficients(model, basis, known, delta[:, known])
                delta[:, unknown] = coefficients.T @ basis[:, unknown]
        else:
            update = in_node & ~is_locked
            projected = (delta @ basis.T) @ basis
            delta[:, update] = projected[:, update]
    return delta @ model.basis.T


def _conditional_operator(model, edited: tuple, locked: tuple) -> np.ndarray:
    n_components = model.n_components
    edited_rows = np.concatenate([model.region_components[r] for r in edited])
    locked_rows = (np.concatenate([model.region_components[r] for r in locked]) if locked
                   else np.zeros(0, int))
    known = np.concatenate([edited_rows, locked_rows])
    free = np.setdiff1d(np.arange(n_components), known)
    covariance = model.weight_change_covariance
    known_cov = covariance[np.ix_(known, known)]
    ridge = CONDITIONAL_RIDGE * np.trace(known_cov) / max(known.size, 1)
    # E[δw_free | δw_known] = Σ_fk Σ_kk⁻¹ δw_known, with δw_locked = 0: only the edited columns matter.
    gain = np.linalg.solve(known_cov + ridge * np.eye(known.size), covariance[np.ix_(known, free)])
    operator = np.zeros((edited_rows.size, n_components))
    operator[np.arange(edited_rows.size), edited_rows] = 1.0
    operator[:, free] = gain[:edited_rows.size]
    return operator


def free_components(model, edited: Iterable[str], locked: Iterable[str]) -> np.ndarray:
    """Weight columns of the regions neither edited nor locked: the ones propagation moves."""
    taken = set(edited) | set(locked)
    rows = [model.region_components[r] for r in model.region_names if r not in taken]
    return np.concatenate(rows) if rows else np.zeros(0, int)


def gain_in_sigma(model, matrix: np.ndarray, edited_rows: np.ndarray, free: np.ndarray) -> np.ndarray:
    """(edited components, free) change of each free weight, in its σ, per σ of edit of each edited weight."""
    sigma = model.standard_deviations
    return matrix[:, free] * sigma[edited_rows, None] / sigma[free]


def limit_gain(model, matrix: np.ndarray, edited_rows: np.ndarray, free: np.ndarray,
               max_gain: float | None = None) -> np.ndarray:
    """``matrix`` with each edited weight's row of free responses scaled down (never up) so that no free weight
    moves more than ``max_gain`` σ per σ of that edit. Scaling the whole row keeps the direction of the face's
    change, only its size is capped; rows already inside are returned unchanged."""
    max_gain = MAX_GAIN if max_gain is None else max_gain
    if free.size == 0:
        return matrix
    peak = np.abs(gain_in_sigma(model, matrix, edited_rows, free)).max(axis=1)
    scale = np.where(peak > max_gain, max_gain / np.maximum(peak, 1e-300), 1.0)
    if np.all(scale == 1.0):
        return matrix
    limited = matrix.copy()
    limited[:, free] *= scale[:, None]
    return limited


def operator(model, edited: tuple, locked: tuple, method: str) -> tuple[np.ndarray, np.ndarray]:
    """The edited regions' weight columns, and the (edited components × K) matrix mapping their edit to the
    change of all weights (gain-limited, :func:`limit_gain`); built once per (edited, locked, method) pattern
    and cached on the model."""
    key = (edited, locked, method)
    cached = model._operator_cache.get(key)
    if cached is None:
        if method == "conditional":
            matrix = _conditional_operator(model, edited, locked)
        else:
            matrix = _traversal_operator(model, edited, locked, pinned=method == "pinned")
        columns = np.concatenate([model.region_components[r] for r in edited])
        matrix = limit_gain(model, matrix, columns, free_components(model, edited, locked))
        cached = model._operator_cache[key] = (columns, matrix)
    return cached


def propagate(model, weights, edited, locked=(), method: str = DEFAULT_METHOD, strength: float = 1.0,
              tolerance: float = EDIT_TOLERANCE) -> np.ndarray:
    """New weights (same shape) after the user moved some regions from ``weights`` to ``edited``.

    ``weights`` and ``edited`` are (K,) or (F, K); ``locked`` names regions that must not move. A weight is
    edited where it moved by more than ``tolerance`` σ (:func:`core.edits.changed_weights`); ``strength`` (0-1) scales
    the change propagation gives the free regions. Frames where no region changed come back unchanged (with
    any sub-tolerance residue dropped). Nothing is modified in place.
    """
    if method not in METHODS:
        raise ValueError(f"unknown propagation method {method!r}; choose one of {list(METHODS)}")
    strength = float(strength)
    if not 0.0 <= strength <= 1.0:
        raise ValueError(f"propagation strength must be in [0, 1], got {strength!r}")
    before, single = model._check_weights(weights, "weights")
    after, _ = model._check_weights(edited, "edited weights")
    if before.shape != after.shape:
        raise ValueError(f"weights {before.shape} and edited weights {after.shape} differ in shape")
    locked = {locked} if isinstance(locked, str) else set(locked)
    unknown = locked - set(model.region_names)
    if unknown:
        raise ValueError(f"unknown locked regions {sorted(unknown)}; the model's regions are {model.region_names}")
    locked = tuple(r for r in model.region_names if r in locked)

    changed = changed_weights(model, before, after, tolerance)
    region_changed = np.logical_or.reduceat(changed, model.region_starts, axis=1)      # (F, R)
    for region in locked:
        if region_changed[:, model.region_names.index(region)].any():
            raise ValueError(f"region {region!r} is both edited and locked: unlock it or undo its edit")

    result = before.copy()
    codes = region_changed @ model.region_bits
    for code in (codes if single else np.unique(codes)):
        if not code:
            continue
        edited_regions = tuple(r for i, r in enumerate(model.region_names) if code >> i & 1)
        columns, matrix = operator(model, edited_regions, locked, method)
        rows = slice(None) if single else np.flatnonzero(codes == code)
        cells = (rows, columns) if single else (rows[:, None], columns)
        edit = after[cells] - before[cells]
        change = edit @ matrix
        if strength != 1.0:
            change[:, free_components(model, edited_regions, locked)] *= strength
        result[rows] = before[rows] + change
        if method != "hierarchical":
            result[cells] = after[cells]
    for region in locked:
        columns = model.region_components[region]
        result[:, columns] = before[:, columns]
    return result[0] if single else result
