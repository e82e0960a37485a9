"""Facial marker takes and their file formats (C3D, TRC, CSV). No bpy.

``read(path)`` and ``write(take, path)`` choose the format from the extension (``.c3d``, ``.trc``,
``.csv``, any case). Every take in memory is in metres with NaN for a missing marker; ``source_units``
remembers what the file used.

Reading is strict and has one failure mode: any malformed, truncated or unreadable file (including one
that cannot be opened) raises :class:`MocapFormatError` whose message starts with the path and names the
problem. Writing a take that a format cannot hold (a label too long for C3D, a tab inside a TRC label,
an infinite coordinate, ...) raises a plain ``ValueError``.

A marker is either present or missing as a whole: a frame where any of its three coordinates is missing
becomes NaN in all three, in every reader.

C3D
    Parsed with the ``c3d`` package. POINT:UNITS (mm, cm, dm, m, in) is converted to metres; a file
    without POINT:UNITS is taken to be in millimetres (the convention of every capture system) and says
    so in ``take.metadata["warnings"]``. Float and scaled-integer storage are both read; a negative
    residual marks a gap. Labels continue in POINT:LABELS2, LABELS3, ... when a file has more than 255
    points. Analog channels are skipped. The header's frame and point counts are checked against the file
    size before any frame is read, so a corrupt header cannot make the reader allocate or loop without
    bound. Warnings the ``c3d`` package raises while reading are kept in ``take.metadata["warnings"]``.

    ``write_c3d`` writes Intel float32 storage in millimetres by default (``units=`` picks another),
    residual 0 for a present marker and residual -1 for a gap. (The c3d package does not rewrite the
    coordinate words of a gap, so they hold that marker's previous value, or 0 before it is first seen;
    C3D readers, ezc3d included, ignore the coordinates of a negative residual.) Labels are chunked over
    POINT:LABELS, LABELS2, ... 255 at a time. The first frame must be 1 .. 65535 (a 16-bit header field);
    labels are at most 125 bytes of UTF-8 (255 of them must fit one parameter).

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

Text writers print 9 significant digits, enough to restore every float32 exactly, so read -> write ->
read keeps positions to float32 precision in every format (and rewriting a take read from a file gives
the same numbers back).
"""

from __future__ import annotations

import csv
import io
import math
import os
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


METRES_PER_UNIT = {"mm": 1e-3, "cm": 1e-2, "dm": 1e-1, "m": 1.0, "in": 0.0254}

# 9 significant digits restore any float32 exactly; more would only print float64 noise.
NUMBER_FORMAT = "%.9g"


def read(path) -> Take:
    """Read a take from a ``.c3d``, ``.trc`` or ``.csv`` file (extension in any case)."""
    return _format_for(path).read(path)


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
    """A marker with any missing coordinate is missing as a whole; infinities are malformed."""
    if np.isinf(positions).any():
        raise MocapFormatError("infinite coordinate value")
    positions[np.isnan(positions).any(axis=2)] = np.nan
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
             for frame, time, values in zip(frame_numbers.tolist(), times.tolist(), values_in_units.tolist())]
    # %g prints NaN as "nan"; the formats store a gap as an empty field.
    return "".join(lines).replace("nan", "")


def _text(path) -> str:
    # utf-8-sig: spreadsheet tools often prefix a byte-order mark.
    return Path(path).read_bytes().decode("utf-8-sig")


# ----------------------------------------------------------------------------------------------
# C3D

C3D_BLOCK = 512
C3D_MAGIC = 0x50
C3D_PROCESSORS = (c3d.PROCESSOR_INTEL, c3d.PROCESSOR_DEC, c3d.PROCESSOR_MIPS)
C3D_LABELS_PER_PARAMETER = 255  # dimensions are bytes, so POINT:LABELS holds at most 255 entries
C3D_MAX_LABEL_BYTES = 125  # 255 labels x 125 bytes keeps a parameter under its 16-bit size field
C3D_MAX_FIRST_FRAME = 65535  # the header's first-frame field is 16-bit


