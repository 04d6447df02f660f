"""Rig logs (CSV): read, check and write them (CONTRACT.md, "Rig log (CSV)").

A rig log is plain CSV: optional metadata lines `# key: value` first, then one header row of
`quantity_unit` column names, then one row per controller period. Inside the project every
quantity is SI (s, m, m/s, Pa gauge, V); this module is the only place that converts.

Columns understood (any order; a name is split at its last underscore into quantity and unit):

| quantity | meaning | units accepted | required |
| --- | --- | --- | --- |
| `t` | time | `s`, `ms` | yes |
| `z` | piston position, 0 at the bottom stop | `m`, `mm` | yes |
| `p1`, `p2` | chamber pressures, gauge (PSE520 readings) | `MPa`, `kPa`, `Pa`, `bar` | yes |
| `u1`, `u2` | valve voltages as commanded | `V` | yes |
| `v` | piston velocity | `mps`, `mmps` | no |
| `contact` | touchdown switch, 0 or 1 | none: the column is named `contact` | no |

A column whose quantity is none of these (`F_N`, `z_d_m`, `mode`) is kept, as read, in
`RigLog.extra`: as float64 if every cell is a number, else as strings. A known quantity with a
unit not in the table (`p1_psi`, `t_us`, bare `t`, `contact_bool`) is refused, not guessed.

A log that cannot be used raises `LogError` with one line naming the file, the line and column,
and what is wrong (see `read_log`). Nothing is dropped, resampled or clipped.

Round trip: `write_log` prints every float by its shortest exact representation (Python's
`repr`), and unit scaling by powers of ten is done on the decimal text, not by a floating-point
multiplication, so `read_log(write_log(log))` reproduces every array bit for bit.
"""

import csv
import math
import os
import re
import tempfile
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from decimal import Decimal
from pathlib import Path
from typing import NamedTuple

import numpy as np

from data import sensors

__all__ = [
    "CANONICAL_COLUMNS",
    "TIME_STEP_TOLERANCE",
    "UNITS",
    "LogError",
    "RigLog",
    "check_log",
    "make_log",
    "read_log",
    "write_log",
]

# Each quantity's accepted units, as the power of ten that takes a value to SI.
# `None` is the unit of a column named by the bare quantity (only `contact`, dimensionless).
_PRESSURE_UNITS: dict[str | None, int] = {"MPa": 6, "kPa": 3, "Pa": 0, "bar": 5}
UNITS: Mapping[str, Mapping[str | None, int]] = {
    "t": {"s": 0, "ms": -3},
    "z": {"m": 0, "mm": -3},
    "v": {"mps": 0, "mmps": -3},
    "p1": _PRESSURE_UNITS,
    "p2": _PRESSURE_UNITS,
    "u1": {"V": 0},
    "u2": {"V": 0},
    "contact": {None: 0},
}
_REQUIRED = ("t", "z", "p1", "p2", "u1", "u2")
_SI_UNIT = {"t": "s", "z": "m", "v": "m/s", "p1": "Pa", "p2": "Pa", "u1": "V", "u2": "V"}

# The columns `write_log` writes, in order; `v_mps` only when the log has a velocity, then
# `contact` when it has one, then the extra columns.
CANONICAL_COLUMNS = ("t_s", "z_m", "v_mps", "p1_MPa", "p2_MPa", "u1_V", "u2_V")
_CANONICAL_EXP = {"t": 0, "z": 0, "v": 0, "p1": 6, "p2": 6, "u1": 0, "u2": 0, "contact": 0}

# Largest accepted deviation of one time step from the median step, relative to the median step;
# the same tolerance applies between a `Tc_s` metadata line and the log's sample period. In a 1 ms
# log, 1 % lets through timestamps printed to 10 us, or float32 seconds up to t = 128 s (one ulp is
# 7.6 us there); a missed or doubled sample (100 %) is far outside it. Rig firmware that logs
# longer runs should log integer ticks or milliseconds, not float32 seconds.
TIME_STEP_TOLERANCE = 0.01

_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")


class LogError(ValueError):
    """A rig log that cannot be used; the message is one line: file, line or column, reason."""


