"""Facial marker takes and their file formats (C3D, TRC, CSV). No bpy.

``read(path)`` and ``write(take, path)`` choose the format from the extension (``.c3d``, ``.trc``,
``.csv``, any case). Every take in memory is in metres with NaN for a missing marker; ``source_units``
remembers what the file used.

Reading is strict and has one failure mode: any malformed, truncated or unreadable file (including one
that cannot be opened) raises :class:`MocapFormatError` whose message starts with the path and names the
problem. In every format a coordinate that is infinite, or beyond the float32 range once in metres (Blender
keys are float32), is refused. Writing a take that a format cannot hold (a label too long for C3D, a tab
inside a TRC label, an infinite coordinate, ...) raises a plain ``ValueError``.

A marker is either present or missing as a whole: a frame where any of its three coordinates is missing
becomes NaN in all three, in every reader.

C3D
    The ``c3d`` package parses the header and the parameters, from an in-memory copy of the header and the
    declared parameter blocks only (so a corrupt parameter offset cannot make it read the rest of the file); the
    point block is then decoded here in numpy, a few megabytes at a time: float32 and scaled int16 storage, Intel,
    DEC (VAX F-floating, decoded exactly: the ``c3d`` package turns DEC 0.0 into -1.7e38) and MIPS (big-endian)
    processors, analog samples skipped by their stride, camera masks ignored. A residual word whose sign is set
    (-1) marks a gap; a NaN coordinate is missing too, as in the text formats.

    Everything is checked before anything is decoded: the header and POINT:USED, ANALOG:USED x rate and the
    header's analog words, POINT:DATA_START and the header's data block, the storage format (the sign of the
    header's scale and of POINT:SCALE) must agree; the data block must start after the parameter section;
    frames x (4 x points + analog words) x word size must fit the file. A present point whose coordinate is
    infinite or beyond float32 once in metres, or a non-finite residual word, is refused. :func:`read_header`
    answers (labels, frames, first frame, rate, units) from the header and parameters alone.

    POINT:UNITS (mm, cm, dm, m, in) is converted to metres; a file without POINT:UNITS is taken to be in
    millimetres (the convention of every capture system) and says so in ``take.metadata["warnings"]``. Labels
    continue in POINT:LABELS2, LABELS3, ... when a file has more than 255 points. The frame range comes from
    TRIAL:ACTUAL_START_FIELD / ACTUAL_END_FIELD (two 16-bit words each) where present, else the header's
    16-bit fields, POINT:LONG_FRAMES or POINT:FRAMES (frame counts).

    ``write_c3d`` builds the whole file in numpy and writes it at once (to a temporary file, then renamed):
    float32 storage in millimetres by default (``units=`` picks another, ``point_scale`` > 0 int16 storage),
    Intel byte order by default (``processor="dec"`` or ``"mips"`` for the others), residual 0 for a present
    marker, and residual -1 with zero coordinates for a gap. Labels are chunked over POINT:LABELS, LABELS2, ...
    255 at a time. The first frame must be 1 .. 65535 (a 16-bit header field); labels are at most 125 bytes of
    UTF-8 (255 of them must fit one parameter).

TRC
    The tab-separated Motion Analysis / OpenSim format::

        PathFileType  4  (X/Y/Z)  name.trc
        DataRate  CameraRate  NumFrames  NumMarkers  Units  OrigDataRate  OrigDataStartFrame  OrigNumFrames
        60  60  1590  41  mm  60  1  1590
        Frame#  Time  Chin  <tab>  <tab>  Mouth_Up ...
                      X1  Y1  Z1  X2  Y2  Z2 ...
        <blank line>
        1  0  12.5  830.1  40.2 ...

    The rate is DataRate and the first frame is the first row's Frame#; frame numbers must be
    consecutive and NumFrames / NumMarkers must match the rows and labels found. An empty field (or
    ``nan``) is a gap. The Time column is checked to be numeric but not otherwise used. ``write_trc``
    writes millimetres by default and Time = (frame - 1) / rate, so frame 1 is time 0 as in C3D.

CSV
    Comma-separated, in metres, one row per frame::

        # rate=60
        frame,time,Chin_X,Chin_Y,Chin_Z,Mouth_Up_X,Mouth_Up_Y,Mouth_Up_Z
        1,0,0.0125,0.8301,0.0402,0.0131,0.8421,0.0463
        2,0.0166666667,,,,0.0132,0.8422,0.0464

    Lines starting with ``#`` before the header row are comments; ``# rate=<Hz>`` gives the rate
    exactly (``write_csv`` always writes it, so one-frame takes round-trip). Without it the rate is
    inferred from the frame and time columns, (last frame - first frame) / (last time - first time),
    which needs at least two frames and strictly increasing times. Frame numbers must be consecutive.
    An empty field or ``nan`` is a gap. Labels are quoted by the usual CSV rules when they need it.

Text rows are parsed in one pass by numpy's C parser (empty fields turned into ``nan`` first); when it refuses
a block, the row-by-row parser runs instead, to accept what it accepts and otherwise to name the line.

Text writers print 9 significant digits, enough to restore every float32 exactly, so read -> write ->
read keeps positions to float32 precision in every format (and rewriting a take read from a file gives
the same numbers back).
"""

from __future__ import annotations

import contextlib
import csv
import io
import itertools
import math
import os
import struct
import tempfile
import warnings
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import c3d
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


@dataclass
class TakeHeader:
    """What a file says about its take, read without decoding the frames (:func:`read_header`)."""

    labels: list[str]
    n_frames: int
    first_frame: int
    rate: float
    source_units: str = "m"
    warnings: list[str] = field(default_factory=list)

    @property
    def last_frame(self) -> int:
        return self.first_frame + self.n_frames - 1


METRES_PER_UNIT = {"mm": 1e-3, "cm": 1e-2, "dm": 1e-1, "m": 1.0, "in": 0.0254}

# 9 significant digits restore any float32 exactly; more would only print float64 noise.
NUMBER_FORMAT = "%.9g"
# Blender keys and the formats store float32: a coordinate beyond this (in metres) cannot be kept.
FLOAT32_MAX = float(np.finfo(np.float32).max)


def read(path) -> Take:
    """Read a take from a ``.c3d``, ``.trc`` or ``.csv`` file (extension in any case)."""
    return _format_for(path).read(path)


def read_header(path) -> TakeHeader:
    """Labels, frame count, first frame, rate and units of a ``.c3d``, ``.trc`` or ``.csv`` file, without
    decoding its frames: a C3D's header and parameters, a TRC's header lines and first row, a CSV's header and
    its first and last rows. Cheap on any file size, so a caller can check the frame range before ``read``.
    The same :class:`MocapFormatError` as ``read`` for what it looks at; ``read`` checks the rest."""
    return _format_for(path).read_header(path)


def write(take: Take, path) -> None:
    """Write a take as ``.c3d``, ``.trc`` or ``.csv``, chosen by the extension of ``path``."""
    _format_for(path).write(take, path)


# ----------------------------------------------------------------------------------------------
# Shared checks


