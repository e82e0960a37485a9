"""Stored blendshape models: the ``.npz`` reader and the checks every stored model passes before it is trusted.

A stored model comes from a file or from a .blend's ID properties, and either may be damaged or hostile. So:

* :func:`read_model_archive` opens the ``.npz`` as a zip, reads only the members a model has, and checks each
  member's ``.npy`` header (dtype, shape, and its size against the zip directory and against the other members)
  before decompressing any data. A member the model does not have is never decompressed, and the total size is
  bounded (``MAX_MODEL_BYTES``), so a zip bomb costs no memory.
* :func:`checked_model_arrays` checks the arrays themselves (from the file or a .blend): every member there,
  kinds and shapes that agree, finite values, unique labels, region marker counts and node component counts
  that add up, a well-formed hierarchy, covariances that are symmetric.
* :func:`check_model` checks what needs the built model: each region's blendshapes live on its own markers only
  and are orthonormal (what keeps locked regions still), each node basis on its node's markers.

Every violation raises ``ValueError`` starting with "stored model" and naming it.
"""

from __future__ import annotations

import math
import zipfile
from collections.abc import Mapping

import numpy as np

from .axes import UP_AXES

FORMAT_VERSION = 1
# Far above any face model (90 markers: under 1 MB; 10,000 markers: about 20 MB), far below harm.
MAX_MODEL_BYTES = 256 << 20
MAX_LABEL_CHARACTERS = 1024
# Orthonormal to this much (float64 fits give 1e-15; a float32 round trip about 1e-7).
ORTHONORMAL_TOLERANCE = 1e-6
NODE_BASIS_PREFIX = "node_basis:"

# Member -> (dtype kinds, shape in size symbols). K components, M modelled markers, D = 3 M coordinates,
# L fit labels, R regions, N hierarchy nodes, H hyperparameters.
MEMBERS = {
    "format_version": ("iu", ()),
    "names": ("U", ("K",)),
    "basis": ("f", ("K", "D")),
    "mean": ("f", ("D",)),
    "model_labels": ("U", ("M",)),
    "fit_labels": ("U", ("L",)),
    "region_names": ("U", ("R",)),
    "region_marker_counts": ("iu", ("R",)),
    "explained_variance": ("f", ("K",)),
    "weight_covariance": ("f", ("K", "K")),
    "weight_change_covariance": ("f", ("K", "K")),
    "node_names": ("U", ("N",)),
    "node_parents": ("U", ("N",)),
    "node_components": ("iu", ("N",)),
    "node_variance_retained": ("f", ("N",)),
    "n_frames_fit": ("iu", ()),
    "hyperparameters": ("f", ("H",)),
    "hyperparameter_names": ("U", ("H",)),
}
# Members a model may lack (saved before they existed): member -> (kinds, shape).
OPTIONAL_MEMBERS = {
    "naturalness_threshold": ("f", ()),
    "mean_weights": ("f", ("K",)),
    # The change statistics' time span (issue 18): all three, or none for a model saved before they existed.
    "fit_rate": ("f", ()),
    "change_lag_frames": ("iu", ()),
    "weight_noise_covariance": ("f", ("K", "K")),
}
CHANGE_SPAN_MEMBERS = ("fit_rate", "change_lag_frames", "weight_noise_covariance")
NODE_BASIS_MEMBER = ("f", ("k", "D"))
SYMBOLS = {"K": "components", "M": "modelled markers", "D": "coordinates (3 x markers)", "L": "fit labels",
           "R": "regions", "N": "hierarchy nodes", "H": "hyperparameters", "k": "node components"}


def _damaged(problem: str) -> ValueError:
    return ValueError(f"stored model is damaged: {problem}")


def _spec(name: str):
    if name in MEMBERS:
        return MEMBERS[name]
    if name in OPTIONAL_MEMBERS:
        return OPTIONAL_MEMBERS[name]
    if name.startswith(NODE_BASIS_PREFIX):
        return NODE_BASIS_MEMBER
    return None