@dataclass(frozen=True, eq=False)
class RigLog:
    """One rig log in SI units, one array element per controller period.

    Attributes:
        t: time [s], shape (n,), strictly increasing and evenly spaced in a checked log.
        z: piston position [m], 0 at the bottom stop, shape (n,).
        p1: upper-chamber pressure [Pa, gauge], shape (n,).
        p2: lower-chamber pressure [Pa, gauge], shape (n,).
        u1: valve 1 voltage as commanded [V], held for the period, shape (n,).
        u2: valve 2 voltage as commanded [V], shape (n,).
        v: piston velocity [m/s], shape (n,), or None when the log has none.
        contact: touchdown switch (0.0 or 1.0), shape (n,), or None.
        extra: other columns by their column name, shape (n,) each, as read (float64 or str).
        meta: the `# key: value` metadata lines, values as text.
        source: the file the log came from, or "<memory>".

    Every array is a 1-D float64 array of the same length (checked on construction; `ValueError`
    names the field). Equality is identity: compare arrays with numpy, not logs with `==`.
    """

    t: np.ndarray
    z: np.ndarray
    p1: np.ndarray
    p2: np.ndarray
    u1: np.ndarray
    u2: np.ndarray
    v: np.ndarray | None = None
    contact: np.ndarray | None = None
    extra: dict[str, np.ndarray] = field(default_factory=dict)
    meta: dict[str, str] = field(default_factory=dict)
    source: str = "<memory>"

    def __post_init__(self) -> None:
        n = None
        for name in ("t", "z", "p1", "p2", "u1", "u2", "v", "contact"):
            a = getattr(self, name)
            if a is None and name in ("v", "contact"):
                continue
            if not isinstance(a, np.ndarray) or a.dtype != np.float64 or a.ndim != 1:
                raise ValueError(f"RigLog.{name} must be a 1-D float64 numpy array, got {_desc(a)}")
            if n is None:
                n = a.shape[0]
            elif a.shape[0] != n:
                raise ValueError(f"RigLog.{name} has {a.shape[0]} samples, RigLog.t has {n}")
        if not isinstance(self.extra, dict):
            raise ValueError(f"RigLog.extra must be a dict, got {type(self.extra).__name__}")
        for key, a in self.extra.items():
            if not isinstance(key, str) or not _writable_name(key):
                raise ValueError(f"RigLog.extra key {key!r} is not a usable column name")
            try:
                known = _classify(key) is not None
            except _BadColumn:
                known = True  # a known quantity in a unit the reader refuses
            if known:
                raise ValueError(
                    f"RigLog.extra key {key!r} names a quantity of the log itself; read back it"
                    " would not be an extra column"
                )
            if not isinstance(a, np.ndarray) or a.ndim != 1:
                raise ValueError(f"RigLog.extra[{key!r}] must be a 1-D numpy array, got {_desc(a)}")
            if a.shape[0] != n:
                raise ValueError(
                    f"RigLog.extra[{key!r}] has {a.shape[0]} samples, RigLog.t has {n}"
                )
        if not isinstance(self.meta, dict):
            raise ValueError(f"RigLog.meta must be a dict, got {type(self.meta).__name__}")
        for key, value in self.meta.items():
            if not isinstance(key, str) or not isinstance(value, str):
                raise ValueError(f"RigLog.meta must map str to str, got {key!r}: {value!r}")
            if not key.strip() or key != key.strip() or ":" in key or _has_newline(key):
                raise ValueError(f"RigLog.meta key {key!r} cannot be written as '# key: value'")
            if value != value.strip() or _has_newline(value):
                raise ValueError(f"RigLog.meta[{key!r}] = {value!r} is not a one-line value")

    def __len__(self) -> int:
        """Number of samples (rows)."""
        return int(self.t.shape[0])

    @property
    def Tc(self) -> float:
        """Sample (controller) period [s]: the mean time step, `(t[-1] - t[0]) / (n - 1)`.

        In a checked log every step lies within `TIME_STEP_TOLERANCE` of the median step.
        """
        n = len(self)
        if n < 2:
            raise ValueError(f"RigLog.Tc needs at least 2 samples, the log has {n}")
        return float((self.t[-1] - self.t[0]) / (n - 1))


