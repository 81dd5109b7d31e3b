"""Reading route and plan CSV files: a header row of column names, then numbers.

Every refusal names the file, the line and the column, e.g.
"`trajectory.file`: 'route.csv', line 7, column 2 (y): must be a finite number; got 'nan'."
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path
from typing import Sequence

import numpy as np
from numpy.typing import NDArray

from .._errors import ScenarioError
from .._numbers import MAX_MAGNITUDE, quoted

__all__ = ["read_columns", "resolve", "check_points"]


def resolve(name: str, base: Path | None) -> Path:
    """``name`` as a path; a relative one is taken relative to ``base`` (the scenario file's folder)."""
    path = Path(name).expanduser()
    return path if path.is_absolute() or base is None else base / path


def read_columns(
    path: Path, required: Sequence[str], *, field: str, optional: Sequence[str] = ()
) -> tuple[dict[str, NDArray], NDArray]:
    """The named columns of a CSV file with a header row, as float arrays of one length.

    Parameters
    ----------
    path : Path
    required : sequence of str
        Columns that must be there (e.g. ``("t", "x", "y")``); other columns are allowed and ignored
        unless named in ``optional``.
    field : str
        The scenario key (or option) named in messages.
    optional : sequence of str
        Columns read when present.

    Returns
    -------
    columns : dict of str to ndarray, shape (N,)
    lines : ndarray of int, shape (N,)
        The file line of each data row (for later messages).

    Raises
    ------
    ScenarioError
        Unreadable file, missing column, a row of the wrong length, a value that is not a finite
        number of magnitude at most ``MAX_MAGNITUDE``: naming the file, line and column.
    """
    from .._toml import decode, read_file

    shown = quoted(str(path))
    text = decode(read_file(str(path), field), shown, field)
    rows = list(csv.reader(io.StringIO(text)))
    lines = [i + 1 for i, row in enumerate(rows) if any(cell.strip() for cell in row)]
    rows = [rows[i - 1] for i in lines]
    if not rows:
        raise ScenarioError(field, f"{shown} is empty; it needs a header row ({','.join(required)}) and data rows.")
    header = [cell.strip() for cell in rows[0]]
    for name in required:
        if name not in header:
            raise ScenarioError(field, f"{shown}, line {lines[0]}: the header must name the columns "
                                f"{', '.join(required)}; got {', '.join(map(repr, header))}.")  # fmt: skip
    wanted = [name for name in (*required, *optional) if name in header]
    out = {name: np.empty(len(rows) - 1) for name in wanted}
    for k, (line, row) in enumerate(zip(lines[1:], rows[1:])):
        if len(row) != len(header):
            raise ScenarioError(field, f"{shown}, line {line}: has {len(row)} column(s); the header has {len(header)}.")
        for name in wanted:
            col = header.index(name)
            cell = row[col].strip()
            try:
                value = float(cell)
            except ValueError:
                value = math.nan
            if not (math.isfinite(value) and abs(value) <= MAX_MAGNITUDE):
                raise ScenarioError(field, f"{shown}, line {line}, column {col + 1} ({name}): must be a finite "
                                    f"number of magnitude <= {MAX_MAGNITUDE:g}; got {quoted(cell)}.")  # fmt: skip
            out[name][k] = value
    return out, np.array(lines[1:], dtype=int)


def check_points(points: NDArray, *, field: str, lines: NDArray | None = None, origin: str = "") -> None:
    """Refuse fewer than two points or two equal consecutive points, naming the place.

    Parameters
    ----------
    points : ndarray, shape (N, 2)
    field : str
    lines : ndarray of int, shape (N,), optional
        The file line of each point (``origin`` names the file); else the points are named by index.
    """
    if points.shape[0] < 2:
        where = f"{origin}: " if origin else ""
        raise ScenarioError(field, f"{where}needs at least 2 points; got {points.shape[0]}.")
    same = np.nonzero(np.all(np.diff(points, axis=0) == 0, axis=1))[0]
    if same.size:
        i = int(same[0]) + 1
        place = f"{origin}, line {int(lines[i])}" if lines is not None else f"point {i}"
        raise ScenarioError(field, f"{place}: repeats the previous point ({points[i, 0]:g}, {points[i, 1]:g}); "
                            "consecutive points must differ.")  # fmt: skip
