"""Facial marker takes and their file formats (C3D, TRC, CSV). No bpy."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


class MocapFormatError(ValueError):
    """The only exception a malformed or unreadable mocap file raises."""


@dataclass
class Take:
    """A marker take: ``positions`` (F, M, 3) float64 in metres, NaN where a marker is missing."""

    labels: list[str]
    positions: np.ndarray
    rate: float
    first_frame: int = 1
    source_units: str = "m"
    source_path: str = ""
    metadata: dict = field(default_factory=dict)

    def __post_init__(self):
        self.labels = [str(label).strip() for label in self.labels]
        self.positions = np.asarray(self.positions, dtype=np.float64)
        if self.positions.ndim != 3 or self.positions.shape[2] != 3:
            raise ValueError(f"Take positions must be (frames, markers, 3), got {self.positions.shape}")
        if self.positions.shape[1] != len(self.labels):
            raise ValueError(
                f"Take has {len(self.labels)} labels but positions hold {self.positions.shape[1]} markers")
        if not np.isfinite(self.rate) or self.rate <= 0:
            raise ValueError(f"Take rate must be a positive number of Hz, got {self.rate}")

    @property
    def n_frames(self) -> int:
        return self.positions.shape[0]

    @property
    def n_markers(self) -> int:
        return self.positions.shape[1]