def read_c3d(path) -> Take:
    """Read a C3D file: points in metres, NaN for negative residuals, analog channels ignored."""
    with _as_format_error(path, "C3D"):
        file_size = os.path.getsize(path)
        with open(path, "rb") as handle:
            _check_c3d_signature(handle, file_size)
            handle.seek(0)
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                reader = c3d.Reader(handle)
                layout = _C3dLayout.of(reader, file_size)
                labels = _c3d_labels(reader, layout.n_points)
                units, units_warning = _c3d_units(reader)
                metres_per_unit = _metres_per(units)
                positions = _c3d_positions(reader, layout) * metres_per_unit
        _check_labels(labels)
        messages = [str(warning.message).strip() for warning in caught]
        if units_warning:
            messages.append(units_warning)
        return Take(labels=labels, positions=positions, rate=layout.rate, first_frame=reader.first_frame,
                    source_units=units, source_path=str(path), metadata={"warnings": messages})


def _check_c3d_signature(handle, file_size: int) -> None:
    """The magic byte, the parameter block's place and the processor type, before the c3d package reads on."""
    if file_size < 2 * C3D_BLOCK:
        raise MocapFormatError(
            f"not a C3D file: {file_size} bytes is shorter than a C3D header and parameter block")
    header = handle.read(C3D_BLOCK)
    if header[1] != C3D_MAGIC:
        raise MocapFormatError(
            f"not a C3D file: byte 2 is 0x{header[1]:02x}, a C3D header has 0x{C3D_MAGIC:02x}")
    parameter_start = (header[0] - 1) * C3D_BLOCK
    if header[0] < 2 or parameter_start + 4 > file_size:
        raise MocapFormatError(f"C3D header points to parameter block {header[0]}, which is not in the file")
    handle.seek(parameter_start + 3)
    processor = handle.read(1)[0]
    if processor not in C3D_PROCESSORS:
        raise MocapFormatError(f"unknown C3D processor type {processor} (84 Intel, 85 DEC or 86 MIPS)")


@dataclass
class _C3dLayout:
    """What the header and parameters promise, checked against the file before any frame is read."""

    n_frames: int
    n_points: int
    rate: float

    @classmethod
    def of(cls, reader: c3d.Reader, file_size: int) -> "_C3dLayout":
        n_points = int(reader.point_used)
        n_frames = int(reader.frame_count)
        if n_points == 0:
            raise MocapFormatError("C3D file has no points (POINT:USED is 0)")
        if n_frames <= 0:
            raise MocapFormatError(
                f"C3D file has no frames (first frame {reader.first_frame}, last {reader.last_frame})")
        rate = _check_rate(reader.point_rate, "POINT:RATE")
        scale = float(reader.point_scale)
        if not math.isfinite(scale) or scale == 0:
            raise MocapFormatError(f"invalid POINT:SCALE {scale}")

        analog_rate = float(reader.analog_rate) if reader.analog_used else 0.0
        if not math.isfinite(analog_rate) or analog_rate < 0:
            raise MocapFormatError(f"invalid ANALOG:RATE {analog_rate}")
        word_bytes = 4 if scale < 0 else 2  # negative scale = float32 storage, else int16
        analog_samples = int(reader.analog_used) * int(analog_rate / rate)
        frame_bytes = word_bytes * (4 * n_points + analog_samples)
        data_start = (int(reader.header.data_block) - 1) * C3D_BLOCK
        if data_start < C3D_BLOCK:
            raise MocapFormatError(f"invalid data block number {reader.header.data_block}")
        available = file_size - data_start
        if n_frames * frame_bytes > available:
            raise MocapFormatError(
                f"C3D file is truncated or its header is corrupt: {n_frames} frames of {n_points} points "
                f"need {n_frames * frame_bytes} bytes of data, the file has {max(available, 0)}")
        return cls(n_frames=n_frames, n_points=n_points, rate=rate)


def _c3d_labels(reader: c3d.Reader, n_points: int) -> list[str]:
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


def _c3d_units(reader: c3d.Reader) -> tuple[str, str]:
    """POINT:UNITS lower-cased, and a warning when it is absent and millimetres are assumed."""
    parameter = reader.get("POINT:UNITS")
    units = parameter.string_value.strip().lower() if parameter is not None else ""
    if not units:
        return "mm", "C3D file has no POINT:UNITS; millimetres assumed"
    return units, ""


