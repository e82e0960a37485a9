"""The embedded demo take: a procedurally animated face, so the project runs with no data of anyone else's.

Coordinates follow the AnimFace takes: metres, **Y up**, the subject faces **+Z**, so the subject's left is +X.
About 90 markers over the 10 regions plus 4 rigid skull markers. Motion comes from a handful of latent
"muscle" drivers (speech-like jaw and lip cycles, lip rounding, blinks, smiles that raise the cheeks and squint
the eyes, brow raises and a frown), each a smooth displacement field over the face, so regions move in
correlated ways as real faces do. A little rigid head motion and sensor noise sit on top.

The face also has a skin: :func:`default_head` is a dense procedural head (about 15,000 vertices) with eye
openings and eyeballs, brows, a nose, cheeks, lips separated by a real mouth slit (upper and lower lip are
separate surfaces that meet only at the corners, with a mouth cavity behind them), a chin and jaw line, ears
and a neck. The demo markers' rest positions are cast onto that skin (:func:`demo_rest_pose`), so a face mesh
bound to the demo model has its markers exactly on its surface. Head coordinates are the take's before head
motion and before the ``HEAD_OFFSET`` lift to standing height.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np

from .mocap import Take
from .regions import REGION_NAMES
from .surface import uv_sphere as _sphere

# Markers per region, and the label prefix each uses.
_LAYOUT = {
    "forehead": ("Forehead", 9),
    "left_eyebrow": ("LBrow", 5),
    "right_eyebrow": ("RBrow", 5),
    "left_eye": ("LEyelid", 8),
    "right_eye": ("REyelid", 8),
    "left_cheek": ("LCheek", 10),
    "right_cheek": ("RCheek", 10),
    "upper_lip": ("UpperLip", 11),
    "lower_lip": ("LowerLip", 10),
    "jaw": ("Jaw", 10),
}
REFERENCE_LABELS = ("NoseBridge", "NoseTip", "LTemple", "RTemple")
# Where demo_take puts the head (metres): a standing subject's head height.
HEAD_OFFSET = np.array([0.0, 1.60, 0.0])


@dataclass
class DemoTake(Take):
    """A :class:`~core.mocap.Take` that also knows its region map and rigid reference markers."""

    regions: dict = field(default_factory=dict)
    reference_labels: list = field(default_factory=list)


def _arc(n, centre, half_width, height=0.0, depth_curve=0.02, sag=0.0):
    """``n`` points along a gently curved horizontal arc on the face surface."""
    u = np.linspace(-1.0, 1.0, n)
    x = centre[0] + half_width * u
    y = centre[1] + sag * (u ** 2) + height
    z = centre[2] - depth_curve * u ** 2
    return np.stack([x, y, z], axis=1)


def _ring(n, centre, rx, ry):
    angle = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    x = centre[0] + rx * np.cos(angle)
    y = centre[1] + ry * np.sin(angle)
    z = centre[2] - 0.004 * np.cos(angle) ** 2
    return np.stack([x, y, z], axis=1)


def _layout_pose() -> dict[str, np.ndarray]:
    """Where each region's markers go, in frontal (x, y); z is only a rough depth (the skin decides)."""
    pose = {
        "forehead": np.concatenate([_arc(3, (0, 0.085, 0.085), 0.045, depth_curve=0.025),
                                    _arc(3, (0, 0.070, 0.088), 0.050, depth_curve=0.028),
                                    _arc(3, (0, 0.058, 0.090), 0.040, depth_curve=0.022)]),
        "left_eyebrow": _arc(5, (0.035, 0.045, 0.088), 0.018, depth_curve=0.010, sag=-0.004),
        "right_eyebrow": _arc(5, (-0.035, 0.045, 0.088), 0.018, depth_curve=0.010, sag=-0.004),
        "left_eye": _ring(8, (0.034, 0.030, 0.082), 0.014, 0.007),
        "right_eye": _ring(8, (-0.034, 0.030, 0.082), 0.014, 0.007),
        "left_cheek": np.concatenate([_arc(4, (0.045, 0.008, 0.080), 0.015, depth_curve=0.012),
                                      _arc(3, (0.050, -0.010, 0.075), 0.012, depth_curve=0.010),
                                      _arc(3, (0.048, -0.028, 0.070), 0.010, depth_curve=0.008)]),
        "right_cheek": np.concatenate([_arc(4, (-0.045, 0.008, 0.080), 0.015, depth_curve=0.012),
                                       _arc(3, (-0.050, -0.010, 0.075), 0.012, depth_curve=0.010),
                                       _arc(3, (-0.048, -0.028, 0.070), 0.010, depth_curve=0.008)]),
        "upper_lip": _arc(11, (0, -0.030, 0.098), 0.026, depth_curve=0.014, sag=-0.003),
        "lower_lip": _arc(10, (0, -0.040, 0.096), 0.022, depth_curve=0.012, sag=0.004),
        "jaw": np.concatenate([_arc(5, (0, -0.062, 0.090), 0.020, depth_curve=0.010, sag=0.004),
                               _arc(5, (0, -0.078, 0.082), 0.035, depth_curve=0.030, sag=0.010)]),
    }
    return pose


