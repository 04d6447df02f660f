"""The firmware's specification: the controller's constants in TI IQmath Q formats, the runtime
quantities' formats and bounds, and what an export was made from.

Fixed point, as IQmath does it on the TMS320F2812: a quantity ``x`` in format ``Qn`` is the
int32 ``round(x 2^n)``; its range is ``[-2^(31-n), (2^31 - 1) 2^-n]``, its resolution ``2^-n``. A
product of ``a`` (``Qa``) and ``b`` (``Qb``) into ``Qr`` is ``(int64 a * b) >> (Qa + Qb - Qr)``:
the shift truncates towards minus infinity (the C28x's arithmetic shift), as ``_IQNmpy`` does.
Sums and differences in one format are exact while they stay in range.

Q rule (auto mode). Each runtime quantity has a documented bound (:func:`quantity_bounds`) and
gets the largest Q in ``[1, 30]`` (IQmath's ``_IQ1`` .. ``_IQ30``) whose range holds it:

    z   position and the chamber lengths h1 = s + z10 - z, h2 = z + z20   [m]
    p   gauge pressures (the PSE520's accepted range)                      [Pa]
    ph  products p h and their differences p_d h_d - p h                  [Pa m]
    e   energy errors dE_i = E_id - E_i and their one-period differences  [J]
    u   the command sum u_0 + K_p dE + (K_d/T_c) (dE - dE_prev)          [V]

A constant that is added to or compared with a runtime quantity is stored in that quantity's
format (``s z10 z20 z_d`` in ``z``; ``p_1d p_2d`` in ``p``; ``dE_i`` in ``e``; ``u_0`` and the
0..10 V limits in ``u``). A constant that only multiplies (``A/(k-1)``, ``K_p``, ``K_d/T_c``), or
is exported for information only (``A k T_c K_d``), gets the best Q for its own value. With
``q=N`` (``--q N``) everything is in ``QN``, IQmath's ``GLOBAL_Q`` style; a constant or a
quantity bound that does not fit is refused with its value, the format and the format's range.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any, NamedTuple

import data.sensors as sensors
from data.io import load_gains
from pneuleg_jax.constants import U_MAX, U_MIN
from pneuleg_jax.params import Gains, Params, Scenario, as_dict, check_gains

Q_MIN = 1
Q_MAX = 30
"""IQmath's formats: ``_IQ1`` .. ``_IQ30`` (32-bit signed)."""

QUANTITIES = ("z", "p", "ph", "e", "u")
HEADER_NAME = "pneuleg_gains.h"
JSON_NAME = "pneuleg_gains.json"


# --- Q numbers --------------------------------------------------------------------------------
def q_range(q: int) -> tuple[float, float]:
    """``(lowest, highest)`` value of the int32 format ``Qq``."""
    return -(2.0 ** (31 - q)), (2**31 - 1) / 2.0**q


def _fits(value: float, q: int) -> bool:
    return -(2**31) <= math.floor(value * 2.0**q + 0.5) <= 2**31 - 1


def best_q(value: float, name: str) -> int:
    """The largest ``Q`` in ``[Q_MIN, Q_MAX]`` whose range holds ``value`` (a bound or a
    constant); refuses one that fits none."""
    for q in range(Q_MAX, Q_MIN - 1, -1):
        if _fits(value, q):
            return q
    lo, hi = q_range(Q_MIN)
    raise ValueError(
        f"{name} = {value:.6g} does not fit any IQmath format (Q{Q_MIN} holds [{lo:g}, {hi:g}])"
    )


def to_iq(value: float, q: int, name: str) -> int:
    """``value`` as a ``Qq`` integer, rounded to nearest; refuses one outside the range."""
    if not _fits(value, q):
        lo, hi = q_range(q)
        raise ValueError(f"{name} = {value:.6g} does not fit Q{q} (range [{lo:.10g}, {hi:.10g}])")
    return math.floor(value * 2.0**q + 0.5)


# --- the gains file, strictly -----------------------------------------------------------------
def read_gains_strict(path: str | Path, allow_unusual: bool = False) -> Gains:
    """Read ``gains.json`` (CONTRACT.md) as every command does (``data.io.load_gains``): every
    gain and ``Tc`` present (firmware must not run a default it was not given), numbers, finite,
    gains >= 0, ``Tc > 0`` (and plausible unless ``allow_unusual``); other keys ignored."""
    return load_gains(path, allow_unusual)