def make_log(
    t: Iterable[float],
    z: Iterable[float],
    p1: Iterable[float],
    p2: Iterable[float],
    u1: Iterable[float],
    u2: Iterable[float],
    v: Iterable[float] | None = None,
    contact: Iterable[float] | None = None,
    *,
    extra: Mapping[str, Iterable] | None = None,
    meta: Mapping[str, object] | None = None,
    source: str = "<memory>",
) -> RigLog:
    """Build a `RigLog` from array-likes in SI units, copying them into read-only float64 arrays.

    Args:
        t: time [s]. z: position [m]. p1, p2: gauge pressures [Pa]. u1, u2: valve voltages [V].
        v: velocity [m/s] or None. contact: touchdown switch (0/1) or None.
        extra: other columns by name; kept as float64 when numeric, as given otherwise.
        meta: metadata; values are turned into text with `str`.
        source: where the log came from.

    Only the shapes are checked here; `check_log` checks the values as `read_log` would.
    """

    def arr(x: Iterable[float]) -> np.ndarray:
        return _frozen(np.array(x, dtype=np.float64))

    extras = {}
    for key, col in (extra or {}).items():
        a = np.array(col)
        if a.dtype.kind in "biuf":
            a = a.astype(np.float64)
        extras[key] = _frozen(a)
    return RigLog(
        t=arr(t),
        z=arr(z),
        p1=arr(p1),
        p2=arr(p2),
        u1=arr(u1),
        u2=arr(u2),
        v=None if v is None else arr(v),
        contact=None if contact is None else arr(contact),
        extra=extras,
        meta={str(k): str(val) for k, val in (meta or {}).items()},
        source=source,
    )


# --------------------------------------------------------------------------------------------
# Reading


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


class _BadColumn(Exception):
    """A column name with a known quantity and a unit this module does not understand."""


def _unit_of(name: str) -> str | None:
    _, sep, unit = name.rpartition("_")
    return unit if sep else None


def _classify(name: str) -> str | None:
    """The known quantity a column name gives (`None` for an extra column); `_BadColumn` if the
    quantity is known but the unit is not."""
    quantity, sep, suffix = name.rpartition("_")
    unit: str | None = suffix
    if not sep:
        quantity, unit = name, None
    if quantity not in UNITS:
        return None
    units = UNITS[quantity]
    if unit in units:
        return quantity
    expected = " or ".join(_column_name(quantity, u) for u in units)
    if unit is None:
        raise _BadColumn(f"{quantity!r} has no unit; expected {expected}")
    if None in units:
        raise _BadColumn(f"{quantity!r} is dimensionless; name the column {expected!r}")
    near = [u for u in units if u is not None and u.lower() == unit.lower()]
    hint = (
        f" (did you mean {_column_name(quantity, near[0])!r}? units are case-sensitive)"
        if near
        else ""
    )
    raise _BadColumn(f"unknown unit {unit!r} for {quantity!r}; expected {expected}{hint}")


def _column_name(quantity: str, unit: str | None) -> str:
    return quantity if unit is None else f"{quantity}_{unit}"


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


class _BadCell(Exception):
    """A cell that is not a finite decimal number."""


def _to_float(cell: str, exp: int) -> float:
    """The number in `cell` times `10**exp`, rounded once (scaling is done on the decimal text)."""
    if not _NUMBER.fullmatch(cell):
        if not cell:
            raise _BadCell("empty cell")
        try:
            x = float(cell)
        except ValueError:
            raise _BadCell(f"non-numeric cell {cell!r}") from None
        if math.isnan(x):
            raise _BadCell(f"NaN cell {cell!r}")
        if math.isinf(x):
            raise _BadCell(f"infinite cell {cell!r}")
        raise _BadCell(f"cell {cell!r} is not a plain decimal number")
    if exp:
        mantissa, _, e = cell.replace("E", "e").partition("e")
        x = float(f"{mantissa}e{int(e or 0) + exp}")
    else:
        x = float(cell)
    if not math.isfinite(x):
        raise _BadCell(f"cell {cell!r} is too large for a float")
    return x


def _extra_column(cells: list[str]) -> np.ndarray:
    """An unknown column as read: float64 if every cell is a number (NaN included), else text."""
    try:
        return np.array([float(c) for c in cells], dtype=np.float64)
    except ValueError:
        return np.array(cells, dtype=str)


# --------------------------------------------------------------------------------------------
# Checking


class _Problem(NamedTuple):
    reason: str
    quantity: str | None = None  # the column's quantity, with `row`
    row: int = 0  # 0-based sample index
    meta_key: str | None = None  # or the metadata line


def check_log(log: RigLog, *, stroke: float = sensors.STROKE_M) -> None:
    """Check a log's values as `read_log` checks a file's.

    Args:
        log: the log (SI units).
        stroke: the cylinder's stroke [m].

    Raises:
        LogError: naming `log.source`, the sample (row, 0-based), the quantity and the reason.
    """
    problem = _first_problem(log, stroke, _CANONICAL_EXP)
    if problem is not None:
        raise LogError(f"{log.source}: {_where_in_memory(problem)}: {problem.reason}")


