"""Reading a rig log CSV file (`read_log`; the format: `data.logs`)."""

import csv
import os
from pathlib import Path

import numpy as np

from data import sensors
from data.log_check import _first_problem
from data.log_format import (
    _REQUIRED,
    UNITS,
    LogError,
    RigLog,
    _BadCell,
    _BadColumn,
    _classify,
    _column_name,
    _frozen,
    _to_float,
    _unit_of,
)


def read_log(path: str | os.PathLike, *, stroke: float = sensors.STROKE_M) -> RigLog:
    """Read a rig log CSV file and convert it to SI units.

    Args:
        path: the CSV file.
        stroke: the cylinder's stroke [m]; positions must lie in [0, stroke], give or take
            `sensors.POSITION_TOLERANCE_M`.

    Returns:
        The log, with `source` the path as given and arrays marked read-only.

    Raises:
        LogError: with the file, the line (1-based, as an editor counts) and the column
        (1-based, with its name) where they apply, for: a file that cannot be read or is not
        UTF-8; a metadata line that is not `# key: value`, or a repeated key; no header; an
        unnamed or repeated column, two columns for one quantity, a known quantity with an
        unknown or missing unit, a missing required column; a row with the wrong number of
        cells, a blank or `#` line among the rows; an empty, non-numeric, NaN or infinite cell
        in a known column; fewer than 2 rows; time that does not increase, or a time step off
        the median step by more than `TIME_STEP_TOLERANCE`; a `Tc_s` metadata value that is not
        a number or disagrees with the time column by more than that; a value no sensor of the
        rig can produce: a position outside the stroke, a pressure outside the PSE520's range
        (`sensors.PRESSURE_LOG_MIN_PA` .. `PRESSURE_LOG_MAX_PA`), a voltage outside 0..10 V, a
        contact other than 0 or 1. Out-of-range messages say when the values would fit another
        unit (a `p1_MPa` column holding bar, a `z_m` column holding mm).
    """
    src = str(path)
    if not stroke > 0:
        raise ValueError(f"stroke must be positive [m], got {stroke!r}")
    try:
        raw = Path(path).read_bytes()
    except OSError as e:
        raise LogError(f"{src}: cannot read the file: {e.strerror or e}") from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        bad_line = raw.count(b"\n", 0, e.start) + 1
        raise LogError(f"{src}: line {bad_line}: not UTF-8 text ({e.reason})") from None
    lines = [s.removesuffix("\r") for s in text.split("\n")]

    # Metadata, then the header.
    meta: dict[str, str] = {}
    meta_line: dict[str, int] = {}
    header_no = None
    for i, line in enumerate(lines):
        lineno = i + 1
        if not line.strip():
            continue
        if line.lstrip().startswith("#"):
            body = line.lstrip()[1:].strip()
            if not body:
                continue
            key, sep, value = body.partition(":")
            key, value = key.strip(), value.strip()
            if not sep or not key:
                raise LogError(
                    f"{src}: line {lineno}: metadata line {line.strip()!r} is not '# key: value'"
                    " (free text can go in as '# note: ...')"
                )
            if key in meta:
                raise LogError(
                    f"{src}: line {lineno}: metadata key {key!r} repeats line {meta_line[key]}"
                )
            meta[key], meta_line[key] = value, lineno
            continue
        header_no = lineno
        break
    if header_no is None:
        raise LogError(f"{src}: line {len(lines)}: no header row (the file has no data lines)")

    header = _split_row(lines[header_no - 1], src, header_no)
    columns = _parse_header(header, src, header_no)  # quantity -> column index
    ncols = len(header)

    # Rows: every line after the header is one, except blank lines at the very end.
    last = len(lines)
    while last > header_no and not lines[last - 1].strip():
        last -= 1
    rows: list[list[str]] = []
    row_line: list[int] = []
    for i in range(header_no, last):
        lineno = i + 1
        line = lines[i]
        if not line.strip():
            raise LogError(f"{src}: line {lineno}: blank line among the data rows")
        if line.lstrip().startswith("#"):
            raise LogError(
                f"{src}: line {lineno}: '#' line among the data rows (metadata goes before the"
                " header)"
            )
        cells = _split_row(line, src, lineno)
        if len(cells) != ncols:
            raise LogError(
                f"{src}: line {lineno}: {len(cells)} cells, the header (line {header_no}) has"
                f" {ncols}"
            )
        rows.append(cells)
        row_line.append(lineno)
    if len(rows) < 2:
        at_line = row_line[-1] if row_line else header_no
        raise LogError(
            f"{src}: line {at_line}: {len(rows)} data row{'s' * (len(rows) != 1)}; a log needs at"
            " least 2 (the sample period is their spacing)"
        )

    # Known columns: numbers, in SI.
    values: dict[str, np.ndarray] = {}
    exps: dict[str, int] = {}
    for q, j in columns.items():
        name = header[j]
        exp = UNITS[q][_unit_of(name)]
        out = np.empty(len(rows), dtype=np.float64)
        for r, cells in enumerate(rows):
            try:
                out[r] = _to_float(cells[j], exp)
            except _BadCell as e:
                raise LogError(f"{src}: line {row_line[r]}, column {j + 1} {name!r}: {e}") from None
        values[q] = _frozen(out)
        exps[q] = exp

    # Other columns: as read.
    known_idx = set(columns.values())
    extra: dict[str, np.ndarray] = {}
    for j, name in enumerate(header):
        if j not in known_idx:
            extra[name] = _frozen(_extra_column([cells[j] for cells in rows]))

    log = RigLog(
        t=values["t"],
        z=values["z"],
        p1=values["p1"],
        p2=values["p2"],
        u1=values["u1"],
        u2=values["u2"],
        v=values.get("v"),
        contact=values.get("contact"),
        extra=extra,
        meta=meta,
        source=src,
    )
    problem = _first_problem(log, stroke, exps)
    if problem is not None:
        if problem.meta_key is not None:
            where = f"line {meta_line[problem.meta_key]} (metadata {problem.meta_key!r})"
        else:
            j = columns[str(problem.quantity)]
            where = f"line {row_line[problem.row]}, column {j + 1} {header[j]!r}"
        raise LogError(f"{src}: {where}: {problem.reason}")
    return log