@contextmanager
def _as_format_error(path, format_name: str):
    """Turn every failure while reading ``path`` into a MocapFormatError that names the file."""
    try:
        yield
    except MocapFormatError as error:
        raise MocapFormatError(f"{path}: {error}") from error
    except OSError as error:
        raise MocapFormatError(f"{path}: cannot read the file ({error.strerror or error})") from error
    except UnicodeDecodeError as error:
        raise MocapFormatError(
            f"{path}: {format_name} text is not UTF-8 (byte {error.start}: {error.reason})") from error
    except Exception as error:  # noqa: BLE001 -- the whole point: nothing else may escape a reader
        raise MocapFormatError(
            f"{path}: malformed {format_name} file ({type(error).__name__}: {error})") from error


def _metres_per(units: str) -> float:
    try:
        return METRES_PER_UNIT[units]
    except KeyError:
        known = ", ".join(METRES_PER_UNIT)
        raise MocapFormatError(f"unknown units {units!r} (expected one of {known})") from None


def _check_rate(rate: float, where: str) -> float:
    rate = float(rate)
    if not math.isfinite(rate) or rate <= 0:
        raise MocapFormatError(f"{where} must be a positive number of Hz, got {rate}")
    return rate


def _check_labels(labels: list[str]) -> None:
    seen = set()
    for index, label in enumerate(labels):
        if not label:
            raise MocapFormatError(f"marker {index + 1} has an empty label")
        if label in seen:
            raise MocapFormatError(f"duplicate marker label {label!r}")
        seen.add(label)


def _mark_whole_markers_missing(positions: np.ndarray) -> np.ndarray:
    """A marker with any missing coordinate is missing as a whole; a coordinate that is infinite, or beyond the
    float32 range once in metres (Blender keys are float32), is malformed."""
    with np.errstate(invalid="ignore"):
        outside = np.abs(positions) > FLOAT32_MAX
    if outside.any():  # (NaN compares False: a gap)
        frame, marker, axis = np.argwhere(outside)[0]
        value = positions[frame, marker, axis]
        kind = "infinite coordinate value" if np.isinf(value) else "coordinate outside the float32 range"
        raise MocapFormatError(f"{kind} {value:g} m (frame index {frame}, marker {marker + 1}, axis "
                               f"{'XYZ'[axis]})")
    nan = np.isnan(positions)
    positions[nan[..., 0] | nan[..., 1] | nan[..., 2]] = np.nan    # three slices beat any(axis=2) on (F, M, 3)
    return positions


def _check_writable(take: Take, path) -> None:
    if take.n_frames == 0 or take.n_markers == 0:
        raise ValueError(f"cannot write {path}: take has {take.n_frames} frames and {take.n_markers} markers")
    if np.isinf(take.positions).any():
        raise ValueError(f"cannot write {path}: take has infinite coordinates")
    try:
        _check_labels(take.labels)
    except MocapFormatError as error:
        raise ValueError(f"cannot write {path}: {error}") from None


def _check_consecutive_frames(frame_numbers: np.ndarray) -> int:
    """First frame number of rows that must count up by one (a take has no holes in time)."""
    if not np.all(frame_numbers == np.round(frame_numbers)) or np.abs(frame_numbers).max() > 2**53:
        raise MocapFormatError("frame numbers must be whole numbers")
    steps = np.diff(frame_numbers)
    if np.any(steps != 1):
        row = int(np.flatnonzero(steps != 1)[0]) + 1
        raise MocapFormatError(
            f"frame numbers must count up by one: row {row + 1} has frame {frame_numbers[row]:g} "
            f"after {frame_numbers[row - 1]:g}")
    return int(frame_numbers[0])


def _parse_number(text: str, where: str) -> float:
    """A numeric field; empty means missing."""
    try:
        return float(text)
    except ValueError:
        if not text.strip():
            return math.nan
        raise MocapFormatError(f"{where}: non-numeric value {text.strip()[:40]!r}") from None


def _format_rows(frame_numbers: np.ndarray, times: np.ndarray, values_in_units: np.ndarray,
                 delimiter: str) -> str:
    """Text rows ``frame, time, x1, y1, z1, ...``; a missing value is an empty field."""
    n_values = values_in_units.shape[1]
    row_format = delimiter.join(["%d", NUMBER_FORMAT] + [NUMBER_FORMAT] * n_values) + "\n"
    lines = [row_format % (frame, time, *values)
             for frame, time, values in zip(frame_numbers.tolist(), times.tolist(), values_in_units.tolist(),
                                            strict=True)]
    # %g prints NaN as "nan"; the formats store a gap as an empty field.
    return "".join(lines).replace("nan", "")


def _umask() -> int:
    mask = os.umask(0o022)      # the only way to read it is to set it: put it straight back
    os.umask(mask)
    return mask