def file_sha256(path: str | Path) -> str:
    """Hex SHA-256 of a file's bytes."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


# --- the firmware constants -------------------------------------------------------------------
class Constant(NamedTuple):
    """One header constant: exact value, its Q format and the stored integer."""

    name: str  # C macro stem, e.g. "KP1" -> PNEULEG_KP1, PNEULEG_KP1_Q, PNEULEG_KP1_IQ
    value: float  # SI value
    unit: str
    q: int
    iq: int  # round(value 2^q)
    doc: str

    @property
    def stored(self) -> float:
        """The value the fixed-point firmware actually holds."""
        return self.iq / 2.0**self.q


class FirmwareSpec(NamedTuple):
    """Everything the header says: constants, the runtime quantities' formats and bounds, and
    what it was made from."""

    constants: dict[str, Constant]
    q: dict[str, int]  # runtime quantity -> Q
    bounds: dict[str, float]  # runtime quantity -> the bound its Q holds (SI)
    inputs: dict[str, tuple[float, float]]  # "z", "p": the range inputs are clamped to (SI)
    global_q: int | None  # the requested --q, or None (auto)
    provenance: dict[str, Any]

    def iq(self, name: str) -> int:
        return self.constants[name].iq

    def cq(self, name: str) -> int:
        return self.constants[name].q


def quantity_bounds(p: Params, g: Gains, sc: Scenario) -> dict[str, float]:
    """The largest magnitude each runtime quantity can take (module docstring), SI.

    ``z`` : the stroke plus the log reader's tolerance, and the longest chamber length
    ``s + max(z10, z20)`` plus that tolerance. ``p`` : the PSE520's accepted range
    (``data.sensors``) and the set points. ``ph`` : twice ``p h`` (a difference of two).
    ``e`` : twice ``A/(k-1) ph + |dE|`` (the one-period difference). ``u`` : ``u_0`` plus both
    PD terms at their bounds, the larger channel.
    """
    tol = sensors.POSITION_TOLERANCE_M
    h = p.s + max(p.z10, p.z20) + tol
    z = max(p.s + tol, h)
    pres = max(sensors.PRESSURE_LOG_MAX_PA, -sensors.PRESSURE_LOG_MIN_PA, abs(sc.p1d), abs(sc.p2d))
    ph = 2.0 * pres * h
    c = abs(p.A / (p.k - 1.0))
    e_one = c * ph + max(abs(g.dE1), abs(g.dE2))
    e = 2.0 * e_one
    u = max(
        abs(p.u0) + abs(kp) * e_one + abs(kd / g.Tc) * e
        for kp, kd in ((g.Kp1, g.Kd1), (g.Kp2, g.Kd2))
    )
    return {"z": z, "p": pres, "ph": ph, "e": e, "u": u}


def input_ranges(p: Params, sc: Scenario) -> dict[str, tuple[float, float]]:
    """What the firmware clamps its float inputs to before conversion (a reading outside is a
    sensor fault): ``z`` the stroke plus the log reader's tolerance [m], ``p`` the PSE520's
    accepted gauge range, widened to the set points [Pa]. Inside these, no quantity leaves the
    bounds of :func:`quantity_bounds`."""
    tol = sensors.POSITION_TOLERANCE_M
    p_hi = max(sensors.PRESSURE_LOG_MAX_PA, sc.p1d, sc.p2d)
    p_lo = min(sensors.PRESSURE_LOG_MIN_PA, sc.p1d, sc.p2d)
    return {"z": (-tol, p.s + tol), "p": (p_lo, p_hi)}


# name, value(p, g, sc), unit, format ("own" or a runtime quantity), description
_CONSTANTS = (
    ("A", lambda p, g, sc: p.A, "m^2", "own", "effective piston area"),
    ("S", lambda p, g, sc: p.s, "m", "z", "stroke"),
    ("Z10", lambda p, g, sc: p.z10, "m", "z", "upper dead volume as piston travel"),
    ("Z20", lambda p, g, sc: p.z20, "m", "z", "lower dead volume as piston travel"),
    ("K", lambda p, g, sc: p.k, "-", "own", "ratio of specific heats"),
    ("U0", lambda p, g, sc: p.u0, "V", "u", "valve null voltage"),
    ("TC", lambda p, g, sc: g.Tc, "s", "own", "controller period"),
    ("KP1", lambda p, g, sc: g.Kp1, "V/J", "own", "proportional gain, valve 1"),
    ("KP2", lambda p, g, sc: g.Kp2, "V/J", "own", "proportional gain, valve 2"),
    ("KD1", lambda p, g, sc: g.Kd1, "V s/J", "own", "derivative gain, valve 1"),
    ("KD2", lambda p, g, sc: g.Kd2, "V s/J", "own", "derivative gain, valve 2"),
    ("DE1", lambda p, g, sc: g.dE1, "J", "e", "energy offset, chamber 1 (eq. 16)"),
    ("DE2", lambda p, g, sc: g.dE2, "J", "e", "energy offset, chamber 2 (eq. 16)"),
    ("ZD", lambda p, g, sc: sc.zd, "m", "z", "desired position"),
    ("P1D", lambda p, g, sc: sc.p1d, "Pa", "p", "desired upper pressure, gauge"),
    ("P2D", lambda p, g, sc: sc.p2d, "Pa", "p", "desired lower pressure, gauge"),
    # derived: what the fixed-point step multiplies and adds with
    ("CE", lambda p, g, sc: p.A / (p.k - 1.0), "m^2", "own", "A/(k-1): energy per p h"),
    ("L1", lambda p, g, sc: p.s + p.z10, "m", "z", "s + z10: h1 = L1 - z"),
    ("KDT1", lambda p, g, sc: g.Kd1 / g.Tc, "V/J", "own", "Kd1/Tc: gain on dE1 - dE1_prev"),
    ("KDT2", lambda p, g, sc: g.Kd2 / g.Tc, "V/J", "own", "Kd2/Tc: gain on dE2 - dE2_prev"),
    ("U_MIN", lambda p, g, sc: U_MIN, "V", "u", "lowest command (MPYE 0..10 V)"),
    ("U_MAX", lambda p, g, sc: U_MAX, "V", "u", "highest command (MPYE 0..10 V)"),
)


def firmware_spec(
    p: Params,
    g: Gains,
    sc: Scenario,
    q: int | None = None,
    provenance: Mapping[str, Any] | None = None,
    dead_band: tuple[float, float] = (0.0, 0.0),
) -> FirmwareSpec:
    """The header's constants and Q formats for plant ``p``, gains ``g`` and set points ``sc``;
    ``q`` forces one format for everything (refusing what does not fit), ``None`` chooses per
    quantity and constant (module docstring). ``dead_band``: the half-widths [J] of the dead
    band on each chamber's energy error (:func:`sensor_dead_band`; 0: none)."""
    for i, b in enumerate(dead_band, 1):
        if not (math.isfinite(b) and b >= 0.0):
            raise ValueError(f"dead band {i} = {b!r} J: must be a finite number >= 0")
    if q is not None and not (isinstance(q, int) and Q_MIN <= q <= Q_MAX):
        raise ValueError(f"--q {q}: IQmath formats are Q{Q_MIN} .. Q{Q_MAX}")
    check_gains(g)
    bounds = quantity_bounds(p, g, sc)
    formats: dict[str, int] = {}
    for name, bound in bounds.items():
        what = f"bound of quantity {name} ({_QUANTITY_DOC[name]})"
        if q is None:
            formats[name] = best_q(bound, what)
        else:
            to_iq(bound, q, what)  # refuses
            formats[name] = q
    constants = {}
    rows = [*_CONSTANTS, *(
        (f"DB{i}", lambda p, g, sc, b=b: b, "J", "e", f"dead band on energy error {i}")
        for i, b in enumerate(dead_band, 1)
    )]  # fmt: skip
    for name, fn, unit, fmt, doc in rows:
        value = float(fn(p, g, sc))
        if q is not None:
            cq = q
        elif fmt == "own":
            cq = best_q(value, name)
        else:
            cq = formats[fmt]
        constants[name] = Constant(name, value, unit, cq, to_iq(value, cq, name), doc)
    spec = FirmwareSpec(constants, formats, bounds, input_ranges(p, sc), q, dict(provenance or {}))
    _shifts(spec)  # refuses a format set the multiplies cannot realise
    return spec