def _split_row(line: str, src: str, lineno: int) -> list[str]:
    try:
        cells = next(csv.reader([line], strict=True))
    except csv.Error as e:
        raise LogError(f"{src}: line {lineno}: not a CSV row ({e})") from None
    return [c.strip() for c in cells]


def _parse_header(header: list[str], src: str, lineno: int) -> dict[str, int]:
    """Map each known quantity to its column index; refuse a header the reader cannot use."""
    seen: dict[str, int] = {}
    columns: dict[str, int] = {}
    for j, name in enumerate(header):
        col = f"column {j + 1}"
        if not name:
            raise LogError(f"{src}: line {lineno}, {col}: column has no name")
        if name in seen:
            raise LogError(
                f"{src}: line {lineno}, {col} {name!r}: duplicate column (also column"
                f" {seen[name] + 1})"
            )
        seen[name] = j
        try:
            q = _classify(name)
        except _BadColumn as e:
            raise LogError(f"{src}: line {lineno}, {col} {name!r}: {e}") from None
        if q is None:
            continue
        if q in columns:
            k = columns[q]
            raise LogError(
                f"{src}: line {lineno}, {col} {name!r}: a second column for {q!r} (column"
                f" {k + 1} {header[k]!r} already gives it)"
            )
        columns[q] = j
    missing = [q for q in _REQUIRED if q not in columns]
    if missing:
        listed = "; ".join(
            f"{q} (one of {', '.join(_column_name(q, u) for u in UNITS[q])})" for q in missing
        )
        raise LogError(
            f"{src}: line {lineno}: missing required column{'s' * (len(missing) > 1)} {listed}"
        )
    return columns


def _extra_column(cells: list[str]) -> np.ndarray:
    """An unknown column as read: float64 if every cell is a number (NaN included), else text."""
    try:
        return np.array([float(c) for c in cells], dtype=np.float64)
    except ValueError:
        return np.array(cells, dtype=str)