def write_atomically(path, pieces) -> None:
    """Write byte pieces to a temporary file beside ``path``, then rename it: never a half-written file."""
    path = Path(path)
    if not path.parent.is_dir():        # named here: mkstemp's own error names a random temporary file
        raise FileNotFoundError(f"the folder {path.parent} does not exist")
    handle, temporary = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        # mkstemp makes the file 0600; the written file gets what open() would give it: 0666 less the umask.
        os.chmod(temporary, 0o666 & ~_umask())
        with os.fdopen(handle, "wb") as out:
            for piece in pieces:
                out.write(piece if isinstance(piece, (bytes, bytearray)) else memoryview(piece).cast("B"))
        os.replace(temporary, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(temporary)
        raise


def _text(path) -> str:
    # utf-8-sig: spreadsheet tools often prefix a byte-order mark.
    return Path(path).read_bytes().decode("utf-8-sig")


# ----------------------------------------------------------------------------------------------
# C3D

C3D_BLOCK = 512
C3D_MAGIC = 0x50
C3D_PROCESSORS = {c3d.PROCESSOR_INTEL: "intel", c3d.PROCESSOR_DEC: "dec", c3d.PROCESSOR_MIPS: "mips"}
C3D_PROCESSOR_CODES = {name: code for code, name in C3D_PROCESSORS.items()}
C3D_LABELS_PER_PARAMETER = 255  # dimensions are bytes, so POINT:LABELS holds at most 255 entries
C3D_MAX_LABEL_BYTES = 125  # 255 labels x 125 bytes keeps a parameter under its 16-bit size field
C3D_MAX_FIRST_FRAME = 65535  # the header's first-frame field is 16-bit
C3D_MAX_PARAMETER_BLOCKS = 255  # the parameter section's block count is one byte
# Header words 1..12 (after the parameter block and magic bytes); floats kept raw, decoded per processor.
C3D_HEADER_FORMAT = "BBHHHHH4sHH4s"
# Point data is decoded in pieces of about this many bytes, so the temporary raw copy stays small.
C3D_DECODE_BYTES = 2 << 20


def read_c3d(path) -> Take:
    """Read a C3D file: points in metres, NaN for negative residuals, analog channels skipped."""
    with _as_format_error(path, "C3D"):
        layout = _c3d_layout(path)
        positions = _c3d_points(path, layout, _metres_per(layout.units))
        return Take(labels=layout.labels, positions=positions, rate=layout.rate, first_frame=layout.first_frame,
                    source_units=layout.units, source_path=str(path), metadata={"warnings": layout.warnings})


def read_c3d_header(path) -> TakeHeader:
    """A C3D's take description from its header and parameters, all checked, no frame decoded."""
    with _as_format_error(path, "C3D"):
        layout = _c3d_layout(path)
        return TakeHeader(labels=layout.labels, n_frames=layout.n_frames, first_frame=layout.first_frame,
                          rate=layout.rate, source_units=layout.units, warnings=layout.warnings)


@dataclass(frozen=True)
class _C3dLayout:
    """Where a C3D file's points are and how they are stored, checked against the file before any frame is read."""

    processor: str
    labels: list[str]
    units: str
    rate: float
    first_frame: int
    n_frames: int
    n_points: int
    scale: float              # negative: float32 storage; positive: int16 times this
    analog_words: int         # analog words per frame, skipped
    data_start: int           # byte offset of the first frame
    warnings: list[str]

    @property
    def is_float(self) -> bool:
        return self.scale < 0

    @property
    def word_bytes(self) -> int:
        return 4 if self.is_float else 2

    @property
    def frame_words(self) -> int:
        return 4 * self.n_points + self.analog_words


class _ParameterReader(c3d.Reader):
    """py-c3d's header and parameter parser without its consistency assertions: they compare floats that py-c3d
    decodes wrongly for DEC files (DEC 0.0 becomes -1.7e38). :func:`_c3d_layout` checks the layout instead."""

    def _check_metadata(self):
        pass


def _c3d_layout(path) -> _C3dLayout:
    """Header and parameters of a C3D, validated. Reads at most the header and the declared parameter blocks."""
    file_size = os.path.getsize(path)
    if file_size < 2 * C3D_BLOCK:
        raise MocapFormatError(
            f"not a C3D file: {file_size} bytes is shorter than a C3D header and parameter block")
    with open(path, "rb") as handle:
        header = handle.read(C3D_BLOCK)
        if header[1] != C3D_MAGIC:
            raise MocapFormatError(
                f"not a C3D file: byte 2 is 0x{header[1]:02x}, a C3D header has 0x{C3D_MAGIC:02x}")
        parameter_start = (header[0] - 1) * C3D_BLOCK
        if header[0] < 2 or parameter_start + 4 > file_size:
            raise MocapFormatError(f"C3D header points to parameter block {header[0]}, which is not in the file")
        handle.seek(parameter_start)
        section_header = handle.read(4)
        n_blocks, processor_code = section_header[2], section_header[3]
        if processor_code not in C3D_PROCESSORS:
            raise MocapFormatError(
                f"unknown C3D processor type {processor_code} (84 Intel, 85 DEC or 86 MIPS)")
        parameter_end = parameter_start + n_blocks * C3D_BLOCK
        if n_blocks == 0 or parameter_end > file_size:
            raise MocapFormatError(f"C3D parameter section declares {n_blocks} blocks from block {header[0]}, "
                                   f"which do not fit the file ({file_size} bytes)")
        # py-c3d reads from a copy of the header and the declared parameter blocks only: a corrupt offset
        # inside them cannot make it read the rest of the file.
        handle.seek(C3D_BLOCK)
        bounded = header + handle.read(parameter_end - C3D_BLOCK)
    processor = C3D_PROCESSORS[processor_code]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        reader = _ParameterReader(io.BytesIO(bounded))
    messages = [str(warning.message).strip() for warning in caught]
    return _checked_layout(reader, header, processor, parameter_end, file_size, messages)


def _checked_layout(reader, header: bytes, processor: str, parameter_end: int, file_size: int,
                    messages: list[str]) -> _C3dLayout:
    order = ">" if processor == "mips" else "<"
    (_, _, header_points, header_analog_words, header_first, header_last, _, header_scale, data_block,
     _, header_rate) = struct.unpack(order + C3D_HEADER_FORMAT, header[:24])

    n_points = _c3d_int(reader, "POINT:USED", header_points)
    if n_points != header_points:
        raise MocapFormatError(f"C3D sizes disagree: the header has {header_points} points, "
                               f"POINT:USED {n_points}")
    if n_points == 0:
        raise MocapFormatError("C3D file has no points (POINT:USED is 0)")
    scale = _c3d_float(reader, "POINT:SCALE", header_scale, processor)
    header_scale_value = float(_decode_c3d_floats(header_scale, processor)[0])
    if not math.isfinite(scale) or scale == 0:
        raise MocapFormatError(f"invalid POINT:SCALE {scale}")
    if (scale < 0) != (header_scale_value < 0):
        raise MocapFormatError(f"C3D storage disagrees: the header scale {header_scale_value:g} and POINT:SCALE "
                               f"{scale:g} say different formats (negative = float, positive = integer)")
    rate = _check_rate(_c3d_float(reader, "POINT:RATE", header_rate, processor), "POINT:RATE")

    analog_channels = _c3d_int(reader, "ANALOG:USED", 0)
    analog_words = 0
    if analog_channels:
        analog_rate = _c3d_float(reader, "ANALOG:RATE", None, processor)
        if not math.isfinite(analog_rate) or analog_rate < 0:
            raise MocapFormatError(f"invalid ANALOG:RATE {analog_rate}")
        analog_words = analog_channels * int(analog_rate / rate)
    if analog_words != header_analog_words and analog_words <= 0xFFFF:
        raise MocapFormatError(f"C3D sizes disagree: the header has {header_analog_words} analog samples per "
                               f"frame, ANALOG:USED and ANALOG:RATE give {analog_words}")

    data_start_parameter = _c3d_int(reader, "POINT:DATA_START", data_block)
    if data_start_parameter != data_block:
        raise MocapFormatError(f"C3D sizes disagree: the header puts the data at block {data_block}, "
                               f"POINT:DATA_START at block {data_start_parameter}")
    data_start = (data_block - 1) * C3D_BLOCK
    if data_start < parameter_end:
        raise MocapFormatError(f"C3D data block {data_block} overlaps the header or the parameter section "
                               f"(which ends at block {parameter_end // C3D_BLOCK})")

    first_frame, last_frame = _c3d_frame_range(reader, header_first, header_last, processor)
    n_frames = last_frame - first_frame + 1
    if n_frames <= 0:
        raise MocapFormatError(f"C3D file has no frames (first frame {first_frame}, last {last_frame})")
    word_bytes = 4 if scale < 0 else 2
    needed = n_frames * word_bytes * (4 * n_points + analog_words)
    available = file_size - data_start
    if needed > available:
        raise MocapFormatError(
            f"C3D file is truncated or its header is corrupt: {n_frames} frames of {n_points} points "
            f"need {needed} bytes of data, the file has {max(available, 0)}")

    labels = _c3d_labels(reader, n_points)
    _check_labels(labels)
    units, units_warning = _c3d_units(reader)
    if units_warning:
        messages.append(units_warning)
    return _C3dLayout(processor=processor, labels=labels, units=units, rate=rate, first_frame=first_frame,
                      n_frames=n_frames, n_points=n_points, scale=scale, analog_words=analog_words,
                      data_start=data_start, warnings=messages)


def _c3d_int(reader, key: str, default: int | None) -> int:
    parameter = reader.get(key)
    if parameter is None:
        if default is None:
            raise MocapFormatError(f"C3D file has no {key}")
        return int(default)
    if parameter.bytes_per_element not in (1, 2) or len(parameter.bytes) < abs(parameter.bytes_per_element):
        raise MocapFormatError(f"{key} is not an integer parameter")
    return int(parameter.uint8_value if parameter.bytes_per_element == 1 else parameter.uint16_value)


def _c3d_float(reader, key: str, header_raw: bytes | None, processor: str) -> float:
    """A float parameter (or the header's copy of it), decoded for the file's processor."""
    parameter = reader.get(key)
    if parameter is None:
        if header_raw is None:
            raise MocapFormatError(f"C3D file has no {key}")
        raw = header_raw
    else:
        if parameter.bytes_per_element != 4 or len(parameter.bytes) < 4:
            raise MocapFormatError(f"{key} is not a float parameter")
        raw = parameter.bytes[:4]
    return float(_decode_c3d_floats(raw, processor)[0])


def _c3d_frame_range(reader, header_first: int, header_last: int, processor: str) -> tuple[int, int]:
    """First and last frame: TRIAL:ACTUAL_START/END_FIELD (two 16-bit words, low first) where present, since
    the header's 16-bit fields cannot count past 65535; else POINT:LONG_FRAMES or POINT:FRAMES (frame counts)."""
    first = header_first
    start_field = _c3d_words(reader, "TRIAL:ACTUAL_START_FIELD")
    if start_field is not None:
        first = start_field
    end_field = _c3d_words(reader, "TRIAL:ACTUAL_END_FIELD")
    if end_field is not None and end_field >= header_last:
        return first, end_field
    for key in ("POINT:LONG_FRAMES", "POINT:FRAMES"):
        parameter = reader.get(key)
        if parameter is None or len(parameter.bytes) < abs(parameter.bytes_per_element):
            continue
        if parameter.bytes_per_element == 4:
            count = _decode_c3d_floats(parameter.bytes[:4], processor)[0]
            if not math.isfinite(count):
                raise MocapFormatError(f"{key} is not a frame count: {count}")
            count = int(count)
        else:
            count = int(parameter.uint16_value)
        if first + count - 1 >= header_last:
            return first, first + count - 1
    return first, header_last


def _c3d_words(reader, key: str) -> int | None:
    parameter = reader.get(key)
    if parameter is None or parameter.bytes_per_element != 2 or len(parameter.bytes) < 4:
        return None
    low, high = parameter.uint16_array.ravel()[:2]
    return int(low) + (int(high) << 16)


def _decode_c3d_floats(raw, processor: str) -> np.ndarray:
    """float64 values of 32-bit floats in ``processor``'s format (raw bytes or an array of raw words)."""
    if processor == "dec":
        return _dec_to_float64(np.frombuffer(raw, dtype="<u4") if isinstance(raw, bytes) else raw)
    dtype = ">f4" if processor == "mips" else "<f4"
    values = np.frombuffer(raw, dtype=dtype) if isinstance(raw, bytes) else raw
    return values.astype(np.float64)


def _dec_to_float64(words: np.ndarray) -> np.ndarray:
    """DEC F-floating (VAX) words, read as little-endian uint32, as float64.

    A DEC float keeps its sign, 8-bit exponent and high mantissa in the first 16-bit word and the low mantissa in
    the second, and means 0.1m x 2^(e-128) = 1.m x 2^(e-129): with its halves swapped it reads as an IEEE float
    four times too large (exponent 2 higher). Exponent 0 is zero (sign 0) or a reserved operand (sign 1, NaN
    here). The usual case is an exact integer subtraction; exponents 1 and 2 (below 1e-38) go through ldexp.
    """
    words = np.asarray(words, dtype=np.uint32)
    ordered = (words >> 16) | (words << 16)
    exponent = (ordered >> 23) & 0xFF
    out = np.where(exponent > 2, ordered - np.uint32(2 << 23), 0).astype(np.uint32).view(np.float32)
    out = out.astype(np.float64)
    if (exponent <= 2).any():
        small = exponent <= 2
        sign = np.where(ordered[small] >> 31, -1.0, 1.0)
        mantissa = (ordered[small] & 0x7FFFFF) / float(1 << 23)
        e = exponent[small].astype(np.int64)
        value = np.where(e == 0, 0.0, sign * np.ldexp(1.0 + mantissa, e - 129))
        out[small] = np.where((e == 0) & (sign < 0), np.nan, value)
    return out


def _float64_to_dec_words(values) -> np.ndarray:
    """float values as DEC F-floating words (little-endian uint32 as stored). float32 subnormals (below 2^-126,
    far below any marker coordinate) become 0; values above DEC's largest (1.7e38) are refused."""
    ieee = np.asarray(values, dtype=np.float32)
    if not np.isfinite(ieee).all():
        raise ValueError("DEC floats cannot hold NaN or infinity")
    bits = ieee.view(np.uint32).astype(np.uint64)
    exponent = (bits >> 23) & 0xFF
    if (exponent >= 254).any():
        raise ValueError(f"value {ieee[exponent >= 254].ravel()[0]:g} is too large for a DEC float")
    ordered = np.where(exponent == 0, 0, bits + (2 << 23)).astype(np.uint32)
    return (ordered >> 16) | (ordered << 16)


def _c3d_labels(reader, n_points: int) -> list[str]:
    """POINT:LABELS continued by LABELS2, LABELS3, ... until there is one label per point."""
    labels: list[str] = []
    name, continuation = "POINT:LABELS", 2
    while len(labels) < n_points:
        parameter = reader.get(name)
        if parameter is None:
            raise MocapFormatError(f"C3D file has {n_points} points but only {len(labels)} labels")
        if parameter.bytes_per_element != -1:
            raise MocapFormatError(f"{name} is not a text parameter")
        labels.extend(str(label).strip() for label in np.ravel(parameter.string_array))
        name, continuation = f"POINT:LABELS{continuation}", continuation + 1
    return labels[:n_points]


def _c3d_units(reader) -> tuple[str, str]:
    """POINT:UNITS lower-cased, and a warning when it is absent and millimetres are assumed."""
    parameter = reader.get("POINT:UNITS")
    units = parameter.string_value.strip().lower() if parameter is not None else ""
    if not units:
        return "mm", "C3D file has no POINT:UNITS; millimetres assumed"
    return units, ""


def _c3d_points(path, layout: _C3dLayout, metres_per_unit: float) -> np.ndarray:
    """The point block decoded in numpy, a few large pieces at a time: (F, P, 3) metres, NaN for a gap."""
    order = ">" if layout.processor == "mips" else "<"
    if layout.is_float:
        dtype = np.dtype("<u4") if layout.processor == "dec" else np.dtype(order + "f4")
        factor = metres_per_unit
    else:
        dtype = np.dtype(order + "i2")
        factor = abs(layout.scale) * metres_per_unit
    positions = np.empty((layout.n_frames, layout.n_points, 3))
    frames_per_piece = max(1, C3D_DECODE_BYTES // (layout.frame_words * dtype.itemsize))
    with open(path, "rb") as handle:
        handle.seek(layout.data_start)
        for start in range(0, layout.n_frames, frames_per_piece):
            count = min(frames_per_piece, layout.n_frames - start)
            raw = np.fromfile(handle, dtype=dtype, count=count * layout.frame_words)
            if raw.size < count * layout.frame_words:
                raise MocapFormatError(f"C3D file ends inside frame {start + raw.size // layout.frame_words + 1} "
                                       f"of {layout.n_frames}")
            words = raw.reshape(count, layout.frame_words)[:, :4 * layout.n_points].reshape(count, -1, 4)
            with np.errstate(invalid="ignore", over="ignore"):    # signalling NaNs and overflows are checked
                if layout.is_float and layout.processor == "dec":
                    words = _dec_to_float64(words)
                # One pass over the piece while it is in cache: a finite sum means every word is finite (an
                # overflowing sum, or NaN in skipped analog words, only sends it to the exact checks).
                clean = not layout.is_float or math.isfinite(float(raw.sum() if words.base is raw else words.sum()))
                _decode_piece(words, factor, layout, start, positions[start:start + count], clean)
    return positions


def _decode_piece(words: np.ndarray, factor: float, layout: _C3dLayout, start: int, out: np.ndarray,
                  clean: bool) -> None:
    """(n, P, 4) stored words -> ``out`` (n, P, 3) metres, NaN for a gap; refuses a present point whose
    coordinate is infinite or beyond float32 in metres (a NaN coordinate is missing, as in the text formats).
    ``clean``: every word is known to be finite."""
    coordinates, residual = words[..., :3], words[..., 3]
    if layout.is_float:
        if not clean and not np.isfinite(residual).all():
            frame, point = np.argwhere(~np.isfinite(residual))[0]
            raise MocapFormatError(f"non-finite residual word for point {layout.labels[point]!r} at frame "
                                   f"{layout.first_frame + start + frame}")
        gaps = residual <= -1.0      # the word holds an integer: -1 (any negative integer) marks a gap
    else:
        gaps = residual < 0
    np.copyto(out, coordinates)                  # a plain cast, then in place: faster than a casting multiply
    if factor != 1.0:
        np.multiply(out, factor, out=out)
    largest_stored = FLOAT32_MAX if layout.is_float else 32768.0
    if not clean or largest_stored * factor > FLOAT32_MAX:
        gaps = _examine_points(out, gaps, layout, start)
    if gaps.any():
        out[gaps] = np.nan


def _examine_points(out: np.ndarray, gaps: np.ndarray, layout: _C3dLayout, start: int) -> np.ndarray:
    """Gaps extended to present points with a NaN coordinate; a present point beyond float32 is refused."""
    with np.errstate(invalid="ignore"):
        beyond = ~(np.abs(out) <= FLOAT32_MAX)            # NaN, infinite or too large
    nan = np.isnan(out)
    bad = (beyond & ~nan)
    bad = (bad[..., 0] | bad[..., 1] | bad[..., 2]) & ~gaps
    if bad.any():
        frame, point = np.argwhere(bad)[0]
        raise MocapFormatError(
            f"coordinate {out[frame, point].tolist()} m of point {layout.labels[point]!r} at frame "
            f"{layout.first_frame + start + frame} is infinite or beyond the float32 range")
    return gaps | nan[..., 0] | nan[..., 1] | nan[..., 2]


def write_c3d(take: Take, path, units: str = "mm", processor: str = "intel", point_scale: float = -1.0) -> None:
    """Write a C3D in ``units`` (default mm): float32 storage (``point_scale`` -1), or int16 times a positive
    ``point_scale``; Intel byte order by default (``processor`` "dec" or "mips" for the others). Gaps get
    residual -1 and zero coordinates. The whole file is built in memory and then written at once."""
    _check_writable(take, path)
    if units not in METRES_PER_UNIT:
        raise ValueError(f"cannot write {path}: unknown units {units!r}")
    if processor not in C3D_PROCESSOR_CODES:
        raise ValueError(f"cannot write {path}: unknown processor {processor!r} "
                         f"(expected {', '.join(C3D_PROCESSOR_CODES)})")
    if not (math.isfinite(point_scale) and point_scale != 0):
        raise ValueError(f"cannot write {path}: point_scale must be -1 (float) or a positive int16 scale")
    if not 1 <= take.first_frame <= C3D_MAX_FIRST_FRAME:
        raise ValueError(f"cannot write {path}: C3D first frame must be 1..{C3D_MAX_FIRST_FRAME}, "
                         f"got {take.first_frame}")
    if take.n_markers > 65535:
        raise ValueError(f"cannot write {path}: C3D holds at most 65535 points, take has {take.n_markers}")
    encoded_labels = [label.encode("utf-8") for label in take.labels]
    too_long = [label for label, raw in zip(take.labels, encoded_labels, strict=True) if len(raw) > C3D_MAX_LABEL_BYTES]
    if too_long:
        raise ValueError(f"cannot write {path}: C3D labels are at most {C3D_MAX_LABEL_BYTES} bytes, "
                         f"{too_long[0]!r} is longer")
    try:
        data = _c3d_point_block(take, units, processor, point_scale)
        parameters = _c3d_parameters(take, units, processor, point_scale, encoded_labels)
    except ValueError as error:
        raise ValueError(f"cannot write {path}: {error}") from None
    n_parameter_blocks = len(parameters) // C3D_BLOCK
    data_block = 2 + n_parameter_blocks
    order = ">" if processor == "mips" else "<"
    header = struct.pack(order + C3D_HEADER_FORMAT, 2, C3D_MAGIC, take.n_markers, 0, take.first_frame,
                         min(take.first_frame + take.n_frames - 1, 0xFFFF), 0,
                         _c3d_float_bytes(point_scale, processor), data_block, 0,
                         _c3d_float_bytes(take.rate, processor)).ljust(C3D_BLOCK, b"\0")
    write_atomically(path, [header, parameters, data, bytes(-len(data) % C3D_BLOCK)])


def _c3d_point_block(take: Take, units: str, processor: str, point_scale: float) -> np.ndarray:
    """(F, P, 4) stored words: x, y, z in ``units`` and the residual word (0 present, -1 gap)."""
    nan = np.isnan(take.positions)
    gaps = nan[..., 0] | nan[..., 1] | nan[..., 2]
    order = ">" if processor == "mips" else "<"
    if point_scale < 0:
        words = np.empty(take.positions.shape[:2] + (4,), dtype=np.float32)
        # Divided in float64 and rounded once into the float32 words: no full-size temporary.
        np.divide(take.positions, METRES_PER_UNIT[units], out=words[..., :3], casting="same_kind")
        words[..., 3] = 0.0
        if gaps.any():
            words[gaps] = (0.0, 0.0, 0.0, -1.0)
        with np.errstate(over="ignore", invalid="ignore"):
            if not math.isfinite(float(words.sum(dtype=np.float64))):
                raise ValueError("a coordinate is outside the float32 range")
        if processor == "dec":
            return _float64_to_dec_words(words)
        return words if processor == "intel" else words.astype(order + "f4")
    steps = np.rint(take.positions / (METRES_PER_UNIT[units] * point_scale))
    steps[gaps] = 0.0
    if np.abs(steps).max() > 32767:
        raise ValueError(f"a coordinate does not fit int16 storage at POINT:SCALE {point_scale:g}")
    words = np.empty(take.positions.shape[:2] + (4,), dtype=order + "i2")
    words[..., :3] = steps
    words[..., 3] = 0
    words[gaps, 3] = -1
    return words


def _c3d_float_bytes(values, processor: str) -> bytes:
    values = np.atleast_1d(np.asarray(values, dtype=np.float64))
    if processor == "dec":
        return _float64_to_dec_words(values).astype("<u4").tobytes()
    return values.astype(">f4" if processor == "mips" else "<f4").tobytes()


def _c3d_parameters(take: Take, units: str, processor: str, point_scale: float, labels: list[bytes],
                    data_block: int = 0) -> bytes:
    """The parameter section, padded to whole blocks: POINT, ANALOG (none) and TRIAL groups; POINT:DATA_START is
    ``data_block``, the block right after the section."""
    order = ">" if processor == "mips" else "<"

    def integers(*values):
        return 2, [len(values)] if len(values) > 1 else [], struct.pack(order + "H" * len(values), *values)

    def floats(value):
        return 4, [], _c3d_float_bytes(value, processor)

    def text(value: bytes):
        return -1, [len(value)], value

    def text_array(entries: list[bytes]):
        width = max(1, max(len(entry) for entry in entries))
        return -1, [width, len(entries)], b"".join(entry.ljust(width) for entry in entries)

    last_frame = take.first_frame + take.n_frames - 1
    point = [("USED", integers(take.n_markers)), ("SCALE", floats(point_scale)), ("RATE", floats(take.rate)),
             ("DATA_START", integers(data_block)), ("FRAMES", integers(min(take.n_frames, 0xFFFF))),
             ("UNITS", text(units.encode()))]
    if take.n_frames >= 0xFFFF:
        point.append(("LONG_FRAMES", floats(take.n_frames)))
    for name, entries in (("LABELS", labels), ("DESCRIPTIONS", [b""] * take.n_markers)):
        for index, chunk_start in enumerate(range(0, len(entries), C3D_LABELS_PER_PARAMETER)):
            chunk = entries[chunk_start:chunk_start + C3D_LABELS_PER_PARAMETER]
            point.append((name if index == 0 else f"{name}{index + 1}", text_array(chunk)))
    analog = [("USED", integers(0)), ("RATE", floats(0.0)), ("GEN_SCALE", floats(1.0))]
    trial = [("ACTUAL_START_FIELD", integers(take.first_frame & 0xFFFF, take.first_frame >> 16)),
             ("ACTUAL_END_FIELD", integers(last_frame & 0xFFFF, last_frame >> 16))]

    records = []
    for group_id, (group, parameters) in enumerate((("POINT", point), ("ANALOG", analog), ("TRIAL", trial)), 1):
        records.append(_c3d_record(order, group, -group_id, b""))
        for name, (element_bytes, dimensions, value) in parameters:
            body = struct.pack("bB", element_bytes, len(dimensions)) + bytes(dimensions) + value
            records.append(_c3d_record(order, name, group_id, body))
    section = b"".join(records)
    n_blocks = -(-(4 + len(section)) // C3D_BLOCK)
    if n_blocks > C3D_MAX_PARAMETER_BLOCKS:
        raise ValueError(f"the labels need {n_blocks} parameter blocks, C3D allows {C3D_MAX_PARAMETER_BLOCKS}")
    if data_block != 2 + n_blocks:     # the size does not depend on the value: build once more with it
        return _c3d_parameters(take, units, processor, point_scale, labels, data_block=2 + n_blocks)
    section = struct.pack("BBBB", 1, C3D_MAGIC, n_blocks, C3D_PROCESSOR_CODES[processor]) + section
    return section.ljust(n_blocks * C3D_BLOCK, b"\0")


def _c3d_record(order: str, name: str, group_id: int, body: bytes) -> bytes:
    """One group (negative id, body empty) or parameter record; the description is left empty."""
    encoded = name.encode()
    body = body + b"\0"                       # description length 0
    return struct.pack("bb", len(encoded), group_id) + encoded + struct.pack(order + "h", 2 + len(body)) + body


# ----------------------------------------------------------------------------------------------
# TRC

TRC_HEADER_KEYS = ("DataRate", "CameraRate", "NumFrames", "NumMarkers", "Units",
                   "OrigDataRate", "OrigDataStartFrame", "OrigNumFrames")


def read_trc(path) -> Take:
    """Read a TRC (PathFileType 4) file into metres."""
    with _as_format_error(path, "TRC"):
        # Only \n and \r end lines here; str.splitlines() would also split at \x1c, \u2028, ...
        lines = _text(path).replace("\r\n", "\n").replace("\r", "\n").split("\n")
        header = _trc_header(lines[:5])
        data_lines = [(number, line) for number, line in enumerate(lines[5:], start=6) if line.strip()]
        if len(data_lines) != header.n_frames:
            raise MocapFormatError(f"TRC header says NumFrames {header.n_frames} "
                                   f"but the file has {len(data_lines)} data rows")
        if header.n_frames == 0:
            raise MocapFormatError("TRC file has no frames")
        n_markers = len(header.labels)
        frame_numbers, _, values = _parse_lines(data_lines, "\t", 3 * n_markers)
        positions = values.reshape(header.n_frames, n_markers, 3) * _metres_per(header.source_units)
        return Take(labels=header.labels, positions=_mark_whole_markers_missing(positions), rate=header.rate,
                    first_frame=_check_consecutive_frames(frame_numbers), source_units=header.source_units,
                    source_path=str(path))


def _trc_header(lines: list[str], first_frame: int = 1) -> "TakeHeader":
    """The five TRC header lines, checked (``first_frame`` comes from the first data row)."""
    if len(lines) < 5 or not lines[0].startswith("PathFileType"):
        raise MocapFormatError("not a TRC file: it must start with a 'PathFileType' line "
                               "followed by header keys, values, marker names and X1/Y1/Z1 rows")
    header = dict(zip((key.strip() for key in lines[1].split("\t")),
                      (value.strip() for value in lines[2].split("\t")), strict=False))
    for key in ("DataRate", "NumFrames", "NumMarkers", "Units"):
        if key not in header:
            raise MocapFormatError(f"TRC header has no {key}")
    rate = _check_rate(_parse_number(header["DataRate"], "DataRate"), "DataRate")
    declared_frames = _trc_count(header, "NumFrames")
    declared_markers = _trc_count(header, "NumMarkers")
    units = header["Units"].lower()
    _metres_per(units)

    label_fields = lines[3].split("\t")
    if [name.strip() for name in label_fields[:2]] != ["Frame#", "Time"]:
        raise MocapFormatError("TRC line 4 must start with 'Frame#' and 'Time' before the marker names")
    labels = [name.strip() for name in label_fields[2:] if name.strip()]
    if len(labels) != declared_markers:
        raise MocapFormatError(f"TRC header says NumMarkers {declared_markers} "
                               f"but line 4 names {len(labels)} markers")
    if declared_markers == 0:
        raise MocapFormatError("TRC file has no markers")
    _check_labels(labels)
    coordinate_names = [name for name in lines[4].split("\t") if name.strip()]
    if len(coordinate_names) != 3 * declared_markers:
        raise MocapFormatError(f"TRC line 5 must name X/Y/Z for {declared_markers} markers, "
                               f"found {len(coordinate_names)} names")
    return TakeHeader(labels=labels, n_frames=declared_frames, first_frame=first_frame, rate=rate,
                      source_units=units)


def read_trc_header(path) -> TakeHeader:
    """The TRC header lines and the first data row's frame number (NumFrames is taken as it says)."""
    with _as_format_error(path, "TRC"), open(path, encoding="utf-8-sig", newline="") as handle:
        lines, first_row = [], None
        for line in _text_lines(handle):
            if len(lines) < 5:
                lines.append(line)
            elif line.strip():
                first_row = line
                break
        header = _trc_header(lines)
        if header.n_frames == 0 or first_row is None:
            raise MocapFormatError("TRC file has no frames")
        header.first_frame = _frame_number(first_row.split("\t")[0], "first data row")
        return header


def _text_lines(handle):
    """Lines of a text file opened with newline="" (which splits at \n, \r\n and \r), without their ends."""
    return (line.rstrip("\r\n") for line in handle)


def _frame_number(text: str, where: str) -> int:
    frame = _parse_number(text, where)
    if not (math.isfinite(frame) and frame == round(frame)):
        raise MocapFormatError(f"{where}: frame numbers must be whole numbers, got {text.strip()[:40]!r}")
    return int(frame)


def _trc_count(header: dict, key: str) -> int:
    value = _parse_number(header[key], key)
    if not (math.isfinite(value) and value >= 0 and value == int(value)):
        raise MocapFormatError(f"TRC {key} must be a whole number, got {header[key]!r}")
    return int(value)


def _parse_lines(numbered_lines: list[tuple[int, str]], delimiter: str, n_values: int):
    """Frame numbers, times and (rows, n_values) floats of ``frame, time, values...`` lines; empty = NaN.

    numpy's C parser reads the whole block at once (empty fields become ``nan`` first); when it refuses, the
    row-by-row parser below runs instead, to accept what it accepts (blank trailing fields) and otherwise to
    name the line and the problem.
    """
    n_columns = 2 + n_values
    try:
        table = _bulk_table([line for _, line in numbered_lines], delimiter)
    except ValueError:
        table = None
    if table is None or table.shape != (len(numbered_lines), n_columns) or \
            not np.isfinite(table[:, :2]).all():
        return _parse_text_rows([(number, line.split(delimiter)) for number, line in numbered_lines], n_values)
    return table[:, 0], table[:, 1], table[:, 2:]


def _bulk_table(lines: list[str], delimiter: str) -> np.ndarray:
    """numpy's C parser over the lines as they are (no joined copy of the text), empty fields made ``nan``."""
    twice, filled = delimiter + delimiter, f"{delimiter}nan{delimiter}"

    def fill(line: str) -> str:
        if twice in line:                      # runs of empty fields: each pass fills every other one
            line = line.replace(twice, filled).replace(twice, filled)
        if line.startswith(delimiter):
            line = "nan" + line
        return line + "nan" if line.endswith(delimiter) else line

    return np.loadtxt([fill(line) for line in lines], delimiter=delimiter, comments=None, dtype=np.float64,
                      ndmin=2)


def _parse_text_rows(rows: list[tuple[int, list[str]]], n_values: int):
    """Frame numbers, times and (rows, n_values) floats of ``frame, time, values...`` rows; empty = NaN."""
    frame_numbers = np.empty(len(rows))
    times = np.empty(len(rows))
    values = np.empty((len(rows), n_values))
    for row_index, (line_number, fields) in enumerate(rows):
        where = f"line {line_number}"
        if len(fields) < 2 + n_values or any(extra.strip() for extra in fields[2 + n_values:]):
            raise MocapFormatError(f"{where}: expected frame, time and {n_values} values, "
                                   f"found {len(fields)} fields")
        frame_numbers[row_index] = _parse_number(fields[0], where)
        times[row_index] = _parse_number(fields[1], where)
        if not (math.isfinite(frame_numbers[row_index]) and math.isfinite(times[row_index])):
            raise MocapFormatError(f"{where}: frame and time must be finite numbers")
        values[row_index] = [_parse_number(text, where) for text in fields[2:2 + n_values]]
    return frame_numbers, times, values


def write_trc(take: Take, path, units: str = "mm") -> None:
    """Write a TRC (PathFileType 4) file in ``units`` (default mm)."""
    _check_writable(take, path)
    if units not in METRES_PER_UNIT:
        raise ValueError(f"cannot write {path}: unknown units {units!r}")
    bad = [label for label in take.labels if any(character in label for character in "\t\r\n")]
    if bad:
        raise ValueError(f"cannot write {path}: TRC labels cannot hold tabs or line breaks: {bad[0]!r}")
    frames = np.arange(take.first_frame, take.first_frame + take.n_frames)
    rate = repr(float(take.rate))
    header_values = (rate, rate, take.n_frames, take.n_markers, units, rate, take.first_frame, take.n_frames)
    header = [
        f"PathFileType\t4\t(X/Y/Z)\t{Path(path).name}",
        "\t".join(TRC_HEADER_KEYS),
        "\t".join(str(value) for value in header_values),
        "\t".join(["Frame#", "Time"] + [f"{label}\t\t" for label in take.labels]).rstrip("\t"),
        "\t".join(["", ""] + [f"{axis}{index}" for index in range(1, take.n_markers + 1) for axis in "XYZ"]),
        "",
    ]
    values = take.positions.reshape(take.n_frames, -1) / METRES_PER_UNIT[units]
    rows = _format_rows(frames, (frames - 1) / take.rate, values, "\t")
    with open(path, "w", encoding="utf-8", newline="\n") as handle:
        handle.write("\n".join(header) + "\n" + rows)


# ----------------------------------------------------------------------------------------------
# CSV

CSV_AXES = ("_X", "_Y", "_Z")


def read_csv(path) -> Take:
    """Read an OrthoFace CSV (``frame,time,<label>_X,<label>_Y,<label>_Z,...`` in metres)."""
    with _as_format_error(path, "CSV"):
        body = _text(path)
        comment_lines, declared_rate, body = _csv_comments(body)
        reader = csv.reader(io.StringIO(body, newline=""))
        header_row = next((row for row in reader if any(field.strip() for field in row)), None)
        if header_row is None:
            raise MocapFormatError("CSV file has no header row")
        labels = _csv_labels(header_row)
        _check_labels(labels)
        header_lines = reader.line_num
        rest = body.split("\n", header_lines)[-1] if body.count("\n") >= header_lines else ""
        if '"' in rest or "\r" in rest.replace("\r\n", "\n"):
            # Quoted fields or bare carriage returns: the csv module's rules, row by row.
            rows = [(comment_lines + reader.line_num, row) for row in reader if any(f.strip() for f in row)]
            if not rows:
                raise MocapFormatError("CSV file has no frames")
            frame_numbers, times, values = _parse_text_rows(rows, 3 * len(labels))
        else:
            lines = [(comment_lines + header_lines + number, line)
                     for number, line in enumerate(rest.replace("\r\n", "\n").split("\n"), start=1)
                     if line.replace(",", "").strip()]
            if not lines:
                raise MocapFormatError("CSV file has no frames")
            frame_numbers, times, values = _parse_lines(lines, ",", 3 * len(labels))
        first_frame = _check_consecutive_frames(frame_numbers)
        rate = declared_rate if declared_rate is not None else _rate_from_times(frame_numbers, times)
        positions = values.reshape(len(frame_numbers), len(labels), 3)
        return Take(labels=labels, positions=_mark_whole_markers_missing(positions), rate=rate,
                    first_frame=first_frame, source_units="m", source_path=str(path))


def _csv_comments(body: str) -> tuple[int, float | None, str]:
    """Leading ``#`` lines taken off as plain lines (a quote inside one cannot swallow the rows below):
    their count, the ``# rate=`` value if any, and the rest of the text."""
    comment_lines, declared_rate = 0, None
    while body.startswith("#"):
        comment, _, body = body.partition("\n")
        comment_lines += 1
        key, _, value = comment[1:].partition("=")
        if key.strip().lower() == "rate":
            declared_rate = _check_rate(_parse_number(value, "'# rate=' comment"), "'# rate=' comment")
    return comment_lines, declared_rate, body


def read_csv_header(path) -> TakeHeader:
    """Comments, header row, and the first and last data rows (their frames give the count, their times the
    rate when there is no ``# rate=`` comment). Reads the file's start and its last 64 KiB."""
    with _as_format_error(path, "CSV"):
        with open(path, encoding="utf-8-sig", newline="") as handle:
            start = "".join(itertools.islice(handle, CSV_HEADER_SCAN_LINES))
        comment_lines, declared_rate, body = _csv_comments(start)
        rows = (row for row in csv.reader(io.StringIO(body, newline="")) if any(f.strip() for f in row))
        header_row, first_row = next(rows, None), next(rows, None)
        if header_row is None:
            raise MocapFormatError("CSV file has no header row")
        labels = _csv_labels(header_row)
        _check_labels(labels)
        if first_row is None:
            raise MocapFormatError("CSV file has no frames")
        with open(path, "rb") as handle:
            handle.seek(max(0, os.path.getsize(path) - CSV_TAIL_BYTES))
            tail = handle.read().decode("utf-8", errors="replace").replace("\r", "\n")
        last_line = next(line for line in reversed(tail.split("\n")) if line.replace(",", "").strip())
        last_row = next(csv.reader([last_line]))
        first_frame, last_frame = (_frame_number(row[0], f"{which} data row")
                                   for row, which in ((first_row, "first"), (last_row, "last")))
        if declared_rate is None:
            times = np.array([_parse_number(row[1] if len(row) > 1 else "", "time column")
                              for row in (first_row, last_row)])
            declared_rate = _rate_from_times(np.array([first_frame, last_frame], float), times)
        return TakeHeader(labels=labels, n_frames=last_frame - first_frame + 1, first_frame=first_frame,
                          rate=declared_rate, source_units="m")


# A CSV header (comments, labels) fits in this many lines; the last row in this many bytes.
CSV_HEADER_SCAN_LINES = 64
CSV_TAIL_BYTES = 1 << 16


def _csv_labels(header: list[str]) -> list[str]:
    columns = [column.strip() for column in header]
    if [column.lower() for column in columns[:2]] != ["frame", "time"]:
        raise MocapFormatError("CSV header must start with 'frame,time'")
    marker_columns = columns[2:]
    if not marker_columns or len(marker_columns) % 3:
        raise MocapFormatError(f"CSV header must have <label>_X,<label>_Y,<label>_Z columns after "
                               f"frame,time; found {len(marker_columns)} columns")
    labels = []
    for start in range(0, len(marker_columns), 3):
        triple = marker_columns[start:start + 3]
        label = triple[0][:-2]
        if [column[:-2] for column in triple] != [label] * 3 or \
                [column[-2:].upper() for column in triple] != list(CSV_AXES):
            raise MocapFormatError(f"CSV columns {', '.join(triple)} are not <label>_X,<label>_Y,<label>_Z")
        labels.append(label)
    return labels


def _rate_from_times(frame_numbers: np.ndarray, times: np.ndarray) -> float:
    if len(times) < 2:
        raise MocapFormatError("CSV has one frame and no '# rate=<Hz>' comment: the rate is unknown")
    if not np.all(np.diff(times) > 0):
        raise MocapFormatError("CSV time column must increase strictly to infer the rate "
                               "(or give it in a '# rate=<Hz>' comment)")
    return _check_rate((frame_numbers[-1] - frame_numbers[0]) / (times[-1] - times[0]),
                       "rate inferred from the time column")


def write_csv(take: Take, path) -> None:
    """Write an OrthoFace CSV in metres with a ``# rate=`` comment."""
    _check_writable(take, path)
    header = io.StringIO()
    csv.writer(header, lineterminator="\n").writerow(
        ["frame", "time"] + [f"{label}{axis}" for label in take.labels for axis in CSV_AXES])
    frames = np.arange(take.first_frame, take.first_frame + take.n_frames)
    rows = _format_rows(frames, (frames - 1) / take.rate, take.positions.reshape(take.n_frames, -1), ",")
    with open(path, "w", encoding="utf-8", newline="\n") as handle:
        handle.write(f"# rate={float(take.rate)!r}\n" + header.getvalue() + rows)


# ----------------------------------------------------------------------------------------------
# Dispatch


@dataclass(frozen=True)
class _Format:
    read: Callable[..., Take]
    write: Callable[..., None]
    read_header: Callable[..., TakeHeader]


FORMATS = {
    ".c3d": _Format(read_c3d, write_c3d, read_c3d_header),
    ".trc": _Format(read_trc, write_trc, read_trc_header),
    ".csv": _Format(read_csv, write_csv, read_csv_header),
}


def _format_for(path) -> _Format:
    extension = Path(path).suffix.lower()
    try:
        return FORMATS[extension]
    except KeyError:
        raise MocapFormatError(
            f"{path}: unknown mocap file extension {extension or '(none)'!r} "
            f"(expected {', '.join(FORMATS)})") from None