# ------------------------------------------------------------------------------------------------ the archive
def read_model_archive(path) -> dict[str, np.ndarray]:
    """The model members of an ``.npz`` file, each checked from its header before it is decompressed."""
    try:
        with zipfile.ZipFile(path) as archive:
            infos = {}
            for info in archive.infolist():
                name = info.filename[:-4] if info.filename.endswith(".npy") else None
                if name is not None and _spec(name) is not None:
                    if name in infos:
                        raise _damaged(f"the archive holds {name!r} twice")
                    infos[name] = info
            headers = {name: _member_header(archive, info) for name, info in infos.items()}
            check_shapes({name: (dtype, shape) for name, (dtype, shape, _) in headers.items()})
            total = sum(dtype.itemsize * math.prod(shape) for dtype, shape, _ in headers.values())
            if total > MAX_MODEL_BYTES:
                raise _damaged(f"its arrays declare {total} bytes, more than a model can need "
                               f"({MAX_MODEL_BYTES} bytes)")
            return {name: _read_member(archive, infos[name], *headers[name]) for name in infos}
    except ValueError:
        raise
    except (zipfile.BadZipFile, zipfile.LargeZipFile, OSError, EOFError, KeyError, RuntimeError) as error:
        raise ValueError(f"stored model {path} cannot be read ({type(error).__name__}: {error})") from None


def _member_header(archive: zipfile.ZipFile, info: zipfile.ZipInfo):
    """(dtype, shape, header length) of one ``.npy`` member, decompressing only its first bytes."""
    name = info.filename[:-4]
    with archive.open(info) as stream:
        try:
            version = np.lib.format.read_magic(stream)
            if version == (1, 0):
                shape, fortran, dtype = np.lib.format.read_array_header_1_0(stream)
            elif version == (2, 0):
                shape, fortran, dtype = np.lib.format.read_array_header_2_0(stream)
            else:
                raise ValueError(f"unsupported .npy version {version}")
        except ValueError as error:
            raise _damaged(f"member {name!r} has no valid .npy header ({error})") from None
        header_length = stream.tell()
    if dtype.hasobject or fortran and len(shape) > 1:
        raise _damaged(f"member {name!r} holds {'objects' if dtype.hasobject else 'a Fortran-order array'}")
    expected = header_length + dtype.itemsize * math.prod(shape)
    if info.file_size != expected:
        raise _damaged(f"member {name!r} is {info.file_size} bytes but its header promises {expected}")
    return dtype, tuple(int(d) for d in shape), header_length


def _read_member(archive, info, dtype, shape, header_length) -> np.ndarray:
    with archive.open(info) as stream:
        stream.read(header_length)
        raw = stream.read(dtype.itemsize * math.prod(shape))
    return np.frombuffer(raw, dtype=dtype).reshape(shape).copy()


# ------------------------------------------------------------------------------------------------- the arrays
def check_shapes(members: Mapping[str, tuple[np.dtype, tuple]]) -> dict[str, int]:
    """Kinds and shapes (``name -> (dtype, shape)``) against the model layout: every required member present and
    every size symbol the same wherever it appears. Returns the sizes."""
    missing = [name for name in MEMBERS if name not in members]
    if missing:
        raise ValueError(f"stored model is missing the array {missing[0]!r}")
    sizes: dict[str, int] = {}
    node_sizes: dict[str, int] = {}
    for name, (dtype, shape) in members.items():
        spec = _spec(name)
        if spec is None:
            continue
        kinds, symbols = spec
        dtype = np.dtype(dtype)
        if dtype.kind not in kinds:
            raise _damaged(f"{name!r} has dtype {dtype}, expected {_kind_names(kinds)}")
        if dtype.kind == "U" and dtype.itemsize // 4 > MAX_LABEL_CHARACTERS:
            raise _damaged(f"{name!r} holds strings of {dtype.itemsize // 4} characters")
        if len(shape) != len(symbols):
            raise _damaged(f"{name!r} has shape {tuple(shape)}, expected {len(symbols)} dimensions")
        for size, symbol in zip(shape, symbols, strict=True):
            table = node_sizes if symbol == "k" else sizes
            key = name if symbol == "k" else symbol
            if table.setdefault(key, int(size)) != size:
                raise _damaged(f"{name!r} has shape {tuple(shape)}: {size} {SYMBOLS[symbol]}, but other arrays "
                               f"say {table[key]}")
    if sizes["D"] != 3 * sizes["M"]:
        raise _damaged(f"'mean' and 'basis' have {sizes['D']} coordinates but there are {sizes['M']} modelled "
                       f"markers ({3 * sizes['M']} coordinates)")
    return sizes