REFERENCE_LAYOUT = np.array([[0.0, 0.040, 0.100], [0.0, -0.005, 0.120], [0.070, 0.040, 0.030],
                             [-0.070, 0.040, 0.030]])


@functools.lru_cache(maxsize=1)
def _rest_positions() -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Neutral marker positions on the default head's skin: each region's markers cast along -Z onto the
    front of the face, the reference markers (temples on the sides) moved to their nearest skin point."""
    from .surface import SurfaceIndex

    head = default_head()
    skin = head.parts[head.triangles[:, 0]] == 0
    depth = _skin_depth(head.vertices, head.triangles[skin])
    pose = {}
    for region, points in _layout_pose().items():
        z = depth(points[:, :2])
        if np.isnan(z).any():
            raise AssertionError(f"demo layout: {region} markers miss the head")       # a layout bug
        pose[region] = np.column_stack([points[:, :2], z])
    reference, _, _, _ = SurfaceIndex(head.vertices, head.triangles[skin]).nearest(REFERENCE_LAYOUT)
    for array in (*pose.values(), reference):
        array.flags.writeable = False
    return pose, reference


def _rest_pose() -> dict[str, np.ndarray]:
    """Neutral marker positions per region (metres), on the default head's skin."""
    return {region: points.copy() for region, points in _rest_positions()[0].items()}


def demo_rest_pose() -> tuple[list[str], np.ndarray]:
    """(labels, (M, 3) positions) of every demo marker at rest on the default head, in head coordinates, in
    ``demo_take``'s label order."""
    pose, reference = _rest_positions()
    labels, points = [], []
    for region in REGION_NAMES:
        prefix, count = _LAYOUT[region]
        labels += [f"{prefix}{i + 1:02d}" for i in range(count)]
        points.append(pose[region])
    return labels + list(REFERENCE_LABELS), np.vstack(points + [reference])


def demo_region_centroids() -> dict[str, np.ndarray]:
    """Region name → the centroid (3,) of that region's demo markers at rest on the default head (head
    coordinates): where each region sits on the skin, for aligning another marker layout by its regions."""
    return {region: points.mean(axis=0) for region, points in _rest_positions()[0].items()}


def demo_expressions() -> dict[str, np.ndarray]:
    """Each latent expression of the demo face at full activation ("jaw_open", "smile_left", "blink_right",
    "brow_raise_left", "frown", ...) as (M, 3) marker displacements in ``demo_rest_pose`` order (metres)."""
    pose = _rest_pose()
    fields = _displacements(pose)
    out = {}
    for driver, per_region in fields.items():
        rows = [np.broadcast_to(per_region.get(region, 0.0), pose[region].shape) for region in REGION_NAMES]
        out[driver] = np.vstack(rows + [np.zeros((len(REFERENCE_LABELS), 3))])
    return out


