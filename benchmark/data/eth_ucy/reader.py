"""Reading one Social-GAN text file (``frame_id ped_id x y`` per line) into checked arrays.

Fields are separated by tabs in the published files; any run of whitespace is accepted so
that space-separated copies read the same. Every field must be a finite number, frame and
pedestrian ids must be whole numbers (``780`` and ``780.0`` are both fine), and rows must
come in non-decreasing frame order. Coordinates must lie within :data:`MAX_ABS_COORDINATE_M`
of the origin (a finite 1e300 would overflow every distance computed from it). A violation
is a :class:`DatasetError` naming the file and the line: the published files have none, so
one means a damaged or foreign file, and guessing a repair would silently change the
benchmark.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from benchmark.errors import DatasetError
from benchmark.protocol import NDArrayF64, NDArrayI64

COLUMNS = ("frame_id", "ped_id", "x", "y")
#: The largest |x| or |y| accepted, metres: far beyond any recorded scene (the published
#: ones span tens of metres), far below where squared distances overflow.
MAX_ABS_COORDINATE_M = 1e6


@dataclass(frozen=True)
class Recording:
    """The observations of one file, in file order.

    Attributes:
        name: the file as shown in errors and tables, e.g. ``"eth/train/biwi_hotel_train.txt"``.
        frame_id: (M,) frame ids.
        ped_id: (M,) pedestrian ids; one id is one track within the file.
        xy: (M, 2) world positions, metres.
        line: (M,) 1-based line number of each observation in the file.
    """

    name: str
    frame_id: NDArrayI64
    ped_id: NDArrayI64
    xy: NDArrayF64
    line: NDArrayI64


def read_recording(path: Path, name: str) -> Recording:
    """Parse and check ``path``; ``name`` is how errors and tables refer to it."""
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise DatasetError(f"{name}: cannot read the file ({exc})") from None
    values, lines = _parse(text, name)
    if not len(values):
        raise DatasetError(
            f"{name}: no observations; expected lines of 'frame_id ped_id x y' "
            "(replace the file with a complete copy)"
        )
    _check_finite(values, lines, name)
    frame_id = _whole(values[:, 0], lines, name, "frame_id")
    ped_id = _whole(values[:, 1], lines, name, "ped_id")
    _check_frame_order(frame_id, lines, name)
    return Recording(name, frame_id, ped_id, np.ascontiguousarray(values[:, 2:]), lines)


def _parse(text: str, name: str) -> tuple[NDArrayF64, NDArrayI64]:
    rows: list[list[float]] = []
    numbers: list[int] = []
    for number, line in enumerate(text.splitlines(), start=1):
        fields = line.split()
        if len(fields) != len(COLUMNS):
            raise DatasetError(
                f"{name}, line {number}: {len(fields)} fields, expected 4 "
                "(frame_id ped_id x y, tab separated)"
            )
        try:
            rows.append([float(field) for field in fields])
        except ValueError:
            column, field = next(
                (c, f) for c, f in zip(COLUMNS, fields, strict=True) if not _is_number(f)
            )
            raise DatasetError(
                f"{name}, line {number}: {column} {field!r} is not a number"
            ) from None
        numbers.append(number)
    values = np.array(rows, dtype=np.float64).reshape(-1, len(COLUMNS))
    return values, np.array(numbers, dtype=np.int64)


def _is_number(field: str) -> bool:
    try:
        float(field)
    except ValueError:
        return False
    return True


def _check_finite(values: NDArrayF64, lines: NDArrayI64, name: str) -> None:
    bad = np.argwhere(~np.isfinite(values))
    if len(bad):
        row, column = bad[0]
        raise DatasetError(
            f"{name}, line {lines[row]}: {COLUMNS[column]} is {float(values[row, column])!r}, "
            "expected a finite number"
        )
    far = np.argwhere(np.abs(values[:, 2:]) > MAX_ABS_COORDINATE_M)
    if len(far):
        row, column = far[0]
        raise DatasetError(
            f"{name}, line {lines[row]}: {COLUMNS[2 + column]} is "
            f"{float(values[row, 2 + column])!r} m, beyond the {MAX_ABS_COORDINATE_M:g} m "
            "any scene could span"
        )


def _whole(column: NDArrayF64, lines: NDArrayI64, name: str, field: str) -> NDArrayI64:
    bad = np.flatnonzero(column != np.round(column))
    if len(bad):
        row = bad[0]
        raise DatasetError(
            f"{name}, line {lines[row]}: {field} {float(column[row])!r} is not a whole number"
        )
    return column.astype(np.int64)


def _check_frame_order(frame_id: NDArrayI64, lines: NDArrayI64, name: str) -> None:
    backwards = np.flatnonzero(np.diff(frame_id) < 0)
    if len(backwards):
        row = backwards[0] + 1
        raise DatasetError(
            f"{name}, line {lines[row]}: frame id {frame_id[row]} comes after "
            f"{frame_id[row - 1]} (line {lines[row - 1]}); rows must be in non-decreasing "
            "frame order, as in the published files"
        )