def _where_in_memory(problem: _Problem) -> str:
    if problem.meta_key is not None:
        return f"metadata {problem.meta_key!r}"
    return f"row {problem.row}, {problem.quantity!r}"


def _first_problem(log: RigLog, stroke: float, exps: Mapping[str, int]) -> _Problem | None:
    """The first reason the log could not come from the rig, or None.

    `exps` gives each quantity's unit in the source (as a power of ten to SI), for messages.
    """
    n = len(log)
    if n < 2:
        return _Problem(
            f"{n} samples; a log needs at least 2 (the sample period is their spacing)",
            "t",
            max(n - 1, 0),
        )
    for q in ("t", "z", "p1", "p2", "u1", "u2", "v", "contact"):
        a = getattr(log, q)
        if a is None:
            continue
        bad = np.flatnonzero(~np.isfinite(a))
        if bad.size:
            return _Problem(f"{q} = {a[bad[0]]} is not a finite number", q, int(bad[0]))

    # Time: strictly increasing, evenly spaced, in agreement with a `Tc_s` metadata line.
    t = log.t
    dt = np.diff(t)
    bad = np.flatnonzero(dt <= 0)
    if bad.size:
        k = int(bad[0])
        return _Problem(
            f"time {_show(t[k + 1], 't', exps)} does not increase (the row before has"
            f" {_show(t[k], 't', exps)})",
            "t",
            k + 1,
        )
    h = float(np.median(dt))
    problem = _step_change(dt, h, exps)
    if problem is not None:
        return problem
    if "Tc_s" in log.meta:
        text = log.meta["Tc_s"]
        try:
            tc_meta = _to_float(text, 0)
        except _BadCell as e:
            return _Problem(f"Tc_s must be a number of seconds: {e}", meta_key="Tc_s")
        tc = log.Tc
        if abs(tc_meta - tc) > TIME_STEP_TOLERANCE * tc:
            hint = ""
            if abs(tc_meta * 1e3 - tc) <= TIME_STEP_TOLERANCE * tc:
                hint = "; the time column looks like ms, is its header t_s?"
            elif abs(tc_meta * 1e-3 - tc) <= TIME_STEP_TOLERANCE * tc:
                hint = "; the time column looks like s, is its header t_ms?"
            return _Problem(
                f"Tc_s = {text} s disagrees with the time column's sample period {tc:.6g} s"
                f" (tolerance {TIME_STEP_TOLERANCE:.0%}){hint}",
                meta_key="Tc_s",
            )

    # What the rig's sensors can produce: (quantity, accepted range [SI], what a value outside it
    # is, the units a hint may name (unit -> power of ten to SI), the least largest |value| [SI]
    # for a hinted unit to be plausible).
    z_tol, u_tol = sensors.POSITION_TOLERANCE_M, sensors.VOLTAGE_TOLERANCE_V
    p_lo, p_hi = sensors.PRESSURE_LOG_MIN_PA, sensors.PRESSURE_LOG_MAX_PA
    p_what = f"a gauge pressure the PSE520 sensor cannot read ({p_lo / 1e6:g}..{p_hi / 1e6:g} MPa)"
    u_what = f"a valve voltage outside {sensors.U_MIN_V:g}..{sensors.U_MAX_V:g} V"
    z_what = f"a position outside the stroke [0, {stroke:g}] m (tolerance {z_tol * 1e3:g} mm)"
    # A pressure hint names a unit only if the values then reach 10 kPa: any chamber on the rig's
    # supply does, and it keeps "Pa" from explaining every column of small numbers; a voltage
    # hint only if they reach 1 V (a valve commanded near its 5 V null does).
    ranges: list[tuple[str, float, float, str, Mapping[str | None, int], float]] = [
        ("z", -z_tol, stroke + z_tol, z_what, {"m": 0, "mm": -3}, 0.0),
        ("p1", p_lo, p_hi, p_what, _PRESSURE_UNITS, 1e4),
        ("p2", p_lo, p_hi, p_what, _PRESSURE_UNITS, 1e4),
        ("u1", sensors.U_MIN_V - u_tol, sensors.U_MAX_V + u_tol, u_what, {"V": 0, "mV": -3}, 1.0),
        ("u2", sensors.U_MIN_V - u_tol, sensors.U_MAX_V + u_tol, u_what, {"V": 0, "mV": -3}, 1.0),
    ]
    for q, lo, hi, what, candidates, plausible in ranges:
        problem = _range_problem(getattr(log, q), q, exps, lo, hi, what, candidates, plausible)
        if problem:
            return problem
    problem = _metres_as_mm(log, exps)
    if problem:
        return problem
    if log.contact is not None:
        bad = np.flatnonzero((log.contact != 0.0) & (log.contact != 1.0))
        if bad.size:
            k = int(bad[0])
            return _Problem(
                f"contact = {log.contact[k]:g}; the touchdown switch reads 0 or 1", "contact", k
            )
    return None