def _drivers(n_frames: int, rate: float, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Latent expression signals over time, each roughly in [0, 1] (or [-1, 1] for signed ones)."""
    t = np.arange(n_frames) / rate

    def smooth_noise(cutoff_hz, scale=1.0):
        # Sum of a few random sinusoids below the cutoff: smooth, deterministic for the seed.
        freqs = rng.uniform(0.05, cutoff_hz, 6)
        phases = rng.uniform(0, 2 * np.pi, 6)
        amps = rng.uniform(0.5, 1.0, 6)
        signal = (amps[:, None] * np.sin(2 * np.pi * freqs[:, None] * t + phases[:, None])).sum(0)
        return scale * signal / amps.sum()

    def events(mean_gap_s, width_s):
        signal = np.zeros(n_frames)
        time = rng.uniform(0, mean_gap_s)
        while time < t[-1] + width_s:
            signal += np.exp(-0.5 * ((t - time) / width_s) ** 2)
            time += rng.uniform(0.5, 1.5) * mean_gap_s
        return np.clip(signal, 0, 1)

    phrase = np.clip(0.6 + smooth_noise(0.3, 1.2), 0, 1)                   # talking vs pausing
    syllables = 0.5 + 0.5 * np.sin(2 * np.pi * (4.0 * t + 0.6 * np.cumsum(smooth_noise(0.5)) / rate))
    smile = np.clip(0.3 + smooth_noise(0.15, 1.2), 0, 1)
    asymmetry = smooth_noise(0.1, 0.25)
    blink = events(3.5, 0.06)
    brow = np.clip(0.2 + smooth_noise(0.2, 1.0) + 0.4 * events(6.0, 0.5), 0, 1)
    return {
        "jaw_open": phrase * syllables * 0.9 + 0.05 * events(5.0, 0.3),
        "lip_round": phrase * np.clip(smooth_noise(1.5, 1.5), 0, 1),
        "smile_left": np.clip(smile * (1 + asymmetry), 0, 1),
        "smile_right": np.clip(smile * (1 - asymmetry), 0, 1),
        "blink_left": blink,
        "blink_right": np.clip(blink + 0.3 * events(9.0, 0.05), 0, 1),
        "brow_raise_left": np.clip(brow + smooth_noise(0.3, 0.15), 0, 1),
        "brow_raise_right": np.clip(brow + smooth_noise(0.3, 0.15), 0, 1),
        "frown": np.clip(smooth_noise(0.2, 1.0), 0, 1) * (1 - brow),
    }


def _displacements(pose: dict[str, np.ndarray]) -> dict[str, dict[str, np.ndarray]]:
    """Per driver, the displacement (metres at full activation) of every region's markers."""
    fields: dict[str, dict[str, np.ndarray]] = {name: {} for name in (
        "jaw_open", "lip_round", "smile_left", "smile_right", "blink_left", "blink_right",
        "brow_raise_left", "brow_raise_right", "frown")}
    lips = np.vstack([pose["upper_lip"], pose["lower_lip"]])
    mouth = np.array([0.0, MOUTH_Y, lips[:, 2].max()])

    def add(driver, region, vectors):
        fields[driver][region] = fields[driver].get(region, 0) + vectors

    for region, points in pose.items():
        x, y = points[:, 0], points[:, 1]
        to_mouth = np.linalg.norm(points - mouth, axis=1)
        near_mouth = np.exp(-(to_mouth / 0.03) ** 2)[:, None]
        below = np.clip((-0.035 - y) / 0.045, 0, 1.2)[:, None]
        # Jaw opening: a rotation about an axis behind the ears, felt below the mouth, fading up the cheeks.
        if region in ("jaw", "lower_lip"):
            add("jaw_open", region, np.stack([-0.1 * x, -0.016 * np.ones_like(x), -0.006 * np.ones_like(x)], 1)
                * (0.6 + 0.4 * below))
        if region in ("left_cheek", "right_cheek"):
            add("jaw_open", region, np.stack([0 * x, -0.006 * np.clip((0.01 - y) / 0.04, 0, 1), 0 * x], 1))
        if region == "upper_lip":
            add("jaw_open", region, np.stack([0 * x, 0.0015 * np.ones_like(x), 0 * x], 1))
        # Lip rounding: lips pushed forward and drawn together.
        if region in ("upper_lip", "lower_lip", "jaw"):
            add("lip_round", region, np.stack([-0.25 * x, 0 * x, 0.008 * near_mouth[:, 0]], 1) * near_mouth)
        # Smiles: mouth corners out and up, cheeks raised, lower eyelids pushed up (a squint).
        for side, sign in (("left", 1.0), ("right", -1.0)):
            lateral = np.clip(sign * x / 0.03, 0, 1.5)[:, None]
            driver = f"smile_{side}"
            if region in ("upper_lip", "lower_lip"):
                add(driver, region, np.stack([sign * 0.006 + 0 * x, 0.004 + 0 * x, -0.003 + 0 * x], 1) * lateral)
            if region == f"{side}_cheek":
                add(driver, region, np.stack([sign * 0.002 + 0 * x, 0.006 * np.exp(-((y + 0.01) / 0.03) ** 2),
                                              0.002 + 0 * x], 1))
            if region == f"{side}_eye":
                lower_lid = (y < pose[region][:, 1].mean()).astype(float)
                add(driver, region, np.stack([0 * x, 0.0015 * lower_lid, 0 * x], 1))
            if region == "jaw":
                add(driver, region, np.stack([sign * 0.002 * lateral[:, 0], 0.001 * lateral[:, 0], 0 * x], 1))
            # Blinks: the upper lid closes over the eye.
            if region == f"{side}_eye":
                centre_y = pose[region][:, 1].mean()
                upper_lid = np.clip((y - centre_y) / 0.007, 0, 1)
                add(f"blink_{side}", region, np.stack([0 * x, -0.011 * upper_lid, 0.001 * upper_lid], 1))
            # Brow raises lift the brow, and the forehead on that side a little less.
            if region == f"{side}_eyebrow":
                add(f"brow_raise_{side}", region, np.stack([0 * x, 0.008 + 0 * x, 0.001 + 0 * x], 1))
            if region == "forehead":
                side_weight = np.clip(0.5 + sign * x / 0.06, 0, 1)
                add(f"brow_raise_{side}", region, np.stack([0 * x, 0.004 * side_weight * (1 - (y - 0.058) / 0.06),
                                                            0 * x], 1))
            if region == f"{side}_eye":
                upper = np.clip((y - pose[region][:, 1].mean()) / 0.007, 0, 1)
                add(f"brow_raise_{side}", region, np.stack([0 * x, 0.002 * upper, 0 * x], 1))
        # Frown: brows drawn together and down.
        if region in ("left_eyebrow", "right_eyebrow"):
            add("frown", region, np.stack([-0.25 * x * np.exp(-(np.abs(x) / 0.03)), -0.004 + 0 * x,
                                           0.001 + 0 * x], 1))
        if region == "forehead":
            add("frown", region, np.stack([-0.05 * x, -0.001 + 0 * x, 0 * x], 1))
    return fields


def _rotation(angles: np.ndarray) -> np.ndarray:
    """(F, 3) small XYZ Euler angles → (F, 3, 3) rotation matrices."""
    cx, cy, cz = np.cos(angles).T
    sx, sy, sz = np.sin(angles).T
    one, zero = np.ones_like(cx), np.zeros_like(cx)
    rx = np.stack([one, zero, zero, zero, cx, -sx, zero, sx, cx], 1).reshape(-1, 3, 3)
    ry = np.stack([cy, zero, sy, zero, one, zero, -sy, zero, cy], 1).reshape(-1, 3, 3)
    rz = np.stack([cz, -sz, zero, sz, cz, zero, zero, zero, one], 1).reshape(-1, 3, 3)
    return rz @ ry @ rx


# ==========================================================================================================
# The default head: a procedural skin the demo markers sit on

@dataclass(frozen=True)
class Head:
    """A procedural head mesh in head coordinates (metres, Y up, facing +Z).

    ``parts`` (N,) labels each vertex with an index into ``PART_NAMES``; only the skin is connected to the
    markers, so eyeballs and the mouth cavity never move when bound. ``upper_lip_edge`` / ``lower_lip_edge``
    are the vertex indices of the two sides of the mouth slit (corners excluded). ``looks`` (T,) gives each
    triangle an index into ``LOOK_NAMES``, for colouring a preview: brows and lips read at a glance."""

    vertices: np.ndarray
    triangles: np.ndarray
    parts: np.ndarray
    upper_lip_edge: np.ndarray
    lower_lip_edge: np.ndarray
    looks: np.ndarray

    PART_NAMES = ("skin", "left_eyeball", "right_eyeball", "mouth_cavity")
    LOOK_NAMES = ("skin", "brow", "lip", "eye", "iris", "mouth")


EYE_CENTRES = ((0.034, 0.030), (-0.034, 0.030))   # (x, y) of the eye openings, left (+X) first
EYE_OPENING = (0.012, 0.0052)                     # half width, half height of each opening
EYEBALL_RADIUS = 0.0135
MOUTH_Y = -0.035                                  # height of the mouth slit
MOUTH_HALF_WIDTH = 0.024
NECK_BOTTOM, DOME_BASE, HEAD_TOP = -0.17, 0.07, 0.135


def _bump(x, y, cx, cy, sx, sy):
    return np.exp(-(((x - cx) / sx) ** 2 + ((y - cy) / sy) ** 2))


def _pchip(x, y, at):
    """Monotone piecewise-cubic Hermite interpolation (Fritsch & Carlson, as scipy's PchipInterpolator), in numpy:
    importing scipy.interpolate costs more than the whole head."""
    x, y, at = (np.asarray(v, dtype=np.float64) for v in (x, y, at))
    h, slope = np.diff(x), np.diff(y) / np.diff(x)
    d = np.zeros_like(y)
    w1, w2 = 2 * h[1:] + h[:-1], h[1:] + 2 * h[:-1]
    same = (slope[:-1] * slope[1:]) > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        d[1:-1] = np.where(same, (w1 + w2) / (w1 / slope[:-1] + w2 / slope[1:]), 0.0)

    def edge(h0, h1, m0, m1):
        value = ((2 * h0 + h1) * m0 - h0 * m1) / (h0 + h1)
        if np.sign(value) != np.sign(m0):
            return 0.0
        if np.sign(m0) != np.sign(m1) and abs(value) > 3 * abs(m0):
            return 3 * m0
        return value

    d[0] = edge(h[0], h[1], slope[0], slope[1])
    d[-1] = edge(h[-1], h[-2], slope[-1], slope[-2])
    k = np.clip(np.searchsorted(x, at, side="right") - 1, 0, len(h) - 1)
    t = (at - x[k]) / h[k]
    t2, t3 = t * t, t * t * t
    return ((2 * t3 - 3 * t2 + 1) * y[k] + (t3 - 2 * t2 + t) * h[k] * d[k] + (-2 * t3 + 3 * t2) * y[k + 1]
            + (t3 - t2) * h[k] * d[k + 1])


def _profile(y):
    """Cross-section of the skin at height(s) y: half width, front depth and back depth from the section's
    centre, and that centre's z. Piecewise-cubic (C1) through hand-set control points, domed above."""
    heights = [NECK_BOTTOM, -0.115, -0.100, -0.090, -0.075, -0.055, -0.042, -0.030, -0.015, 0.0, 0.030,
               0.045, 0.060, DOME_BASE]
    front = [0.035, 0.040, 0.062, 0.083, 0.090, 0.089, 0.090, 0.091, 0.091, 0.091, 0.088, 0.091, 0.090, 0.089]
    width = [0.050, 0.052, 0.055, 0.058, 0.061, 0.063, 0.065, 0.067, 0.069, 0.071, 0.074, 0.075, 0.075, 0.075]
    back = [0.050, 0.052, 0.056, 0.060, 0.066, 0.075, 0.082, 0.088, 0.094, 0.098, 0.102, 0.104, 0.104, 0.104]
    centre = [-0.020, -0.020, -0.018, -0.015, -0.012, -0.009, -0.007, -0.005, -0.003, -0.002, 0.0, 0.0, 0.0, 0.0]
    y = np.asarray(y, dtype=np.float64)
    held = np.minimum(y, DOME_BASE)
    w, f, b, c = (_pchip(heights, values, held) for values in (width, front, back, centre))
    dome = np.sqrt(np.clip(1.0 - ((y - DOME_BASE) / (HEAD_TOP - DOME_BASE)) ** 2, 0.0, 1.0))
    dome = np.where(y > DOME_BASE, dome, 1.0)
    return w * dome, (f - c) * dome, b * dome, c


def _face_relief(x, y):
    """Offset along +Z (metres) of the facial features at frontal position (x, y)."""
    ax = np.abs(x)
    relief = np.zeros_like(x)
    # Nose: a ridge from the bridge to a rounded tip, nostril wings either side.
    height = np.where(y >= 0.0, 0.004 + 0.026 * np.clip((0.045 - y) / 0.045, 0, 1) ** 1.6,
                      0.030 * np.clip(1.0 - (y / 0.013) ** 2, 0, 1) ** 0.7)
    height = np.where(y > 0.045, 0.004 * np.exp(-((y - 0.045) / 0.01) ** 2), height)
    half_width = 0.0055 + 0.009 * np.clip((0.045 - y) / 0.055, 0, 1)
    relief += height * np.exp(-(x / half_width) ** 2)
    relief += 0.009 * _bump(ax, y, 0.014, -0.004, 0.006, 0.006)
    # Brow ridges, cheekbones, chin; the groove under the lower lip.
    relief += 0.004 * _bump(ax, y, 0.032, 0.046, 0.025, 0.007)
    relief += 0.007 * _bump(ax, y, 0.045, -0.002, 0.020, 0.022)
    relief += 0.006 * _bump(x, y, 0.0, -0.078, 0.016, 0.012)
    relief -= 0.003 * _bump(x, y, 0.0, -0.056, 0.020, 0.005)
    # Eye sockets, and lids: a rim around each opening.
    for cx, cy in EYE_CENTRES:
        relief -= 0.008 * _bump(x, y, cx, cy + 0.002, 0.020, 0.014)
        rho = np.sqrt(((x - cx) / EYE_OPENING[0]) ** 2 + ((y - cy) / EYE_OPENING[1]) ** 2)
        relief += 0.0025 * np.exp(-((rho - 1.15) / 0.35) ** 2)
    # Lips: two bulges meeting at the slit, where the surface rolls in toward the mouth.
    lips = np.exp(-(x / 0.022) ** 4)
    relief += lips * (0.005 * np.exp(-((y + 0.030) / 0.005) ** 2) + 0.006 * np.exp(-((y + 0.041) / 0.006) ** 2))
    relief -= lips * 0.004 * np.exp(-((y - MOUTH_Y) / 0.0015) ** 2)
    return relief


def _skin(n_columns=128):
    """The skin grid: rings at fixed heights, columns around; denser in front. Returns vertices, triangles,
    the ring index and column index of each grid vertex, and the slit ring's index."""
    face_rings = -0.099 + 0.002 * np.arange(85)                       # includes MOUTH_Y exactly (k = 32)
    face_rings[32] = MOUTH_Y
    neck_rings = np.linspace(NECK_BOTTOM, -0.101, 12)
    dome_rings = DOME_BASE + (HEAD_TOP - DOME_BASE) * np.sin(np.linspace(0, np.pi / 2, 22)[1:-1])
    rings = np.concatenate([neck_rings, face_rings[face_rings < DOME_BASE - 1e-9], [DOME_BASE], dome_rings])
    u = np.linspace(-1.0, 1.0, n_columns, endpoint=False)
    longitude = np.pi * u - 0.55 * np.sin(np.pi * u)                  # three times denser in front
    s, c = np.sin(longitude), np.cos(longitude)
    width, front, back, centre = (v[:, None] for v in _profile(rings))
    exponent = 2.0 / 2.4                                              # a flatter, superelliptic front
    x = width * np.sign(s) * np.abs(s) ** np.where(c > 0, exponent, 1.0)
    z = centre + np.where(c > 0, front * np.abs(c) ** exponent, back * c)
    y = np.repeat(rings[:, None], n_columns, axis=1)
    z = z + np.clip(c, 0, 1) * _face_relief(x, y)
    # Ears: flaps on the sides, a little behind the middle.
    ear = 0.011 * np.exp(-((y - 0.012) / 0.02) ** 2 - ((z + 0.006) / 0.011) ** 2)
    x = x + np.sign(s) * ear * (np.abs(s) > 0.5)
    grid = np.stack([x, y, z], axis=-1)
    n_rings = len(rings)
    vertices = np.vstack([grid.reshape(-1, 3), [[0.0, HEAD_TOP, centre[-1, 0]]]])
    index = np.arange(n_rings * n_columns).reshape(n_rings, n_columns)
    right = np.roll(index, -1, axis=1)
    quads = np.stack([index[:-1], right[:-1], right[1:], index[1:]], axis=-1).reshape(-1, 4)
    triangles = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    pole = len(vertices) - 1
    triangles = np.vstack([triangles, np.stack([index[-1], right[-1], np.full(n_columns, pole)], axis=1)])
    slit_ring = int(np.flatnonzero(rings == MOUTH_Y)[0])
    return vertices, triangles, index, slit_ring


@functools.lru_cache(maxsize=1)
def default_head() -> Head:
    """The demo face's skin (see the module doc). Deterministic; cached (its arrays are read-only)."""
    vertices, triangles, index, slit_ring = _skin()
    x = vertices[:, 0]
    front = vertices[:, 2] > 0.03
    # Mouth slit: the slit ring's front vertices between the corners get twins for the lower lip's faces.
    slit = index[slit_ring][(np.abs(x[index[slit_ring]]) < MOUTH_HALF_WIDTH) & front[index[slit_ring]]]
    twins = len(vertices) + np.arange(len(slit))
    below = np.isin(triangles, index[slit_ring - 1]).any(axis=1)
    remap = np.arange(len(vertices) + len(slit))
    remap[slit] = twins
    triangles[below] = remap[triangles[below]]
    vertices = np.vstack([vertices, vertices[slit]])
    along = 1.0 - (vertices[slit, 0] / MOUTH_HALF_WIDTH) ** 2
    vertices[slit, 1] += 0.0004 * along                                 # the lips just touch at rest
    vertices[twins, 1] -= 0.0004 * along
    # Eye openings: drop the faces inside each ellipse, then pull the opening's rim onto the ellipse.
    centroid = vertices[triangles].mean(axis=1)
    keep = np.ones(len(triangles), dtype=bool)
    for cx, cy in EYE_CENTRES:
        rho = np.hypot((centroid[:, 0] - cx) / EYE_OPENING[0], (centroid[:, 1] - cy) / EYE_OPENING[1])
        keep &= ~((rho < 1.0) & (centroid[:, 2] > 0.03))
    removed = np.unique(triangles[~keep])
    triangles = triangles[keep]
    rim = np.intersect1d(removed, np.unique(triangles))
    for cx, cy in EYE_CENTRES:
        mine = rim[np.abs(vertices[rim, 0] - cx) < 2 * EYE_OPENING[0]]
        dx, dy = (vertices[mine, 0] - cx) / EYE_OPENING[0], (vertices[mine, 1] - cy) / EYE_OPENING[1]
        rho = np.maximum(np.hypot(dx, dy), 1e-9)
        vertices[mine, 0] = cx + EYE_OPENING[0] * dx / rho
        vertices[mine, 1] = cy + EYE_OPENING[1] * dy / rho
    used = np.unique(triangles)
    renumber = -np.ones(len(vertices), dtype=np.int64)
    renumber[used] = np.arange(len(used))
    skin_vertices, skin_triangles = vertices[used], renumber[triangles]
    upper_edge, lower_edge = renumber[slit], renumber[twins]

    pieces_v, pieces_t, parts = [skin_vertices], [skin_triangles], [np.zeros(len(skin_vertices), np.int8)]
    offset = len(skin_vertices)
    skin_z = _skin_depth(skin_vertices, skin_triangles)
    for part, (cx, cy) in enumerate(EYE_CENTRES, start=1):
        unit, faces, _, _ = _sphere((0, 0, 0), 1.0)
        front_z = float(skin_z(np.array([[cx, cy + EYE_OPENING[1] * 1.6]]))[0]) - 0.001
        centre = np.array([cx, cy, front_z - EYEBALL_RADIUS])
        cornea = 1.0 + 0.09 * np.clip((unit[:, 2] - 0.85) / 0.15, 0, 1)     # a bulge where the iris is
        pieces_v.append(centre + EYEBALL_RADIUS * unit * cornea[:, None])
        pieces_t.append(faces + offset)
        parts.append(np.full(len(unit), part, np.int8))
        offset += len(unit)
    unit, faces, _, _ = _sphere((0, 0, 0), 1.0)
    pieces_v.append(np.array([0.0, MOUTH_Y - 0.002, 0.074]) + unit * np.array([0.023, 0.016, 0.012]))
    pieces_t.append(faces + offset)
    parts.append(np.full(len(unit), 3, np.int8))
    vertices, triangles, parts = np.vstack(pieces_v), np.vstack(pieces_t).astype(np.int32), np.concatenate(parts)
    head = Head(vertices=vertices, triangles=triangles, parts=parts, upper_lip_edge=upper_edge,
                lower_lip_edge=lower_edge, looks=_looks(vertices, triangles, parts))
    for array in (head.vertices, head.triangles, head.parts, head.upper_lip_edge, head.lower_lip_edge, head.looks):
        array.flags.writeable = False
    return head


def _looks(vertices, triangles, parts) -> np.ndarray:
    """Per triangle, its index in ``Head.LOOK_NAMES``: brows along the brow markers' arcs, the lips' red around the
    slit, eye white with an iris in front, the mouth cavity."""
    names = Head.LOOK_NAMES
    centroid = vertices[triangles].mean(axis=1)
    x, y, z = centroid.T
    part = parts[triangles[:, 0]]
    looks = np.zeros(len(triangles), dtype=np.int8)
    front = (part == 0) & (z > 0.05)
    ax = np.abs(x)
    brow_line = 0.045 - 0.004 * ((ax - 0.035) / 0.018) ** 2            # the brow markers' arc (see _layout_pose)
    looks[front & (np.abs(y - brow_line) < 0.0035) & (np.abs(ax - 0.035) < 0.021)] = names.index("brow")
    upper = (y >= MOUTH_Y) & (y - MOUTH_Y < 0.0075 * np.clip(1 - (x / 0.027) ** 2, 0, 1))
    lower = (y < MOUTH_Y) & (MOUTH_Y - y < 0.0095 * np.clip(1 - (x / 0.025) ** 2, 0, 1))
    looks[front & (upper | lower)] = names.index("lip")
    for side in (1, 2):
        eye = part == side
        centre = vertices[parts == side].mean(axis=0)
        facing = (centroid[:, 2] - centre[2]) / EYEBALL_RADIUS
        looks[eye] = names.index("eye")
        looks[eye & (facing > 0.88)] = names.index("iris")
    looks[part == 3] = names.index("mouth")
    return looks


def _skin_depth(vertices, triangles):
    """A function (P, 2) frontal (x, y) → z of the front-most skin surface there (NaN where none)."""
    a, b, c = (vertices[triangles[:, i]] for i in range(3))
    lo = np.minimum(np.minimum(a, b), c)[:, :2]
    hi = np.maximum(np.maximum(a, b), c)[:, :2]

    def depth(xy):
        out = np.full(len(xy), np.nan)
        for i, (px, py) in enumerate(np.asarray(xy, dtype=np.float64)):
            near = np.flatnonzero((lo[:, 0] <= px) & (px <= hi[:, 0]) & (lo[:, 1] <= py) & (py <= hi[:, 1]))
            if not near.size:
                continue
            pa, pb, pc = a[near], b[near], c[near]
            det = (pb[:, 0] - pa[:, 0]) * (pc[:, 1] - pa[:, 1]) - (pc[:, 0] - pa[:, 0]) * (pb[:, 1] - pa[:, 1])
            with np.errstate(divide="ignore", invalid="ignore"):
                v = ((px - pa[:, 0]) * (pc[:, 1] - pa[:, 1]) - (pc[:, 0] - pa[:, 0]) * (py - pa[:, 1])) / det
                w = ((pb[:, 0] - pa[:, 0]) * (py - pa[:, 1]) - (px - pa[:, 0]) * (pb[:, 1] - pa[:, 1])) / det
            inside = (v >= -1e-9) & (w >= -1e-9) & (v + w <= 1 + 1e-9) & np.isfinite(v)
            if inside.any():
                z = pa[inside, 2] + v[inside] * (pb[inside, 2] - pa[inside, 2]) + w[inside] * (
                    pc[inside, 2] - pa[inside, 2])
                out[i] = z.max()
        return out

    return depth


def demo_take(seconds: float = 20.0, rate: float = 120.0, seed: int = 0) -> DemoTake:
    """The procedurally generated demo face: ~90 markers, 10 regions, 4 rigid references. Deterministic."""
    if seconds <= 0 or rate <= 0:
        raise ValueError(f"demo_take needs positive seconds and rate, got {seconds} s at {rate} Hz")
    rng = np.random.default_rng(seed)
    n_frames = max(int(round(seconds * rate)), 2)
    pose = _rest_pose()
    drivers = _drivers(n_frames, rate, rng)
    fields = _displacements(pose)

    labels, regions, frames = [], {}, []
    for region in REGION_NAMES:
        prefix, count = _LAYOUT[region]
        names = [f"{prefix}{i + 1:02d}" for i in range(count)]
        motion = np.repeat(pose[region][None], n_frames, axis=0)
        for driver, per_region in fields.items():
            if region in per_region:
                motion = motion + drivers[driver][:, None, None] * per_region[region][None]
        labels += names
        regions[region] = names
        frames.append(motion)
    reference = _rest_positions()[1]
    frames.append(np.repeat(reference[None], n_frames, axis=0))
    labels += list(REFERENCE_LABELS)
    positions = np.concatenate(frames, axis=1)
    positions = positions + rng.normal(0, 0.0001, positions.shape)          # 0.1 mm sensor noise

    # Rigid head motion about the neck: a few degrees and millimetres, slow.
    t = np.arange(n_frames) / rate
    angles = np.stack([0.05 * np.sin(2 * np.pi * 0.11 * t + rng.uniform(0, 6)),
                       0.06 * np.sin(2 * np.pi * 0.07 * t + rng.uniform(0, 6)),
                       0.03 * np.sin(2 * np.pi * 0.13 * t + rng.uniform(0, 6))], axis=1)
    neck = np.array([0.0, -0.10, 0.0])
    offsets = 0.005 * np.stack([np.sin(2 * np.pi * f * t + rng.uniform(0, 6)) for f in (0.09, 0.05, 0.08)], 1)
    rotations = _rotation(angles)
    positions = np.einsum("fmj,fij->fmi", positions - neck, rotations) + neck + offsets[:, None]
    positions = positions + HEAD_OFFSET

    return DemoTake(labels=labels, positions=positions, rate=rate, first_frame=1, source_units="m",
                    source_path="core.synth.demo_take", regions=regions,
                    reference_labels=list(REFERENCE_LABELS))


@functools.cache
def head_template():
    """The default head as an alignment template (``core.align.Template``) in Blender's axes (Z up, facing -Y):
    the demo markers' rest places, its regions' centroids, markers on the skin only."""
    from .align import Template
    from .axes import to_blender

    head = default_head()
    labels, rest = demo_rest_pose()
    places = {region: to_blender(c) for region, c in demo_region_centroids().items()}
    return Template("default head", to_blender(head.vertices), head.triangles,
                    np.flatnonzero(head.parts[head.triangles[:, 0]] == 0),
                    dict(zip(labels, to_blender(rest), strict=True)), places)

