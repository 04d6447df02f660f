"""Checking a rig log's values as the rig's sensors bound them (`check_log`)."""

from collections.abc import Mapping
from typing import NamedTuple

import numpy as np

from data import sensors
from data.log_format import (
    _CANONICAL_EXP,
    _PRESSURE_UNITS,
    _SI_UNIT,
    TIME_STEP_TOLERANCE,
    UNITS,
    LogError,
    RigLog,
    _BadCell,
    _to_float,
)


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
