"""Live Link Face (iPhone ARKit) CSV takes: read both forms, write the app's. No bpy.

The two forms, told apart by their header (columns are found by name, never by position: the forms order them
differently, and names match case-insensitively):

- the Live Link Face app's own: ``Timecode,BlendShapeCount,EyeBlinkLeft,...,HeadYaw,...,RightEyeRoll`` with
  timecodes ``HH:MM:SS:FF.mmm`` (FF the timecode frame, .mmm its fraction);
- ``frame_number,subframe,EyeBlinkLeft,...``: a frame count per row (the shared LLV recording).

Every one of the 52 ARKit weight columns must be there; head (``HeadYaw``, ``HeadPitch``, ``HeadRoll``) and eye
rotations (``LeftEyeYaw`` ... ``RightEyeRoll``) are read when present (radians, ARKit's unit) and are zero, with
a warning, when not.

**Rate.** The CSV has no rate column. The app's form: the timecode rate is the smallest standard rate above the
largest FF seen, and the sample rate is 1 / the median step between rows, snapped to a standard rate within 2 %.
The frame-number form has no clock: its rate is assumed to be Live Link Face's 60 Hz. ``rate=`` overrides both;
``LiveLinkTake.rate_source`` says which was used.

**Dropped frames.** A step of more than one sample between rows is a dropped frame (the phone missed it):
``LiveLinkTake.samples`` holds each row's sample index from 0, and the missing indices are the dropped frames.

Anything else is refused with :class:`LiveLinkFormatError` naming the line (and column): another header, a
missing column, a non-numeric or non-finite cell, a malformed timecode, times or frame numbers that go
backwards or repeat, no rows.
"""

from __future__ import annotations

import csv
import io
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .mocap import write_atomically
from .retarget import ARKIT_NAMES

#: The app's column order after Timecode and BlendShapeCount: ARKit's own order capitalised, except that the app
#: writes JawRight before JawLeft and MouthRight before MouthLeft (the LLV form does not).
_APP_SWAPS = {"jawLeft": "jawRight", "jawRight": "jawLeft", "mouthLeft": "mouthRight", "mouthRight": "mouthLeft"}
APP_WEIGHT_ORDER = tuple(_APP_SWAPS.get(name, name)[0].upper() + _APP_SWAPS.get(name, name)[1:]
                         for name in ARKIT_NAMES)
HEAD_COLUMNS = ("HeadYaw", "HeadPitch", "HeadRoll")
EYE_COLUMNS = ("LeftEyeYaw", "LeftEyePitch", "LeftEyeRoll", "RightEyeYaw", "RightEyePitch", "RightEyeRoll")

#: Timecode and capture rates the app (and video) use; an inferred rate within 2 % of one is snapped to it.
STANDARD_RATES = (24.0, 25.0, 30.0, 48.0, 50.0, 60.0, 100.0, 120.0, 240.0)
#: The rate assumed when the file has no clock (the frame-number form): Live Link Face records at 60 Hz.
DEFAULT_RATE = 60.0
SNAP_TOLERANCE = 0.02

_TIMECODE = re.compile(r"^(\d{1,2}):(\d{2}):(\d{2})[:;.](\d{1,3})(?:\.(\d+))?$")


class LiveLinkFormatError(ValueError):
    """The only exception a malformed Live Link CSV raises; the message starts with the path."""


@dataclass
class LiveLinkTake:
    """``weights`` (R, 52) in ``ARKIT_NAMES`` order, ``head`` (R, 3) yaw/pitch/roll and ``eyes`` (R, 6) in
    radians, one row per CSV row; ``samples`` (R,) each row's sample index from 0 at ``rate`` (the missing indices
    are dropped frames)."""

    weights: np.ndarray
    head: np.ndarray
    eyes: np.ndarray
    samples: np.ndarray
    rate: float
    rate_source: str
    form: str
    start_timecode: str = ""
    source_path: str = ""
    warnings: list[str] = field(default_factory=list)

    @property
    def n_samples(self) -> int:
        """Samples from the first row to the last, dropped frames included."""
        return int(self.samples[-1]) + 1 if self.samples.size else 0

    @property
    def dropped(self) -> int:
        return self.n_samples - int(self.samples.size)

    def dense(self, values) -> np.ndarray:
        """Per-row ``values`` (R, ...) spread onto every sample (n_samples, ...), NaN on dropped frames."""
        values = np.asarray(values, dtype=np.float64)
        out = np.full((self.n_samples,) + values.shape[1:], np.nan)
        out[self.samples] = values
        return out

    def summary(self) -> str:
        dropped = f", {self.dropped} dropped frame{'s' * (self.dropped != 1)}" if self.dropped else ""
        return f"{len(self.samples)} frames at {self.rate:g} Hz ({self.rate_source}){dropped}"


def _error(path, message: str) -> LiveLinkFormatError:
    return LiveLinkFormatError(f"{path}: {message}")


def is_livelink_header(first_line: str) -> bool:
    """Whether a CSV's first line is a Live Link header (either form)."""
    columns = [c.strip().lower() for c in first_line.split(",")[:2]]
    return columns in (["timecode", "blendshapecount"], ["frame_number", "subframe"])