def _kind_names(kinds: str) -> str:
    return " or ".join({"f": "floats", "i": "integers", "u": "integers", "U": "strings"}[k] for k in dict.fromkeys(
        "i" if k == "u" else k for k in kinds))


def checked_model_arrays(data: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The model's arrays (unknown ones dropped), after every check that needs no built model."""
    arrays = {name: np.asarray(value) for name, value in data.items() if _spec(name) is not None}
    check_shapes({name: (array.dtype, array.shape) for name, array in arrays.items()})
    version = int(arrays["format_version"])
    if version != FORMAT_VERSION:
        raise ValueError(f"model format version {version} is not supported (expected {FORMAT_VERSION})")
    for name, array in arrays.items():
        if array.dtype.kind == "f" and name != "hyperparameters" and not np.isfinite(array).all():
            raise _damaged(f"{name!r} holds values that are not finite")
    for name in ("names", "model_labels", "fit_labels", "region_names", "node_names", "hyperparameter_names"):
        _check_unique(arrays[name], name)
    missing = sorted(set(arrays["model_labels"].tolist()) - set(arrays["fit_labels"].tolist()))
    if missing:
        raise _damaged(f"modelled markers not among the fit labels: {missing[:5]}")
    counts = arrays["region_marker_counts"]
    if (counts < 1).any() or counts.sum() != len(arrays["model_labels"]):
        raise _damaged(f"region marker counts {counts.tolist()} do not add up to the "
                       f"{len(arrays['model_labels'])} modelled markers")
    _check_nodes(arrays)
    if (arrays["explained_variance"] < 0).any():
        raise _damaged("'explained_variance' has negative variances")
    for name in ("weight_covariance", "weight_change_covariance"):
        matrix = arrays[name]
        if np.abs(matrix - matrix.T).max(initial=0.0) > 1e-9 * max(np.abs(matrix).max(initial=0.0), 1e-300):
            raise _damaged(f"{name!r} is not symmetric")
    if int(arrays["n_frames_fit"]) < 2:
        raise _damaged(f"'n_frames_fit' is {int(arrays['n_frames_fit'])}, a fit needs 2 or more frames")
    _check_change_span(arrays)
    threshold = arrays.get("naturalness_threshold")
    if threshold is not None and not float(threshold) >= 0:
        raise _damaged(f"'naturalness_threshold' {float(threshold)} is not >= 0")
    return arrays


def _check_change_span(arrays: dict[str, np.ndarray]) -> None:
    present = [name for name in CHANGE_SPAN_MEMBERS if name in arrays]
    if not present:
        return
    if len(present) != len(CHANGE_SPAN_MEMBERS):
        absent = [name for name in CHANGE_SPAN_MEMBERS if name not in arrays]
        raise _damaged(f"it has {present} but not {absent}: the change statistics' span needs all of them")
    rate, lag = float(arrays["fit_rate"]), int(arrays["change_lag_frames"])
    if not rate > 0:
        raise _damaged(f"'fit_rate' {rate} is not a positive frame rate")
    if lag < 1:
        raise _damaged(f"'change_lag_frames' is {lag}, changes span at least 1 frame")
    noise = arrays["weight_noise_covariance"]
    if np.abs(noise - noise.T).max(initial=0.0) > 1e-9 * max(np.abs(noise).max(initial=0.0), 1e-300):
        raise _damaged("'weight_noise_covariance' is not symmetric")
    if (np.diag(noise) < 0).any():
        raise _damaged("'weight_noise_covariance' has negative variances")


def _check_unique(array: np.ndarray, name: str) -> None:
    values = array.tolist()
    if any(not value for value in values):
        raise _damaged(f"{name!r} has an empty entry")
    if len(set(values)) != len(values):
        duplicate = next(value for value in values if values.count(value) > 1)
        raise _damaged(f"{name!r} lists {duplicate!r} twice")


def _check_nodes(arrays: dict[str, np.ndarray]) -> None:
    """Regions are nodes; every parent is a node; one root; component counts positive and adding up."""
    nodes, parents = arrays["node_names"].tolist(), arrays["node_parents"].tolist()
    regions = arrays["region_names"].tolist()
    absent = [region for region in regions if region not in nodes]
    if absent:
        raise _damaged(f"regions {absent} are not hierarchy nodes")
    unknown = sorted({parent for parent in parents if parent and parent not in nodes})
    if unknown:
        raise _damaged(f"hierarchy parents {unknown} are not nodes")
    if parents.count("") != 1:
        raise _damaged(f"the hierarchy has {parents.count('')} roots, expected 1")
    components = dict(zip(nodes, arrays["node_components"].tolist(), strict=True))
    if min(components.values()) < 1:
        raise _damaged(f"node component counts {list(components.values())} must all be 1 or more")
    region_total = sum(components[region] for region in regions)
    if region_total != len(arrays["names"]):
        raise _damaged(f"the regions' component counts add up to {region_total}, but there are "
                       f"{len(arrays['names'])} components")
    counts = dict(zip(regions, arrays["region_marker_counts"].tolist(), strict=True))
    for region in regions:
        if components[region] > 3 * counts[region]:
            raise _damaged(f"region {region!r} has {components[region]} components for {counts[region]} markers")
    internal = [node for node in nodes if node not in regions]
    for node in internal:
        member = NODE_BASIS_PREFIX + node
        if member not in arrays:
            raise ValueError(f"stored model is missing the array {member!r}")
        if arrays[member].shape[0] != components[node]:
            raise _damaged(f"{member!r} has {arrays[member].shape[0]} rows, node {node!r} has "
                           f"{components[node]} components")
    retained = arrays["node_variance_retained"]
    if ((retained < 0) | (retained > 1 + 1e-9)).any():
        raise _damaged("'node_variance_retained' has fractions outside 0..1")


def check_model(model) -> None:
    """Invariants of the built model: component names, and each region's (and node's) basis rows orthonormal and
    zero outside its own markers, so a locked region's markers can never move."""
    expected = [f"{region}.{j + 1}" for region in model.region_names for j in range(model.components[region])]
    if model.names != expected:
        raise _damaged("component names do not match the regions' component counts")
    for region in model.region_names:
        _check_support(model.basis[model.region_components[region]], model.region_columns[region],
                       f"region {region!r}'s blendshapes")
    k = model.basis.shape[0]
    if np.abs(model.basis @ model.basis.T - np.eye(k)).max(initial=0.0) > ORTHONORMAL_TOLERANCE:
        raise _damaged("the blendshape basis is not orthonormal")
    for node, node_basis in model.node_bases.items():
        _check_support(node_basis, model.node_columns[node], f"node {node!r}'s basis")
        if np.abs(node_basis @ node_basis.T - np.eye(len(node_basis))).max(initial=0.0) > ORTHONORMAL_TOLERANCE:
            raise _damaged(f"node {node!r}'s basis is not orthonormal")


def _check_support(rows: np.ndarray, columns: np.ndarray, what: str) -> None:
    outside = np.ones(rows.shape[1], bool)
    outside[columns] = False
    if rows[:, outside].any():
        raise _damaged(f"{what} move markers outside it")


# --------------------------------------------------------------------------- what a .blend stores beside a model
def _need(data: Mapping, names: tuple[str, ...], what: str) -> None:
    missing = [name for name in names if name not in data]
    if missing:
        raise _damaged(f"the {what} lacks {', '.join(repr(name) for name in missing)}")


def _array(data: Mapping, name: str, kinds: str, shape: tuple, what: str) -> np.ndarray:
    array = np.asarray(data[name])
    if array.dtype.kind not in kinds:
        raise _damaged(f"the {what}'s {name!r} has dtype {array.dtype}")
    if len(array.shape) != len(shape) or any(want is not None and got != want
                                             for got, want in zip(array.shape, shape, strict=True)):
        raise _damaged(f"the {what}'s {name!r} has shape {array.shape}, expected "
                       f"{tuple('?' if want is None else want for want in shape)}")
    if array.dtype.kind == "f" and np.isinf(array).any():
        raise _damaged(f"the {what}'s {name!r} holds infinite values")
    return array


def _scalar(data: Mapping, name: str, what: str, positive: bool = False) -> float:
    value = np.asarray(data[name])
    if value.shape != () or value.dtype.kind not in "iuf" or not math.isfinite(float(value)) or \
            (positive and not float(value) > 0):
        raise _damaged(f"the {what}'s {name!r} is {value!r}, not a {'positive ' if positive else ''}number")
    return float(value)


def _frames(data: Mapping, what: str) -> int:
    frames = _array(data, "frames", "iuf", (None,), what)
    if frames.size == 0 or not np.isfinite(frames).all() or (np.diff(frames) <= 0).any():
        raise _damaged(f"the {what}'s frames are not increasing finite numbers")
    valid = _array(data, "valid", "biu", (frames.size,), what)
    if not np.isin(valid, (0, 1)).all():
        raise _damaged(f"the {what}'s 'valid' flags are not 0/1")
    return frames.size


PROJECTION_MEMBERS = ("frames", "residual", "valid", "labels", "extra_labels", "extra", "rate", "first_frame",
                      "frame_step", "scale", "up_axis")
SNAPSHOT_MEMBERS = ("frames", "valid", "weights")


def check_projection(data: Mapping, model, up_axes=UP_AXES) -> None:
    """The projection a model object stores (frames, residuals, labels, timing) against its ``model``."""
    what = "stored projection"
    _need(data, PROJECTION_MEMBERS, what)
    n_frames = _frames(data, what)
    _array(data, "residual", "f", (n_frames, len(model.model_labels), 3), what)
    labels = _array(data, "labels", "U", (None,), what).tolist()
    extra_labels = _array(data, "extra_labels", "U", (None,), what).tolist()
    _array(data, "extra", "f", (n_frames, len(extra_labels), 3), what)
    _check_unique(np.array(labels), "projection labels")
    absent = [label for label in [*model.model_labels, *extra_labels] if label not in set(labels)]
    if absent:
        raise _damaged(f"the {what}'s labels lack {absent[:5]}")
    _scalar(data, "rate", what, positive=True)
    _scalar(data, "scale", what, positive=True)
    if _scalar(data, "frame_step", what) == 0:
        raise _damaged(f"the {what}'s frame step is 0")
    first = _scalar(data, "first_frame", what)
    if first != round(first):
        raise _damaged(f"the {what}'s first frame {first} is not whole")
    if str(np.asarray(data["up_axis"])) not in up_axes:
        raise _damaged(f"the {what}'s up axis {str(np.asarray(data['up_axis']))!r} is not one of {up_axes}")


def check_snapshot(data: Mapping, model) -> None:
    """The snapshot of the weights last written to the curves, against its ``model``."""
    what = "stored weights snapshot"
    _need(data, SNAPSHOT_MEMBERS, what)
    n_frames = _frames(data, what)
    weights = _array(data, "weights", "f", (n_frames, len(model.names)), what)
    if not np.isfinite(weights).all():
        raise _damaged(f"the {what}'s weights are not finite")


__all__ = ["read_model_archive", "checked_model_arrays", "check_model", "check_shapes", "check_projection",
           "check_snapshot", "MAX_MODEL_BYTES"]