def _step_change(dt: np.ndarray, h: float, exps: Mapping[str, int]) -> _Problem | None:
    """The first uneven time step: the first step off the median ``h`` by more than the
    tolerance, except where the log starts with a run of such steps: then where the step changes
    (a log whose step changes at row 600 is reported there, not at its first row)."""
    tol = TIME_STEP_TOLERANCE
    bad = np.abs(dt - h) > tol * h
    if not bad.any():
        return None
    k = int(np.argmax(bad))
    if k == 0 and bad.size > 1 and bad[1]:
        # The end of the leading run (there is one, else dt[0] would be the median).
        k = int(np.argmin(np.abs(dt - dt[0]) <= tol * dt[0]))
        return _Problem(
            f"uneven time: the step changes here to {_show(dt[k], 't', exps)}; the {k} steps"
            f" before step by {_show(float(np.median(dt[:k])), 't', exps)} (tolerance {tol:.0%};"
            " a log is never resampled)",
            "t",
            k + 1,
        )
    return _Problem(
        f"uneven time: the step to this row is {_show(dt[k], 't', exps)}, the median step"
        f" {_show(h, 't', exps)} (tolerance {tol:.0%} of it; a log is never resampled)",
        "t",
        k + 1,
    )


# The rig's piston (1649 mm^2, MODEL.md's A) is pushed up by 165 N at this pressure difference,
# against its weight and friction of some 35 N: no log can hold it at the bottom stop so.
LIFTING_DP_PA = 1e5


def _metres_as_mm(log: RigLog, exps: Mapping[str, int]) -> _Problem | None:
    """A ``z_mm`` column holding metres: its whole range lies within 1 mm of the bottom stop
    while ``p2 - p1`` reaches :data:`LIFTING_DP_PA`, which would have lifted the piston."""
    if exps.get("z") != -3:
        return None
    z = log.z
    dp = log.p2 - log.p1
    k = int(np.argmax(dp))
    if np.max(z) < 1e-3 and dp[k] >= LIFTING_DP_PA:
        return _Problem(
            f"every position lies between {np.min(z) * 1e3:g} and {np.max(z) * 1e3:g} mm, at the"
            f" bottom stop, while p2 - p1 reaches {dp[k] / 1e3:g} kPa here, which lifts the"
            " piston: the column looks like m written as mm (is its header z_m?)",
            "z",
            k,
        )
    return None


def _range_problem(
    a: np.ndarray,
    q: str,
    exps: Mapping[str, int],
    lo: float,
    hi: float,
    what: str,
    candidates: Mapping[str | None, int],
    plausible_max: float = 0.0,
) -> _Problem | None:
    """The first sample of `a` [SI] outside [lo, hi], with a hint when the column's numbers would
    fit if read in one of the `candidates` units (unit -> power of ten to SI) and reach
    `plausible_max` [SI] there."""
    outside = (a < lo) | (a > hi)
    bad = np.flatnonzero(outside)
    if not bad.size:
        return None
    k = int(bad[0])
    exp = exps.get(q, 0)
    numbers = a / 10.0**exp  # as written in the file
    fits: list[str] = []
    # Outliers among values that fit are not explained by a unit: hint only when most are out.
    units = candidates if np.mean(outside) > 0.5 else {}
    too_large = a[k] > hi
    for unit, e in units.items():
        # Numbers too large are in a smaller unit than the header says, too small in a larger one
        # (a negative outlier is not explained by any unit).
        if (e >= exp) if too_large else (e <= exp):
            continue
        si = numbers * 10.0**e
        if np.all((si >= lo) & (si <= hi)) and np.max(np.abs(si)) >= plausible_max:
            fits.append(str(unit))
    hint = ""
    if fits:
        span = f"{np.min(numbers):g} .. {np.max(numbers):g}"
        hint = (
            f"; the column's values ({span}) look like {' or '.join(fits)}, not the header's unit"
        )
    return _Problem(f"{q} = {_show(a[k], q, exps)} is {what}{hint}", q, k)


