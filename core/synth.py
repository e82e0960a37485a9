"""The embedded demo take: a procedurally animated face, so the project runs with no data of anyone else's.

Coordinates follow the AnimFace takes: metres, **Y up**, the subject faces **+Z**, so the subject's left is +X.
About 90 markers over the 10 regions plus 4 rigid skull markers. Motion comes from a handful of latent
"muscle" drivers (speech-like jaw and lip cycles, lip rounding, blinks, smiles that raise the cheeks and squint
the eyes, brow raises and a frown), each a smooth displacement field over the face, so regions move in
correlated ways as real faces do. A little rigid head motion and sensor noise sit on top.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .mocap import Take
from .regions import REGION_NAMES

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


def _rest_pose() -> dict[str, np.ndarray]:
    """Neutral marker positions per region (metres)."""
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
    mouth = np.array([0.0, -0.035, 0.097])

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
    reference = np.array([[0.0, 0.040, 0.100], [0.0, -0.005, 0.120], [0.070, 0.040, 0.030],
                          [-0.070, 0.040, 0.030]])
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
    positions = positions + np.array([0.0, 1.60, 0.0])                       # a standing subject's head height

    return DemoTake(labels=labels, positions=positions, rate=rate, first_frame=1, source_units="m",
                    source_path="core.synth.demo_take", regions=regions,
                    reference_labels=list(REFERENCE_LABELS))
