"""The rig log's format: its columns and units, the in-memory record (`RigLog`, `make_log`)
and the cell and column-name parsers the reader and the record share (`data.logs`)."""

import math
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

import numpy as np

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