def _show(x: float, q: str, exps: Mapping[str, int]) -> str:
    """A value [SI] as the source wrote it: in its unit, with the SI value when that differs."""
    exp = exps.get(q, 0)
    si = f"{x:.9g} {_SI_UNIT[q]}"
    if not exp:
        return si
    unit = {v: k for k, v in UNITS[q].items()}[exp]
    return f"{x / 10.0**exp:.9g} {unit} ({si})"


# --------------------------------------------------------------------------------------------
# Writing


def write_log(path: str | os.PathLike, log: RigLog, *, stroke: float = sensors.STROKE_M) -> None:
    """Write a log in the canonical form, atomically.

    Layout: the metadata lines `# key: value`, then the header
    `t_s,z_m[,v_mps],p1_MPa,p2_MPa,u1_V,u2_V[,contact][,extra columns...]`, then one row per
    sample. `v_mps` is written only when `log.v` is not None: a log without a measured velocity
    gets no column rather than invented numbers. Floats are printed by their shortest exact
    decimal (`repr`), pressures shifted to MPa on the decimal text, so reading the file back gives
    the same float64 values bit for bit.

    The log is first checked as `read_log` would check the file (`check_log`), so the project
    never writes a log it would refuse to read. The file is written to a temporary file in the
    same folder and moved into place with `os.replace`: a failure leaves any previous file whole.

    Args:
        path: destination file.
        log: the log (SI units).
        stroke: the cylinder's stroke [m], for the position check.

    Raises:
        LogError: naming `path`, the row and the line it would be written on, if the log fails
            the checks; nothing is written then.
    """
    dest = Path(path)
    meta_lines = [f"# {k}: {v}" for k, v in log.meta.items()]
    problem = _first_problem(log, stroke, _CANONICAL_EXP)
    if problem is not None:
        if problem.meta_key is None:
            line_no = len(meta_lines) + 2 + problem.row
            where = f"{_where_in_memory(problem)} (line {line_no} as written)"
        else:
            where = _where_in_memory(problem)
        raise LogError(f"{dest}: {where}: {problem.reason}; nothing written")

    names: list[str] = []
    cols: list[list[str]] = []

    def add(name: str, cells: list[str]) -> None:
        names.append(name)
        cols.append(cells)

    add("t_s", _reprs(log.t))
    add("z_m", _reprs(log.z))
    if log.v is not None:
        add("v_mps", _reprs(log.v))
    add("p1_MPa", [_shift(s, -6) for s in _reprs(log.p1)])
    add("p2_MPa", [_shift(s, -6) for s in _reprs(log.p2)])
    add("u1_V", _reprs(log.u1))
    add("u2_V", _reprs(log.u2))
    if log.contact is not None:
        add("contact", [str(int(c)) for c in log.contact.tolist()])
    for name, a in log.extra.items():
        add(name, _reprs(a) if a.dtype == np.float64 else [str(x) for x in a.tolist()])

    dest_dir = dest.parent if str(dest.parent) else Path(".")
    fd, tmp = tempfile.mkstemp(prefix=f".{dest.name}.", suffix=".tmp", dir=dest_dir)
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as f:
            for line in meta_lines:
                f.write(line + "\n")
            writer = csv.writer(f, lineterminator="\n")
            writer.writerow(names)
            writer.writerows(zip(*cols, strict=True))
            f.flush()
            os.fsync(f.fileno())
        # mkstemp makes the file private (0600); give it the mode a plain open() would have had
        # (the umask read is process-wide, harmless for a file writer).
        os.chmod(tmp, dest.stat().st_mode & 0o7777 if dest.exists() else 0o666 & ~_umask())
        os.replace(tmp, dest)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def _reprs(a: np.ndarray) -> list[str]:
    return [repr(x) for x in a.tolist()]


def _shift(number: str, k: int) -> str:
    """The decimal text `number` times `10**k`, exactly (no binary rounding)."""
    return str(Decimal(number).scaleb(k).normalize()).replace("E", "e")


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


# --------------------------------------------------------------------------------------------
# Small helpers


def _frozen(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def _desc(a: object) -> str:
    if isinstance(a, np.ndarray):
        return f"array of dtype {a.dtype} and shape {a.shape}"
    return type(a).__name__


def _has_newline(s: str) -> bool:
    return "\n" in s or "\r" in s


def _writable_name(name: str) -> bool:
    return (
        bool(name) and name == name.strip() and not _has_newline(name) and not name.startswith("#")
    )