def sniff(path) -> bool:
    """Whether the file at ``path`` starts with a Live Link header (False when it cannot be read)."""
    try:
        with open(path, encoding="utf-8-sig", newline="") as handle:
            return is_livelink_header(handle.readline())
    except (OSError, UnicodeDecodeError):
        return False


def read(path, rate: float | None = None) -> LiveLinkTake:
    """Read either Live Link form (see the module doc). ``rate`` (Hz) overrides the inferred or assumed rate."""
    if rate is not None and not (math.isfinite(rate) and rate > 0):
        raise _error(path, f"the rate override must be a positive number of Hz, got {rate}")
    try:
        text = Path(path).read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as error:
        raise _error(path, f"cannot read the file ({getattr(error, 'strerror', None) or error})") from None
    try:
        rows = [(number, row) for number, row in enumerate(csv.reader(io.StringIO(text, newline="")), start=1)
                if any(cell.strip() for cell in row)]
    except csv.Error as error:
        raise _error(path, f"not a readable CSV ({error})") from None
    if not rows:
        raise _error(path, "the file is empty")
    header_line, header = rows[0]
    columns = [cell.strip() for cell in header]
    lowered = [c.lower() for c in columns]
    if lowered[:2] == ["timecode", "blendshapecount"]:
        form = "app"
    elif lowered[:2] == ["frame_number", "subframe"]:
        form = "frame_number"
    else:
        raise _error(path, "not a Live Link Face CSV: the header must start with 'Timecode,BlendShapeCount' (the "
                           "app's form) or 'frame_number,subframe'")
    position = {}
    for index, name in enumerate(lowered):
        if name in position:
            raise _error(path, f"column {columns[index]!r} appears twice in the header")
        position[name] = index
    wanted = [name[0].upper() + name[1:] for name in ARKIT_NAMES]
    missing = [name for name in wanted if name.lower() not in position]
    if missing:
        raise _error(path, f"missing blendshape column{'s' * (len(missing) > 1)}: {', '.join(missing[:8])}"
                           f"{' ...' if len(missing) > 8 else ''}")
    data = rows[1:]
    if not data:
        raise _error(path, "the file has a header but no rows")
    warnings = []
    value_columns = wanted + [c for c in HEAD_COLUMNS + EYE_COLUMNS if c.lower() in position]
    absent = [c for c in HEAD_COLUMNS + EYE_COLUMNS if c.lower() not in position]
    if absent:
        warnings.append(f"no {', '.join(absent)} column{'s' * (len(absent) > 1)}: read as 0")
    values = np.empty((len(data), len(value_columns)))
    indices = [position[c.lower()] for c in value_columns]
    for row_index, (line, row) in enumerate(data):
        if len(row) < len(columns):
            raise _error(path, f"line {line}: {len(row)} cells, the header has {len(columns)}")
        for out, (name, column) in enumerate(zip(value_columns, indices, strict=True)):
            values[row_index, out] = _number(path, row[column], line, name)
    found = dict(zip(value_columns, values.T, strict=True))
    zeros = np.zeros(len(data))
    head = np.stack([found.get(c, zeros) for c in HEAD_COLUMNS], axis=1)
    eyes = np.stack([found.get(c, zeros) for c in EYE_COLUMNS], axis=1)
    weights = values[:, :len(wanted)]
    if form == "app":
        times, start = _times(path, data, position["timecode"])
        samples, rate, source = _samples_from_times(path, data, times, rate)
    else:
        start = ""
        frames = np.array([_integer(path, row[position["frame_number"]], line, "frame_number")
                           for line, row in data])
        steps = np.diff(frames)
        if (steps <= 0).any():
            bad = int(np.flatnonzero(steps <= 0)[0]) + 1
            raise _error(path, f"line {data[bad][0]}: frame_number {frames[bad]} does not follow "
                               f"{frames[bad - 1]} (frame numbers must increase)")
        samples = frames - frames[0]
        source = "override" if rate is not None else "assumed: the file has no timecodes"
        rate = float(rate) if rate is not None else DEFAULT_RATE
    return LiveLinkTake(weights=weights, head=head, eyes=eyes, samples=samples.astype(np.int64), rate=rate,
                        rate_source=source, form=form, start_timecode=start, source_path=str(path),
                        warnings=warnings)