def _c3d_positions(reader: c3d.Reader, layout: _C3dLayout) -> np.ndarray:
    positions = np.empty((layout.n_frames, layout.n_points, 3))
    frames_read = 0
    # copy=False: each frame is copied into ``positions`` at once; analog is skipped untransformed.
    for index, (_, points, _) in enumerate(reader.read_frames(copy=False, analog_transform=False)):
        if index >= layout.n_frames:
            break
        positions[index] = points[:, :3]
        positions[index, points[:, 3] < 0] = np.nan
        frames_read = index + 1
    if frames_read < layout.n_frames:
        raise MocapFormatError(f"C3D file ends after {frames_read} of {layout.n_frames} frames")
    return _mark_whole_markers_missing(positions)


def write_c3d(take: Take, path, units: str = "mm") -> None:
    """Write an Intel float32 C3D in ``units`` (default mm); gaps get residual -1."""
    _check_writable(take, path)
    if units not in METRES_PER_UNIT:
        raise ValueError(f"cannot write {path}: unknown units {units!r}")
    if not 1 <= take.first_frame <= C3D_MAX_FIRST_FRAME:
        raise ValueError(f"cannot write {path}: C3D first frame must be 1..{C3D_MAX_FIRST_FRAME}, "
                         f"got {take.first_frame}")
    if take.n_markers > 65535:
        raise ValueError(f"cannot write {path}: C3D holds at most 65535 points, take has {take.n_markers}")
    encoded_labels = [label.encode("utf-8") for label in take.labels]
    too_long = [label for label, raw in zip(take.labels, encoded_labels) if len(raw) > C3D_MAX_LABEL_BYTES]
    if too_long:
        raise ValueError(f"cannot write {path}: C3D labels are at most {C3D_MAX_LABEL_BYTES} bytes, "
                         f"{too_long[0]!r} is longer")

    writer = c3d.Writer(point_rate=float(take.rate), point_scale=-1.0, point_units=units)
    _set_c3d_text_array(writer, "LABELS", "Point labels.", encoded_labels)
    # The c3d package would write DESCRIPTIONS with a one-byte count, which fails above 255 points.
    _set_c3d_text_array(writer, "DESCRIPTIONS", "Point descriptions.", [b""] * take.n_markers)
    writer.set_start_frame(int(take.first_frame))

    # Rows of x, y, z, residual, camera mask. The c3d writer stores no coordinates for a negative residual.
    points = np.zeros((take.n_frames, take.n_markers, 5), dtype=np.float32)
    points[..., :3] = take.positions / METRES_PER_UNIT[units]
    points[np.isnan(take.positions).any(axis=2), 3] = -1.0
    no_analog = np.zeros((0, 0), dtype=np.float32)
    writer.add_frames([(frame_points, no_analog) for frame_points in points])

    buffer = io.BytesIO()
    with warnings.catch_warnings():
        # The c3d package notes that the file has no analog channels, which is what we mean to write.
        warnings.filterwarnings("ignore", message="No analog data found in file")
        writer.write(buffer)
    # Written in one go so that a failure above never leaves a half-written file behind.
    Path(path).write_bytes(buffer.getvalue())


def _set_c3d_text_array(writer: c3d.Writer, name: str, description: str, entries: list[bytes]) -> None:
    """POINT:<name>, <name>2, ...: fixed-width text entries, 255 per parameter as C3D readers expect."""
    width = max(1, max(len(entry) for entry in entries))
    for chunk_index, start in enumerate(range(0, len(entries), C3D_LABELS_PER_PARAMETER)):
        chunk = entries[start:start + C3D_LABELS_PER_PARAMETER]
        parameter_name = name if chunk_index == 0 else f"{name}{chunk_index + 1}"
        writer.point_group.add_param(
            parameter_name, desc=description, bytes_per_element=-1,
            bytes=b"".join(entry.ljust(width) for entry in chunk), dimensions=[width, len(chunk)])


# ----------------------------------------------------------------------------------------------
# TRC

TRC_HEADER_KEYS = ("DataRate", "CameraRate", "NumFrames", "NumMarkers", "Units",
                   "OrigDataRate", "OrigDataStartFrame", "OrigNumFrames")


