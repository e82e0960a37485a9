"""The orthogonal blendshape model: one PCA per face region, plus the hierarchy's node PCAs for propagation.

Each retained eigenvector of a region is a blendshape, and its coefficient is that blendshape's weight::

    markers = mean + Σ_k weight_k · basis_k

Regions own disjoint markers, so the rows of ``basis`` (K, 3·Mm) are orthonormal across the whole face: there is
no blendshape interference, and projecting is one matrix product.

Marker coordinates are flattened marker-major, ``[x0, y0, z0, x1, y1, z1, …]`` in ``model_labels`` order.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from . import propagate as _propagate
from . import storage as _storage
from .labels import unique_labels
from .regions import REGION_NAMES, Hierarchy, default_hierarchy_for

FORMAT_VERSION = _storage.FORMAT_VERSION
# Smallest σ a component may have when weights are scaled to slider values (metres).
MIN_SIGMA = 1e-12
# Frames per block when accumulating the covariance: bounds the float64 working copy to ~70 MB at 90 markers.
CHUNK_FRAMES = 32768
# Percentile of the training frames' Mahalanobis distances above which a pose counts as unnatural.
NATURALNESS_PERCENTILE = 99.9
# Frames per second assumed when ``fit`` is not told the take's rate (the AnimFace and most optical takes).
DEFAULT_RATE = 60.0
# Seconds spanned by the weight changes the propagation learns from. One frame at 60-120 Hz is mostly marker
# jitter (0.5 mm of noise cut the default's 2 s gain from 10.9% to 3.5% on the stabilised AnimFace takes), and a
# span in frames would change meaning with the rate. Chosen on the quality protocol (README, issue 18): with the
# noise floor removed, 0.1 s keeps the noise-free gains (19.5% / 11.1% at 0.5 s / 2 s against 19.4% / 10.9%
# from one frame) and 95% of them under 0.5 mm of noise; 0.25 s or several lags averaged lose 0.5 point
# noise-free; smoothed weights are as good but would smear the jumps a streaming fit only finds after its pass.
CHANGE_SPAN_S = 0.1


def component_name(region: str, index: int) -> str:
    """The shape key / blendshape name of ``region``'s ``index``-th component (from 1): ``'left_eye.2'``."""
    return f"{region}.{index}"


def component_region(name: str) -> str:
    """The region of a :func:`component_name`: ``'left_eye.2'`` -> ``'left_eye'`` (the index never holds a dot)."""
    return name.rsplit(".", 1)[0]