def _number(path, text: str, line: int, column: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise _error(path, f"line {line}, column {column}: {text.strip()!r} is not a number") from None
    if not math.isfinite(value):
        raise _error(path, f"line {line}, column {column}: {text.strip()!r} is not finite")
    return value


def _integer(path, text: str, line: int, column: str) -> int:
    value = _number(path, text, line, column)
    if value != int(value):
        raise _error(path, f"line {line}, column {column}: {text.strip()!r} is not a whole frame number")
    return int(value)


def _times(path, data, column: int) -> tuple[np.ndarray, str]:
    """Seconds of each row's timecode, and the first timecode as written."""
    parts = []
    for line, row in data:
        match = _TIMECODE.match(row[column].strip())
        if not match:
            raise _error(path, f"line {line}: timecode {row[column].strip()!r} is not HH:MM:SS:FF.mmm")
        hours, minutes, seconds, frame = (int(g) for g in match.groups()[:4])
        if minutes > 59 or seconds > 59:
            raise _error(path, f"line {line}: timecode {row[column].strip()!r} has minutes or seconds past 59")
        fraction = float("0." + match.group(5)) if match.group(5) else 0.0
        parts.append((hours * 3600 + minutes * 60 + seconds, frame + fraction))
    largest = max(frame for _, frame in parts)
    timecode_rate = next((r for r in STANDARD_RATES if r > math.floor(largest)), math.floor(largest) + 1.0)
    times = np.array([whole + frame / timecode_rate for whole, frame in parts])
    return times, data[0][1][column].strip()


def _samples_from_times(path, data, times, rate):
    steps = np.diff(times)
    if (steps <= 0).any():
        bad = int(np.flatnonzero(steps <= 0)[0]) + 1
        raise _error(path, f"line {data[bad][0]}: timecode {data[bad][1][0].strip()} does not come after "
                           f"{data[bad - 1][1][0].strip()} (timecodes must increase)")
    if rate is not None:
        source = "override"
    elif steps.size == 0:
        rate, source = DEFAULT_RATE, "assumed: one row gives no step"
    else:
        rate = 1.0 / float(np.median(steps))
        standard = min(STANDARD_RATES, key=lambda r: abs(r - rate))
        if abs(standard - rate) <= SNAP_TOLERANCE * standard:
            rate = standard
        source = "inferred from the timecodes"
    samples = np.rint((times - times[0]) * rate).astype(np.int64)
    repeats = np.flatnonzero(np.diff(samples) <= 0)
    if repeats.size:
        bad = int(repeats[0]) + 1
        raise _error(path, f"line {data[bad][0]}: timecode {data[bad][1][0].strip()} falls on the same "
                           f"{rate:g} Hz frame as the row before (is the rate right?)")
    return samples, float(rate), source


def format_timecode(seconds: float, rate: int) -> str:
    """``HH:MM:SS:FF.mmm`` at a whole timecode rate of ``rate`` frames per second (.mmm the frame's fraction)."""
    total = seconds * rate
    frames = math.floor(total + 1e-6)
    fraction = min(max(total - frames, 0.0), 0.999)
    whole_seconds, frame = divmod(int(frames), int(rate))
    hours, rest = divmod(whole_seconds, 3600)
    minutes, secs = divmod(rest, 60)
    return f"{hours:02d}:{minutes:02d}:{secs:02d}:{frame:02d}.{int(round(fraction * 1000)):03d}"


def write(path, weights, rate: float, *, head=None, eyes=None, samples=None, start_seconds: float = 0.0) -> None:
    """Write the app's form. ``weights`` (R, 52) in ``ARKIT_NAMES`` order; ``head`` (R, 3) and ``eyes`` (R, 6)
    radians (zero when None); ``samples`` (R,) sample indices (default 0..R-1: a gap in them is a dropped frame).
    The timecode rate is ``rate`` (a whole number of Hz), so each row's timecode is a whole frame."""
    weights = np.asarray(weights, dtype=np.float64)
    if weights.ndim != 2 or weights.shape[1] != len(ARKIT_NAMES):
        raise ValueError(f"weights must be (rows, {len(ARKIT_NAMES)}), got {weights.shape}")
    if not (math.isfinite(rate) and rate > 0 and float(rate).is_integer()):
        raise ValueError(f"the Live Link timecode needs a whole number of frames per second, got {rate}")
    rows = weights.shape[0]
    head = np.zeros((rows, 3)) if head is None else np.asarray(head, dtype=np.float64)
    eyes = np.zeros((rows, 6)) if eyes is None else np.asarray(eyes, dtype=np.float64)
    samples = np.arange(rows) if samples is None else np.asarray(samples)
    if head.shape != (rows, 3) or eyes.shape != (rows, 6) or samples.shape != (rows,):
        raise ValueError("head (R, 3), eyes (R, 6) and samples (R,) must match the weights' rows")
    if not (np.isfinite(weights).all() and np.isfinite(head).all() and np.isfinite(eyes).all()):
        raise ValueError("Live Link weights and rotations must be finite (leave dropped frames out)")
    order = [ARKIT_NAMES.index(name[0].lower() + name[1:]) for name in APP_WEIGHT_ORDER]
    table = np.concatenate([weights[:, order], head, eyes], axis=1)
    header = ",".join(("Timecode", "BlendShapeCount") + APP_WEIGHT_ORDER + HEAD_COLUMNS + EYE_COLUMNS)
    count = len(APP_WEIGHT_ORDER) + len(HEAD_COLUMNS) + len(EYE_COLUMNS)
    lines = [header]
    for sample, row in zip(samples, table, strict=True):
        timecode = format_timecode(start_seconds + int(sample) / rate, int(rate))
        lines.append(f"{timecode},{count}," + ",".join(f"{v:.9g}" for v in row))
    write_atomically(path, [("\n".join(lines) + "\n").encode("utf-8")])   # the user's umask, never half a file