def read_trc(path) -> Take:
    """Read a TRC (PathFileType 4) file into metres."""
    with _as_format_error(path, "TRC"):
        # Only \n and \r end lines here; str.splitlines() would also split at \x1c, \u2028, ...
        lines = _text(path).replace("\r\n", "\n").replace("\r", "\n").split("\n")
        if len(lines) < 5 or not lines[0].startswith("PathFileType"):
            raise MocapFormatError("not a TRC file: it must start with a 'PathFileType' line "
                                   "followed by header keys, values, marker names and X1/Y1/Z1 rows")
        header = dict(zip((key.strip() for key in lines[1].split("\t")),
                          (value.strip() for value in lines[2].split("\t"))))
        for key in ("DataRate", "NumFrames", "NumMarkers", "Units"):
            if key not in header:
                raise MocapFormatError(f"TRC header has no {key}")
        rate = _check_rate(_parse_number(header["DataRate"], "DataRate"), "DataRate")
        declared_frames = _trc_count(header, "NumFrames")
        declared_markers = _trc_count(header, "NumMarkers")
        units = header["Units"].lower()
        metres_per_unit = _metres_per(units)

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

        data_rows = [(number, line.split("\t")) for number, line in enumerate(lines[5:], start=6)
                     if line.strip()]
        if len(data_rows) != declared_frames:
            raise MocapFormatError(f"TRC header says NumFrames {declared_frames} "
                                   f"but the file has {len(data_rows)} data rows")
        if declared_frames == 0:
            raise MocapFormatError("TRC file has no frames")
        frame_numbers, _, values = _parse_text_rows(data_rows, 3 * declared_markers)
        positions = values.reshape(declared_frames, declared_markers, 3) * metres_per_unit
        return Take(labels=labels, positions=_mark_whole_markers_missing(positions), rate=rate,
                    first_frame=_check_consecutive_frames(frame_numbers), source_units=units,
                    source_path=str(path))


def _trc_count(header: dict, key: str) -> int:
    value = _parse_number(header[key], key)
    if not (math.isfinite(value) and value >= 0 and value == int(value)):
        raise MocapFormatError(f"TRC {key} must be a whole number, got {header[key]!r}")
    return int(value)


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
        # Comments are taken off as plain lines, so a quote inside one cannot swallow the rows below.
        comment_lines, declared_rate = 0, None
        while body.startswith("#"):
            comment, _, body = body.partition("\n")
            comment_lines += 1
            key, _, value = comment[1:].partition("=")
            if key.strip().lower() == "rate":
                declared_rate = _check_rate(_parse_number(value, "'# rate=' comment"), "'# rate=' comment")
        reader = csv.reader(io.StringIO(body, newline=""))
        numbered_rows = [(comment_lines + reader.line_num, row) for row in reader
                         if any(field.strip() for field in row)]
        if not numbered_rows:
            raise MocapFormatError("CSV file has no header row")
        labels = _csv_labels(numbered_rows[0][1])
        _check_labels(labels)
        data_rows = numbered_rows[1:]
        if not data_rows:
            raise MocapFormatError("CSV file has no frames")
        frame_numbers, times, values = _parse_text_rows(data_rows, 3 * len(labels))
        first_frame = _check_consecutive_frames(frame_numbers)
        rate = declared_rate if declared_rate is not None else _rate_from_times(frame_numbers, times)
        positions = values.reshape(len(data_rows), len(labels), 3)
        return Take(labels=labels, positions=_mark_whole_markers_missing(positions), rate=rate,
                    first_frame=first_frame, source_units="m", source_path=str(path))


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


FORMATS = {
    ".c3d": _Format(read_c3d, write_c3d),
    ".trc": _Format(read_trc, write_trc),
    ".csv": _Format(read_csv, write_csv),
}


def _format_for(path) -> _Format:
    extension = Path(path).suffix.lower()
    try:
        return FORMATS[extension]
    except KeyError:
        raise MocapFormatError(
            f"{path}: unknown mocap file extension {extension or '(none)'!r} "
            f"(expected {', '.join(FORMATS)})") from None
