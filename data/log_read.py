"""Reading a rig log CSV file (`read_log`; the format: `data.logs`)."""

import csv
import os
import re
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
    cols, row_line = _table(lines, header_no, last, ncols, src)
    n_rows = len(row_line)
    if n_rows < 2:
        at_line = row_line[-1] if row_line else header_no
        raise LogError(
            f"{src}: line {at_line}: {n_rows} data row{'s' * (n_rows != 1)}; a log needs at"
            " least 2 (the sample period is their spacing)"
        )

    # Known columns: numbers, in SI.
    values: dict[str, np.ndarray] = {}
    exps: dict[str, int] = {}
    for q, j in columns.items():
        name = header[j]
        exp = UNITS[q][_unit_of(name)]
        fast = _column_floats(cols[j], exp)
        if fast is None:  # a cell to report, or exponents to shift: cell by cell
            fast = np.empty(n_rows, dtype=np.float64)
            for r, cell in enumerate(cols[j]):
                try:
                    fast[r] = _to_float(cell, exp)
                except _BadCell as e:
                    raise LogError(
                        f"{src}: line {row_line[r]}, column {j + 1} {name!r}: {e}"
                    ) from None
        values[q] = _frozen(fast)
        exps[q] = exp

    # Other columns: as read.
    known_idx = set(columns.values())
    extra: dict[str, np.ndarray] = {}
    for j, name in enumerate(header):
        if j not in known_idx:
            extra[name] = _frozen(_extra_column(cols[j]))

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


_CSV_SPECIAL = re.compile('["\r\x00]')
_SPACE = re.compile(r"\s")  # what str.strip() removes
_BODY_SPECIAL = re.compile(r'["\x00#\s]')  # CR and spaces are \s


def _table(lines: list[str], header_no: int, last: int, ncols: int, src: str):
    """The data rows ``lines[header_no:last]`` as ``(columns, line numbers)``: each column a
    list of its cells (stripped), each row's line number as an editor counts. Refuses a blank
    or ``#`` line among them, a line that is not a CSV row, a row of other than ``ncols`` cells.

    A body with no quoting, spaces, ``#``, CR, NUL or blank line is split all at once (a
    10-minute log at 1 kHz in a fraction of a second, not seconds): its rows are then the
    per-line reader's, and none of its refusals can apply but a row's cell count, checked by
    its commas first."""
    body = lines[header_no:last]
    first = header_no + 1
    if body and not any(_BODY_SPECIAL.search(line) or not line for line in body):
        if all(line.count(",") == ncols - 1 for line in body):
            flat = ",".join(body).split(",")
            return [flat[j::ncols] for j in range(ncols)], list(range(first, first + len(body)))
    rows: list[list[str]] = []
    for lineno, line in enumerate(body, first):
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
    cols = [list(c) for c in zip(*rows, strict=True)] if rows else [[] for _ in range(ncols)]
    return cols, list(range(first, first + len(rows)))


def _column_floats(cells: list[str], exp: int) -> np.ndarray | None:
    """A column's cells as :func:`_to_float` reads them, converted at once (a 10-minute log at
    1 kHz in about a second instead of ten); None when a cell is not a plain decimal number or
    overflows (the caller reads cell by cell for the message) or, with ``exp``, a cell has its
    own exponent.

    Python's ``float`` accepts what ``_NUMBER`` does and besides only underscores between
    digits, ``inf`` and ``nan`` (and spaces, which cells have not): refused here. Without an
    exponent of its own, ``_to_float``'s shifted text is the cell with ``e{exp}`` appended,
    so the numbers are the same to the bit."""
    joined = "".join(cells)
    if "_" in joined or (exp and ("e" in joined or "E" in joined)):
        return None
    try:
        if exp:
            suffix = f"e{exp}"
            out = np.array([float(c + suffix) for c in cells], dtype=np.float64)
        else:
            out = np.array(list(map(float, cells)), dtype=np.float64)
    except ValueError:
        return None
    return out if np.all(np.isfinite(out)) else None


def _split_row(line: str, src: str, lineno: int) -> list[str]:
    if not _CSV_SPECIAL.search(line):  # no quoting, no stray CR or NUL: the reader's split
        cells = line.split(",")
        return [c.strip() for c in cells] if _SPACE.search(line) else cells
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