def markers_needed(components: int) -> int:
    """Markers a region needs to fit ``components`` PCA components (each marker gives 3 dimensions)."""
    return -(-int(components) // 3)


def too_few_markers(region_labels: Mapping[str, Sequence[str]], components: int) -> dict[str, int]:
    """The regions (with their marker counts) that have fewer than :func:`markers_needed` markers for
    ``components`` components per region, in ``region_labels`` order; empty when every region can be fitted."""
    need = markers_needed(components)
    return {region: len(labels) for region, labels in region_labels.items() if len(labels) < need}


class _ClassOrInstanceMethod:
    """``Model.fit(...)`` builds a new model; ``model.fit(...)`` refits that one (scikit-learn style)."""

    def __init__(self, function):
        self.function = function
        self.__doc__ = function.__doc__

    def __get__(self, instance, owner):
        target = instance if instance is not None else owner()

        def bound(*args, **kwargs):
            return self.function(target, *args, **kwargs)

        bound.__doc__ = self.__doc__
        return bound


def _as_frames(positions, n_labels: int, what: str) -> tuple[np.ndarray, bool]:
    """(F, M, 3) view of ``positions`` (a single (M, 3) pose becomes one frame); dtype kept to avoid copies."""
    positions = np.asarray(positions)
    single = positions.ndim == 2
    if single:
        positions = positions[None]
    if positions.ndim != 3 or positions.shape[2] != 3:
        raise ValueError(f"{what} must be (frames, markers, 3) or (markers, 3), got shape {positions.shape}")
    if positions.shape[1] != n_labels:
        raise ValueError(f"{what} hold {positions.shape[1]} markers but {n_labels} labels were given")
    if not np.issubdtype(positions.dtype, np.floating):
        positions = positions.astype(np.float64)
    return positions, single


def _marker_columns(indices: np.ndarray) -> np.ndarray:
    """Flat xyz column indices of markers ``indices``."""
    return (np.asarray(indices)[:, None] * 3 + np.arange(3)).ravel()


def _top_eigen(covariance: np.ndarray, n_components: int | None, variance_target: float | None):
    """Leading eigenpairs of a symmetric matrix, largest first, with a deterministic sign per vector."""
    values, vectors = np.linalg.eigh(covariance)
    values, vectors = np.clip(values[::-1], 0.0, None), vectors[:, ::-1]
    total = values.sum()
    if variance_target is not None:
        cumulative = np.cumsum(values) / total if total > 0 else np.ones_like(values)
        n_components = int(np.searchsorted(cumulative, variance_target - 1e-12) + 1)
        n_components = min(n_components, len(values))
    vectors = vectors[:, :n_components]
    # Largest-magnitude entry positive, so refits and other SVD implementations agree on signs.
    pivot = np.abs(vectors).argmax(axis=0)
    vectors = vectors * np.sign(vectors[pivot, np.arange(n_components)])
    retained = float(values[:n_components].sum() / total) if total > 0 else 1.0
    return values[:n_components], vectors.T, retained


class OrthoBlendshapeModel:
    """Region PCA blendshapes with hierarchical node PCAs.

    Fitted attributes:
      names              K component names ``"region.k"`` (1-based), in region order
      basis              (K, 3·Mm) orthonormal rows
      mean               (3·Mm,) mean marker vector
      model_labels       Mm modelled markers, region by region
      regions            region name → its marker labels, in fit order
      components         node name → retained component count (regions and internal nodes)
      variance_retained  node name → fraction of that node's variance its components keep
      explained_variance (K,) variance of each weight in the training take (σ² of the blendshape)
      weight_covariance  (K, K) covariance of the weights in the training take (cross-region statistics)
      weight_change_covariance (K, K) second moment of the weights' changes over ``change_lag_frames``, the
                         capture noise's share removed: how regions move together (what propagation learns)
      weight_noise_covariance (K, K) the capture noise's covariance in weights, estimated from the take (None
                         for a model stored before it existed)
      fit_rate, change_lag_frames  the training take's frames per second and the frames its changes span
                         (:data:`CHANGE_SPAN_S`); None for a model stored before they existed, whose changes are
                         frame-to-frame (``statistics_note`` says so)
      node_bases         internal node name → (k, 3·Mm) orthonormal rows, zero outside the node's markers
      hierarchy          the :class:`~core.regions.Hierarchy` over the regions
      fit_labels         the labels given to ``fit`` (the default for ``project``)
      n_frames_fit       frames used to fit
      naturalness_threshold  99.9th percentile of the training frames' :meth:`naturalness` (None if unknown)
      mean_weights       (K,) the training take's mean weights when ``mean`` is not its mean pose (a neutral
                         pose set by :func:`core.neutral.recentred`), else None (zeros)
    """

    def __init__(self):
        self.names: list[str] | None = None
        self.naturalness_threshold: float | None = None
        self.mean_weights: np.ndarray | None = None
        self.fit_rate: float | None = None
        self.change_lag_frames: int | None = None
        self.weight_noise_covariance: np.ndarray | None = None
        self._operator_cache: dict = {}

    # ----------------------------------------------------------------------------------------------- fitting
    @_ClassOrInstanceMethod
    def fit(self, positions, labels, regions: Mapping[str, Sequence[str]], leaf_components: int = 3,
            mid_components: int = 10, root_components: int = 20, leaf_variance: float | None = None,
            hierarchy: Mapping[str, Sequence[str]] | None = None, take_starts: Sequence[int] = (),
            rate: float = DEFAULT_RATE):
        """Fit the region PCAs (and node PCAs) to marker frames ``positions`` (F, M, 3) named by ``labels``.

        ``regions`` maps region name → marker labels; markers in no region are not modelled. With
        ``leaf_variance`` (e.g. 0.9), each region keeps the fewest components reaching that variance instead of
        ``leaf_components``. Internal nodes keep ``mid_components`` (the root ``root_components``), clipped to
        what the node's markers and frames can support. The covariance is accumulated in blocks of frames, so
        memory stays flat in the take's length and float32 input is never copied whole.

        Frames should be in time order, ``rate`` frames per second: how the weights change together over
        :data:`CHANGE_SPAN_S` seconds, with the capture noise's share removed (what ``"conditional"`` and
        ``"pinned"`` propagation learn from), comes from frames that far apart. ``take_starts`` lists the frames
        where a new take begins when several are concatenated, so the jump between takes is not learned as
        motion; jumps far beyond the take's usual frame-to-frame change are skipped anyway.
        """
        lag = lag_frames_for(rate)
        labels = unique_labels(labels, "fit labels")
        positions, _ = _as_frames(positions, len(labels), "fit positions")
        n_frames = positions.shape[0]
        region_labels = self._check_regions(regions, labels)
        for count, name in ((leaf_components, "leaf_components"), (mid_components, "mid_components"),
                            (root_components, "root_components")):
            if int(count) != count or count < 1:
                raise ValueError(f"{name} must be a positive integer, got {count!r}")
        if leaf_variance is not None and not 0.0 < leaf_variance <= 1.0:
            raise ValueError(f"leaf_variance must be in (0, 1], got {leaf_variance!r}")

        children = default_hierarchy_for(list(region_labels)) if hierarchy is None else hierarchy
        tree = Hierarchy(children, list(region_labels))

        model_labels = [label for members in region_labels.values() for label in members]
        index = {label: i for i, label in enumerate(labels)}
        marker_indices = np.array([index[label] for label in model_labels])
        mean, covariance = _chunked_mean_covariance(positions, marker_indices, model_labels)

        if n_frames < 2:
            raise ValueError(f"fit needs at least 2 frames, got {n_frames}")

        offsets = np.cumsum([0] + [len(m) for m in region_labels.values()])
        node_columns = {}
        for r, region in enumerate(region_labels):
            node_columns[region] = np.arange(3 * offsets[r], 3 * offsets[r + 1])
        for node in reversed(tree.order):
            if node in tree.children:
                node_columns[node] = np.concatenate([node_columns[kid] for kid in tree.children[node]])

        names, rows, variances = [], [], []
        components, retained = {}, {}
        n_dims = 3 * len(model_labels)
        for region in region_labels:
            columns = node_columns[region]
            if leaf_variance is None:
                k = int(leaf_components)
                if columns.size < k:
                    raise ValueError(
                        f"region {region!r} has {columns.size // 3} markers ({columns.size} dimensions), fewer "
                        f"dimensions than its {k} components")
            else:
                k = None
            if n_frames <= (k or 1):
                raise ValueError(f"region {region!r} needs more frames than its {k or 1} components to fit; "
                                 f"the take has {n_frames}")
            values, vectors, fraction = _top_eigen(covariance[np.ix_(columns, columns)], k, leaf_variance)
            k = len(values)
            for j in range(k):
                row = np.zeros(n_dims)
                row[columns] = vectors[j]
                rows.append(row)
                names.append(component_name(region, j + 1))
            variances.extend(values)
            components[region], retained[region] = k, fraction

        node_bases = {}
        for node in tree.internal:
            columns = node_columns[node]
            wanted = int(root_components) if node == tree.root else int(mid_components)
            k = max(1, min(wanted, columns.size, n_frames - 1))
            _, vectors, fraction = _top_eigen(covariance[np.ix_(columns, columns)], k, None)
            node_basis = np.zeros((k, n_dims))
            node_basis[:, columns] = vectors
            node_bases[node], components[node], retained[node] = node_basis, k, fraction

        self.names = names
        self.basis = np.array(rows)
        self.mean = mean
        self.model_labels = model_labels
        self.regions = region_labels
        self.components = components
        self.variance_retained = retained
        self.explained_variance = np.array(variances)
        self.weight_covariance = self.basis @ covariance @ self.basis.T
        whitening = _whitening(self.weight_covariance)
        self.weight_change_covariance, self.weight_noise_covariance, distances = _weight_change_covariance(
            positions, marker_indices, self.basis, mean, take_starts, whitening, lag)
        self.fit_rate, self.change_lag_frames = float(rate), lag
        self.node_bases = node_bases
        self.hierarchy = tree
        self.fit_labels = labels
        self.n_frames_fit = n_frames
        self.hyperparameters = {
            "leaf_components": int(leaf_components), "mid_components": int(mid_components),
            "root_components": int(root_components),
            "leaf_variance": float("nan") if leaf_variance is None else float(leaf_variance)}
        self.naturalness_threshold = float(np.percentile(distances, NATURALNESS_PERCENTILE))
        self._finish()
        return self

    @staticmethod
    def _check_regions(regions, labels) -> dict[str, list[str]]:
        if not isinstance(regions, Mapping) or not regions:
            raise ValueError("regions must be a non-empty mapping of region name → marker labels")
        known = set(labels)
        owner: dict[str, str] = {}
        checked = {}
        for region, members in regions.items():
            members = [str(m) for m in members]
            if not members:
                raise ValueError(f"region {region!r} has no markers")
            for label in members:
                if label not in known:
                    raise ValueError(f"region {region!r} names marker {label!r}, which is not in the take")
                if label in owner:
                    raise ValueError(f"marker {label!r} is in two regions: {owner[label]!r} and {region!r}")
                owner[label] = region
            checked[str(region)] = members
        if set(checked) <= set(REGION_NAMES):
            # The canonical order, so component names and weight columns line up whatever the dict order.
            checked = {region: checked[region] for region in REGION_NAMES if region in checked}
        return checked

    def _finish(self):
        """Derived lookups, rebuilt after fit and load (one source of truth: the stored arrays)."""
        self._operator_cache = {}
        self._label_index = {label: i for i, label in enumerate(self.model_labels)}
        self.region_names = list(self.regions)
        counts = [self.components[r] for r in self.region_names]
        starts = np.cumsum([0] + counts)
        self.region_components = {r: np.arange(starts[i], starts[i + 1]) for i, r in enumerate(self.region_names)}
        self.region_starts = starts[:-1]
        self.region_bits = 1 << np.arange(len(self.region_names), dtype=np.int64)   # edited-set codes
        marker_starts = np.cumsum([0] + [len(self.regions[r]) for r in self.region_names])
        self.region_columns = {r: np.arange(3 * marker_starts[i], 3 * marker_starts[i + 1])
                               for i, r in enumerate(self.region_names)}
        self.node_columns = {r: self.region_columns[r] for r in self.region_names}
        for node in reversed(self.hierarchy.order):
            if node in self.hierarchy.children:
                self.node_columns[node] = np.concatenate(
                    [self.node_columns[kid] for kid in self.hierarchy.children[node]])

    def _require_fitted(self):
        if self.names is None:
            raise ValueError("this OrthoBlendshapeModel is not fitted yet: call fit first")

    # ------------------------------------------------------------------------------------ projection and back
    @property
    def n_components(self) -> int:
        self._require_fitted()
        return len(self.names)

    @property
    def standard_deviations(self) -> np.ndarray:
        """σ of each weight in the training take (floored at ``MIN_SIGMA``, so a component that never moved
        still converts): a shape key value of 1.0 is one σ."""
        return np.maximum(np.sqrt(self.explained_variance), MIN_SIGMA)

    def weights_to_values(self, weights) -> np.ndarray:
        """Shape-key slider values of ``weights``: weight / σ. With :meth:`values_to_weights`, the one place
        the weight ↔ value scale is defined."""
        return np.asarray(weights, dtype=np.float64) / self.standard_deviations

    def values_to_weights(self, values) -> np.ndarray:
        """Weights of shape-key slider ``values``: value · σ."""
        return np.asarray(values, dtype=np.float64) * self.standard_deviations

    def marker_indices(self, labels: Sequence[str]) -> np.ndarray:
        """Indices into ``labels`` of the model's markers, in ``model_labels`` order; names what is missing."""
        position = {label: i for i, label in enumerate(labels)}
        missing = [label for label in self.model_labels if label not in position]
        if missing:
            shown = missing if len(missing) <= 12 else missing[:12] + [f"… {len(missing) - 12} more"]
            raise ValueError(f"{len(missing)} markers the model needs are missing: {shown}")
        return np.array([position[label] for label in self.model_labels])

    def project(self, positions, labels: Sequence[str] | None = None) -> np.ndarray:
        """Weights (F, K), or (K,) for one (M, 3) pose, of frames holding the markers named by ``labels``.

        ``labels`` defaults to the labels given to ``fit``; any order or superset works, since the model's
        markers are picked by name. A frame with a NaN model marker gets NaN weights.
        """
        self._require_fitted()
        labels = self.fit_labels if labels is None else unique_labels(labels, "project labels")
        positions, single = _as_frames(positions, len(labels), "project positions")
        projector, offset = self._projector(tuple(labels))
        flat = positions.reshape(positions.shape[0], -1)
        weights = np.empty((positions.shape[0], self.n_components))
        for start in range(0, len(flat), CHUNK_FRAMES):
            weights[start:start + CHUNK_FRAMES] = flat[start:start + CHUNK_FRAMES] @ projector - offset
        return weights[0] if single else weights

    def _projector(self, labels: tuple) -> tuple[np.ndarray, np.ndarray]:
        """(3·M, K) matrix reading the model's markers straight out of a frame laid out as ``labels``, and the
        mean's weights to subtract: one product per block, no gathering copy of the markers."""
        cached = self._operator_cache.get(("projector", labels))
        if cached is None:
            columns = _marker_columns(self.marker_indices(labels))
            projector = np.zeros((3 * len(labels), self.n_components))
            projector[columns] = self.basis.T
            cached = self._operator_cache[("projector", labels)] = (projector, self.basis @ self.mean)
        return cached

    def _check_weights(self, weights, what: str) -> tuple[np.ndarray, bool]:
        self._require_fitted()
        weights = np.asarray(weights, dtype=np.float64)
        single = weights.ndim == 1
        if single:
            weights = weights[None]
        if weights.ndim != 2 or weights.shape[1] != self.n_components:
            raise ValueError(f"{what} must be (frames, {self.n_components}) or ({self.n_components},), "
                             f"got shape {weights.shape}")
        return weights, single

    def reconstruct(self, weights) -> np.ndarray:
        """Marker positions (F, Mm, 3) or (Mm, 3) of ``weights``, in ``model_labels`` order."""
        weights, single = self._check_weights(weights, "weights")
        flat = self.mean + weights @ self.basis
        out = flat.reshape(weights.shape[0], -1, 3)
        return out[0] if single else out

    def residuals(self, positions, labels: Sequence[str] | None = None) -> np.ndarray:
        """Per-frame residual of the model's markers: original − reconstruction (what the 30 weights miss)."""
        labels = self.fit_labels if labels is None else labels
        frames, single = _as_frames(positions, len(labels), "positions")
        picked = frames[:, self.marker_indices(labels)]
        residual = picked - self.reconstruct(self.project(frames, labels))
        return residual[0] if single else residual

    def apply_edit(self, positions, weights_before, weights_after, labels: Sequence[str] | None = None):
        """``positions`` with the model's markers moved by reconstruct(after) − reconstruct(before).

        Each frame keeps its residual, so unedited weights give back the original exactly and an edit changes
        only what the user changed. ``positions`` may hold other markers (by ``labels``): they are untouched.
        Returns a new float64 array of ``positions``' shape.
        """
        labels = self.fit_labels if labels is None else labels
        frames, single = _as_frames(positions, len(labels), "positions")
        before, _ = self._check_weights(weights_before, "weights_before")
        after, _ = self._check_weights(weights_after, "weights_after")
        if before.shape != after.shape or before.shape[0] != frames.shape[0]:
            raise ValueError(f"apply_edit needs one weight row per frame: positions have {frames.shape[0]} "
                             f"frames, weights {before.shape[0]} and {after.shape[0]}")
        out = np.array(frames, dtype=np.float64)
        delta = ((after - before) @ self.basis).reshape(frames.shape[0], -1, 3)
        out[:, self.marker_indices(labels)] += delta
        return out[0] if single else out

    # ------------------------------------------------------------------------------------------- propagation
    def propagate(self, weights, edited, locked=(), method: str = _propagate.DEFAULT_METHOD, strength: float = 1.0,
                  tolerance: float = _propagate.EDIT_TOLERANCE) -> np.ndarray:
        """New weights after the user changed some regions' weights from ``weights`` to ``edited``.

        See :mod:`core.propagate` for the methods. Locked regions' weights come back bit-identical;
        ``"pinned"`` and ``"conditional"`` return the edited regions' weights exactly as edited. ``strength``
        (0-1) scales what the free regions receive; ``tolerance`` (σ) is the smallest change that is an edit.
        """
        return _propagate.propagate(self, weights, edited, locked, method, strength, tolerance)

    def naturalness(self, weights) -> np.ndarray:
        """Mahalanobis distance of ``weights`` ((K,) or (F, K)) under the training take's Gaussian of poses
        (mean 0, ``weight_covariance``): about √K for a typical frame, far more for a pose the face never made.
        Compare with ``naturalness_threshold``. Directions the training take never moved in are left out (a
        pseudo-inverse), so a degenerate component cannot blow the distance up."""
        frames, single = self._check_weights(weights, "weights")
        if self.mean_weights is not None:              # ``mean`` is a neutral pose, not the training mean
            frames = frames - self.mean_weights
        distance = np.linalg.norm(frames @ self.naturalness_whitening, axis=1)
        return distance[0] if single else distance

    @property
    def naturalness_whitening(self) -> np.ndarray:
        """(K, r) matrix W with :meth:`naturalness` = ``|weights @ W|`` (the curve fit bounds its error in it)."""
        self._require_fitted()
        whitening = self._operator_cache.get("whitening")
        if whitening is None:
            whitening = self._operator_cache["whitening"] = _whitening(self.weight_covariance)
        return whitening

    @property
    def statistics_note(self) -> str | None:
        """Why this model's propagation is weaker than a fresh fit's, or None: a model stored before its change
        statistics had a time span learned how weights change from one frame to the next, which capture noise
        dominates (its take is not stored, so they cannot be recomputed)."""
        if self.names is None or self.change_lag_frames is not None:
            return None
        return ("this model was built by an older version: its propagation learned from frame-to-frame changes, "
                "which marker noise swamps; rebuild the model from its take for noise-robust propagation")

    # --------------------------------------------------------------------------------------------- storage
    def to_dict(self) -> dict[str, np.ndarray]:
        """Plain arrays and strings only (no objects), for ``.npz`` files and .blend ID properties."""
        self._require_fitted()
        tree = self.hierarchy
        data = {
            "format_version": np.array(FORMAT_VERSION),
            "names": np.array(self.names, dtype=str),
            "basis": self.basis,
            "mean": self.mean,
            "model_labels": np.array(self.model_labels, dtype=str),
            "fit_labels": np.array(self.fit_labels, dtype=str),
            "region_names": np.array(self.region_names, dtype=str),
            "region_marker_counts": np.array([len(self.regions[r]) for r in self.region_names]),
            "explained_variance": self.explained_variance,
            "weight_covariance": self.weight_covariance,
            "weight_change_covariance": self.weight_change_covariance,
            "node_names": np.array(tree.order, dtype=str),
            "node_parents": np.array([tree.parent.get(n, "") for n in tree.order], dtype=str),
            "node_components": np.array([self.components[n] for n in tree.order]),
            "node_variance_retained": np.array([self.variance_retained[n] for n in tree.order]),
            "n_frames_fit": np.array(self.n_frames_fit),
            "hyperparameters": np.array([self.hyperparameters[k] for k in sorted(self.hyperparameters)]),
            "hyperparameter_names": np.array(sorted(self.hyperparameters), dtype=str),
        }
        for node, node_basis in self.node_bases.items():
            data[f"node_basis:{node}"] = node_basis
        if self.naturalness_threshold is not None:
            data["naturalness_threshold"] = np.array(self.naturalness_threshold)
        if self.mean_weights is not None:
            data["mean_weights"] = self.mean_weights
        if self.change_lag_frames is not None:
            data["fit_rate"] = np.array(self.fit_rate)
            data["change_lag_frames"] = np.array(self.change_lag_frames)
            data["weight_noise_covariance"] = self.weight_noise_covariance
        return data

    @classmethod
    def from_dict(cls, data: Mapping[str, np.ndarray]) -> "OrthoBlendshapeModel":
        """The model stored by :meth:`to_dict`. Every invariant is checked first (:mod:`core.storage`): a damaged
        or hostile dict raises ``ValueError`` naming the problem, never a model that misbehaves."""
        data = _storage.checked_model_arrays(data)
        try:
            version = int(np.asarray(data["format_version"]))
            if version != FORMAT_VERSION:
                raise ValueError(f"model format version {version} is not supported (expected {FORMAT_VERSION})")
            model = cls()
            strings = lambda key: [str(s) for s in np.asarray(data[key]).ravel()]  # noqa: E731
            model.names = strings("names")
            model.basis = np.asarray(data["basis"], dtype=np.float64)
            model.mean = np.asarray(data["mean"], dtype=np.float64)
            model.model_labels = strings("model_labels")
            model.fit_labels = strings("fit_labels")
            counts = np.asarray(data["region_marker_counts"]).astype(int).ravel()
            starts = np.cumsum(np.concatenate([[0], counts]))
            model.regions = {region: model.model_labels[starts[i]:starts[i + 1]]
                             for i, region in enumerate(strings("region_names"))}
            model.explained_variance = np.asarray(data["explained_variance"], dtype=np.float64)
            model.weight_covariance = np.asarray(data["weight_covariance"], dtype=np.float64)
            model.weight_change_covariance = np.asarray(data["weight_change_covariance"], dtype=np.float64)
            nodes, parents = strings("node_names"), strings("node_parents")
            children: dict[str, list[str]] = {}
            for node, parent in zip(nodes, parents, strict=True):
                if parent:
                    children.setdefault(parent, []).append(node)
            model.hierarchy = Hierarchy(children, list(model.regions))
            comps = np.asarray(data["node_components"]).astype(int).ravel()
            variance = np.asarray(data["node_variance_retained"], dtype=np.float64).ravel()
            model.components = {n: int(c) for n, c in zip(nodes, comps, strict=True)}
            model.variance_retained = {n: float(v) for n, v in zip(nodes, variance, strict=True)}
            model.node_bases = {n: np.asarray(data[f"node_basis:{n}"], dtype=np.float64)
                                for n in model.hierarchy.internal}
            model.n_frames_fit = int(np.asarray(data["n_frames_fit"]))
            if "naturalness_threshold" in data:           # optional: models saved before it existed lack it
                threshold = np.asarray(data["naturalness_threshold"], dtype=np.float64)
                if threshold.size != 1 or not threshold.item() >= 0:
                    raise ValueError(f"stored naturalness_threshold must be one number >= 0, got {threshold}")
                model.naturalness_threshold = float(threshold.item())
            if "mean_weights" in data:                    # optional: only a model with a neutral pose has it
                model.mean_weights = np.asarray(data["mean_weights"], dtype=np.float64)
            if "change_lag_frames" in data:                # models saved before issue 18 lack them
                model.fit_rate = float(np.asarray(data["fit_rate"]))
                model.change_lag_frames = int(np.asarray(data["change_lag_frames"]))
                model.weight_noise_covariance = np.asarray(data["weight_noise_covariance"], dtype=np.float64)
            model.hyperparameters = dict(zip(strings("hyperparameter_names"),
                                             np.asarray(data["hyperparameters"], dtype=float).ravel().tolist(),
                                             strict=True))
        except KeyError as error:
            raise ValueError(f"stored model is missing the array {error.args[0]!r}") from None
        n_dims = 3 * len(model.model_labels)
        if model.basis.shape != (len(model.names), n_dims) or model.mean.shape != (n_dims,):
            raise ValueError(f"stored model arrays disagree: basis {model.basis.shape}, mean {model.mean.shape}, "
                             f"{len(model.names)} names, {len(model.model_labels)} markers")
        model._finish()
        _storage.check_model(model)
        return model

    def save(self, path) -> None:
        np.savez(path, **self.to_dict())

    @classmethod
    def load(cls, path) -> "OrthoBlendshapeModel":
        """A model saved by :meth:`save`; reads only the model's members, each checked before it is decompressed
        (:func:`core.storage.read_model_archive`). A damaged file raises ``ValueError``."""
        return cls.from_dict(_storage.read_model_archive(path))


# Below this share of modelled coordinates, gathering them per block beats carrying the others through the
# products.
GATHER_BELOW = 0.75


def _block_columns(positions: np.ndarray, marker_indices: np.ndarray) -> np.ndarray | None:
    """The flat columns to gather from each block, or None to use every column (and pick the model's out of
    the accumulated sums afterwards): gathering costs a copy per block, carrying a few extra columns costs less."""
    n_all = positions.shape[1]
    if np.array_equal(marker_indices, np.arange(n_all)) or marker_indices.size >= GATHER_BELOW * n_all:
        return None
    return _marker_columns(marker_indices)


def _chunked_mean_covariance(positions: np.ndarray, marker_indices: np.ndarray, model_labels: list[str]):
    """Mean and covariance of the chosen markers' flat coordinates, accumulated over blocks of frames.

    Values are shifted by the first frame before squaring, so centimetre-scale offsets do not swamp
    millimetre-scale motion in the sums. The products use BLAS ``syrk`` (half the work of a general product).
    """
    from scipy.linalg.blas import dsyrk

    n_frames = positions.shape[0]
    if n_frames == 0:
        raise ValueError("fit positions hold no frames")
    gather = _block_columns(positions, marker_indices)
    model_columns = _marker_columns(marker_indices)
    flat = positions.reshape(n_frames, -1)
    picked = model_columns if gather is None else np.arange(model_columns.size)
    n_dims = flat.shape[1] if gather is None else gather.size
    shift = np.zeros(n_dims)
    shift[picked] = flat[0, model_columns]
    if np.isnan(shift[picked]).any():
        _raise_nan(positions[:1], marker_indices, model_labels, 0)
    shift = np.nan_to_num(shift)
    total = np.zeros(n_dims)
    products = np.zeros((n_dims, n_dims), order="F")
    for start in range(0, n_frames, CHUNK_FRAMES):
        block = flat[start:start + CHUNK_FRAMES]
        block = block if gather is None else block[:, gather]
        block = np.subtract(block, shift, dtype=np.float64)                     # one float64 pass
        block_sum = block.sum(axis=0)
        if np.isnan(block_sum[picked]).any():   # NaN anywhere poisons its column's sum: a cheap gap check
            _raise_nan(positions[start:start + CHUNK_FRAMES], marker_indices, model_labels, start)
        total += block_sum
        products = dsyrk(1.0, block.T, beta=1.0, c=products, trans=0, lower=0, overwrite_c=1)
    products = np.triu(products) + np.triu(products, 1).T
    total, products, shift = total[picked], products[np.ix_(picked, picked)], shift[picked]
    centred_mean = total / n_frames
    covariance = (products - n_frames * np.outer(centred_mean, centred_mean)) / max(n_frames - 1, 1)
    return shift + centred_mean, (covariance + covariance.T) / 2


def _raise_nan(block, indices, labels, frame_offset):
    bad = np.isnan(block[:, indices]).any(axis=2)
    frame, marker = np.argwhere(bad)[0]
    count = int(bad.any(axis=0).sum())
    raise ValueError(f"fit positions contain NaN (a gap): marker {labels[marker]!r} at frame "
                     f"{frame_offset + frame} (and {count - 1} other markers in that block); fill or drop gap "
                     f"frames before fitting")


# A frame-to-frame change this many times the take's median change is a cut between takes (or a marker swap),
# not motion: it is left out of the change statistics.
JUMP_FACTOR = 20.0


def lag_frames_for(rate: float) -> int:
    """Frames spanning :data:`CHANGE_SPAN_S` at ``rate`` frames per second (at least 1)."""
    if not (np.isfinite(rate) and rate > 0):
        raise ValueError(f"the take's frame rate must be a positive number of frames per second, got {rate!r}")
    return max(1, int(round(CHANGE_SPAN_S * rate)))


def _whitening(covariance: np.ndarray) -> np.ndarray:
    """(K, r) matrix W with |w W| the Mahalanobis distance of weights w under ``covariance``, over the r
    directions with variance (a pseudo-inverse: a component that never moved cannot blow the distance up)."""
    values, vectors = np.linalg.eigh(covariance)
    kept = values > 1e-12 * max(values.max(), MIN_SIGMA ** 2)
    return vectors[:, kept] / np.sqrt(values[kept])


def _spans_without(cuts: np.ndarray, width: int) -> np.ndarray:
    """(len(cuts) - width + 1,) bool: windows of ``width`` consecutive changes with no cut among them."""
    counts = np.concatenate([[0], np.cumsum(cuts, dtype=np.int64)])
    return counts[width:] - counts[:-width] == 0


def _psd(matrix: np.ndarray) -> np.ndarray:
    values, vectors = np.linalg.eigh((matrix + matrix.T) / 2)
    return (vectors * np.clip(values, 0.0, None)) @ vectors.T


def _weight_change_covariance(positions, marker_indices, basis, mean, take_starts, whitening, lag: int):
    """How the weights change together over ``lag`` frames, with the capture noise's share taken out; the
    noise covariance itself; and each frame's Mahalanobis distance (``|weights @ whitening|``, for the
    naturalness threshold), all from one projection pass.

    White marker noise of covariance N adds 2N to the second moment of any change and 6N to that of the
    second difference w(t+1) − 2w(t) + w(t−1), whose motion part is tiny at capture rates: so N ≈ E[dd²ᵀ]/6,
    and the motion's change covariance is E[ΔwΔwᵀ] − 2N (made positive semi-definite).

    One more pass over the frames in blocks, projecting each to weights (cheap: K is small) and carrying the
    last ``lag`` frames across blocks. A change or second difference spanning a take boundary is never counted.
    Jumps (a frame-to-frame change over :data:`JUMP_FACTOR` times the median) are only known once the median is,
    so the (few) spans covering one are re-read and taken back out at the end.
    """
    n_frames, n_components = positions.shape[0], basis.shape[0]
    starts = np.asarray(sorted({int(s) for s in take_starts}), dtype=int)
    if starts.size and (starts.min() < 0 or starts.max() >= n_frames):
        raise ValueError(f"take_starts must be frame indices in [0, {n_frames}), got {starts.tolist()}")

    model_columns = _marker_columns(marker_indices)
    gather = _block_columns(positions, marker_indices)
    flat_positions = positions.reshape(n_frames, -1)
    if gather is None:
        # Read the weights straight out of every column: zeros for the markers the model does not use.
        projector = np.zeros((flat_positions.shape[1], n_components))
        projector[model_columns] = basis.T
        offset = basis @ mean
        unmodelled = np.setdiff1d(np.arange(flat_positions.shape[1]), model_columns)

    def weights_of(rows):
        block = flat_positions[rows]
        if gather is None and not (unmodelled.size and np.isnan(block[:, unmodelled]).any()):
            return block @ projector - offset
        return np.subtract(block[:, model_columns], mean, dtype=np.float64) @ basis.T

    boundary = np.zeros(max(n_frames - 1, 0), bool)        # change i goes from frame i to frame i + 1
    boundary[starts[starts > 0] - 1] = True
    # Span widths, in frame-to-frame changes: the lag's change, and the second difference (two changes).
    widths = {"change": lag, "curvature": 2}
    usable = {name: _spans_without(boundary, width) if boundary.size >= width else np.zeros(0, bool)
              for name, width in widths.items()}
    sizes = np.zeros(boundary.size)
    products = {name: np.zeros((n_components, n_components)) for name in widths}
    carried = max(widths.values())
    previous = np.zeros((0, n_components))
    distances = np.empty(n_frames)

    def span_values(name, weights):
        """The lag's changes, or the second differences, of consecutive ``weights`` (one per span start)."""
        if name == "change":
            return weights[lag:] - weights[:-lag]
        return weights[2:] - 2 * weights[1:-1] + weights[:-2]

    # Temporaries are dropped as soon as they are used: the pass stays within a few (block x K) arrays beside the
    # block's float64 projection.
    for start in range(0, n_frames, CHUNK_FRAMES):
        block_weights = weights_of(slice(start, start + CHUNK_FRAMES))
        distances[start:start + len(block_weights)] = np.linalg.norm(block_weights @ whitening, axis=1)
        weights = np.concatenate([previous, block_weights])
        del block_weights
        first = start - len(previous)
        sizes[first:first + len(weights) - 1] = np.linalg.norm(np.diff(weights, axis=0), axis=1)
        for name, width in widths.items():
            skip = max(0, len(previous) - width)        # spans ending in the new block only, each counted once
            if len(weights) - skip > width:
                values = span_values(name, weights[skip:])
                values[~usable[name][first + skip:first + skip + len(values)]] = 0.0     # in place, no copy
                products[name] += values.T @ values
                del values
        previous = weights[-carried:].copy()
        del weights
    fine = ~boundary
    typical = np.median(sizes[fine]) if fine.any() else 0.0
    jumps = fine & (sizes > JUMP_FACTOR * typical) if typical > 0 else np.zeros_like(fine)
    counts = {}
    for name, width in widths.items():
        if not jumps.any():
            counts[name] = int(usable[name].sum())
            continue
        clean = _spans_without(boundary | jumps, width) if boundary.size >= width else usable[name]
        counts[name] = int(clean.sum())
        covering = np.flatnonzero(usable[name] & ~clean)
        per_chunk = max(1, CHUNK_FRAMES // (width + 1))           # bounded, however many jumps a take has
        for chunk in range(0, covering.size, per_chunk):
            span_starts = covering[chunk:chunk + per_chunk]
            rows = span_starts[:, None] + np.arange(width + 1)
            weights = weights_of(rows.ravel()).reshape(len(span_starts), width + 1, n_components)
            values = (weights[:, -1] - weights[:, 0] if name == "change"
                      else weights[:, 2] - 2 * weights[:, 1] + weights[:, 0])
            products[name] -= values.T @ values
    if counts["change"] < n_components:
        # Too few changes to learn from (a handful of frames): fall back to the static covariance's shape.
        weights = weights_of(slice(None))
        centred = weights - weights.mean(axis=0)
        return centred.T @ centred / max(n_frames - 1, 1), np.zeros((n_components,) * 2), distances
    change = products["change"] / counts["change"]
    noise = (_psd(products["curvature"] / (6 * counts["curvature"])) if counts["curvature"]
             else np.zeros((n_components,) * 2))
    motion = _psd(change - 2 * noise)
    if not np.trace(motion) > 1e-6 * np.trace(change):     # nothing but noise: keep what was measured
        motion = _psd(change)
    return (motion + motion.T) / 2, (noise + noise.T) / 2, distances


__all__ = ["OrthoBlendshapeModel"]