_QUANTITY_DOC = {
    "z": "position and chamber lengths, m",
    "p": "gauge pressure, Pa",
    "ph": "p h and differences, Pa m",
    "e": "energy error and its difference, J",
    "u": "command before saturation, V",
}


def _shifts(spec: FirmwareSpec) -> dict[str, int]:
    """Right shifts of the fixed-point step's multiplies (must be >= 0, as in the C code)."""
    qz, qp, qph, qe, qu = (spec.q[k] for k in QUANTITIES)
    shifts = {"ph": qp + qz - qph, "e": spec.cq("CE") + qph - qe}
    for i in ("1", "2"):
        shifts[f"kp{i}"] = spec.cq(f"KP{i}") + qe - qu
        shifts[f"kdt{i}"] = spec.cq(f"KDT{i}") + qe - qu
    bad = {k: v for k, v in shifts.items() if v < 0}
    if bad:
        raise ValueError(f"Q formats give a negative multiply shift {bad}: choose a smaller --q")
    return shifts


def provenance(
    p: Params,
    g: Gains,
    sc: Scenario,
    *,
    gains_file: str | Path | None = None,
    params_file: str | Path | None = None,
    scenario_file: str | Path | None = None,
) -> dict[str, Any]:
    """What an export was made from: the files and their SHA-256, the values, the version."""
    from pneuleg_jax import __version__

    prov: dict[str, Any] = {"pneuleg_version": __version__}
    for key, path in (("gains", gains_file), ("params", params_file), ("scenario", scenario_file)):
        if path is not None:
            prov[f"{key}_file"] = str(path)
            prov[f"{key}_sha256"] = file_sha256(path)
        elif key != "gains":
            prov[f"{key}_file"] = "defaults (MODEL.md / the paper)"
    prov.update(params=as_dict(p), gains=as_dict(g), scenario=as_dict(sc))
    return prov
