"""Model parameters, controller gains and the scenario, as immutable pytrees.

All three are ``NamedTuple`` s of floats: every number is a pytree leaf, so ``jax.grad`` and
``jax.vmap`` see it, and changing a value never retraces a jitted rollout. Values are SI;
pressures in :class:`Scenario` and ``Params.ps`` are gauge (MODEL.md), the plant converts to
absolute where thermodynamics needs it.

The ``*_from_dict`` builders are the checked entry points used by files and the CLI: they
refuse unknown keys, non-numbers and non-physical values with a ``ValueError`` naming the field.
:data:`PLAUSIBLE` gives each parameter the range a pneumatic cylinder rig can have; the loaders
refuse a value outside it (a unit slip, most likely), unless asked to allow unusual values.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, NamedTuple, TypeVar

from .constants import P_ATM, U_MAX, U_MIN


class Params(NamedTuple):
    """Plant parameters (MODEL.md's table; paper section 2.1). SI units."""

    m: float = 1.277  # piston-rod mass [kg]
    A: float = 1649.34e-6  # effective piston area [m^2]
    s: float = 0.25  # stroke [m]
    z10: float = 0.004  # upper dead volume as piston travel [m]
    z20: float = 0.004  # lower dead volume as piston travel [m]
    Fc: float = 10.0  # Coulomb friction [N]
    Bv: float = 100.0  # viscous friction coefficient [N s/m]
    Fs: float = 12.0  # static (break-away) friction [N]; not in the paper, assumed
    Cd: float = 0.57  # discharge coefficient [-]; MPYE-5-1/4 datasheet with the iso6358 form
    Kv: float = 0.8e-3  # spool travel per volt [m/V]
    Kva: float = 12.5664e-3  # orifice area per spool travel [m^2/m] (the paper's omega)
    u0: float = 5.0  # valve null voltage [V]
    tau_v: float = 4.8e-3  # valve time constant [s]
    Ts: float = 293.15  # supply temperature [K]
    ps: float = 0.52e6  # supply pressure, gauge [Pa]
    R: float = 287.1  # gas constant of air [J/(kg K)]
    k: float = 1.4  # ratio of specific heats [-]
    b: float = 0.23  # critical pressure ratio of the iso6358 flow form [-]
    g: float = 9.81  # gravitational acceleration [m/s^2]
    G1: float = 0.0  # leak conductance, upper chamber to the atmosphere [kg/(s Pa)]; 0: sealed
    G2: float = 0.0  # leak conductance, lower chamber to the atmosphere [kg/(s Pa)]; 0: sealed


class Range(NamedTuple):
    """The values a parameter can plausibly have on a pneumatic cylinder rig, and the units a
    number outside them was most likely written in."""

    lo: float  # SI
    hi: float  # SI
    span: str  # the range as people write it, e.g. "10 kPa .. 2 MPa gauge"
    unit: str  # the SI unit the field is in
    slips: tuple[
        tuple[str, float, float], ...
    ] = ()  # (unit, scale, offset): SI = x * scale + offset


# One row per Params field (README, "Plausible parameter ranges"). Wide on purpose: they bracket
# the cylinders, valves and supplies of bench-top to industrial rigs, so that only a value in the
# wrong unit or of the wrong order of magnitude falls outside.
PLAUSIBLE: dict[str, Range] = {
    "m": Range(0.01, 200.0, "10 g .. 200 kg", "kg", (("g", 1e-3, 0.0),)),
    "A": Range(1e-5, 0.1, "10 mm^2 .. 0.1 m^2", "m^2", (("mm^2", 1e-6, 0.0), ("cm^2", 1e-4, 0.0))),
    "s": Range(0.005, 3.0, "5 mm .. 3 m", "m", (("mm", 1e-3, 0.0), ("cm", 1e-2, 0.0))),
    "z10": Range(1e-5, 0.5, "0.01 mm .. 0.5 m", "m", (("mm", 1e-3, 0.0),)),
    "z20": Range(1e-5, 0.5, "0.01 mm .. 0.5 m", "m", (("mm", 1e-3, 0.0),)),
    "Fc": Range(0.0, 5e3, "0 .. 5 kN", "N"),
    "Bv": Range(0.0, 1e5, "0 .. 1e5 N s/m", "N s/m"),
    "Fs": Range(0.0, 5e3, "0 .. 5 kN", "N"),
    "Cd": Range(0.05, 1.0, "0.05 .. 1", "", (("%", 1e-2, 0.0),)),
    "Kv": Range(1e-5, 1e-2, "0.01 .. 10 mm/V", "m/V", (("mm/V", 1e-3, 0.0),)),
    "Kva": Range(1e-4, 1.0, "0.1 mm^2/mm .. 1 m^2/m", "m", (("mm^2/mm", 1e-3, 0.0),)),
    "u0": Range(1.0, 9.0, "1 .. 9 V", "V", (("mV", 1e-3, 0.0),)),
    "tau_v": Range(1e-4, 1.0, "0.1 ms .. 1 s", "s", (("ms", 1e-3, 0.0),)),
    "Ts": Range(233.15, 373.15, "233 .. 373 K (-40 .. 100 degC)", "K", (("degC", 1.0, 273.15),)),
    "ps": Range(
        1e4,
        2e6,
        "10 kPa .. 2 MPa gauge",
        "Pa",
        (("MPa", 1e6, 0.0), ("bar", 1e5, 0.0), ("kPa", 1e3, 0.0), ("psi", 6894.757, 0.0)),
    ),
    "R": Range(200.0, 600.0, "200 .. 600 J/(kg K)", "J/(kg K)", (("kJ/(kg K)", 1e3, 0.0),)),
    "k": Range(1.05, 1.7, "1.05 .. 1.7", ""),
    "b": Range(0.0, 0.9, "0 .. 0.9", "", (("%", 1e-2, 0.0),)),
    "g": Range(0.0, 9.9, "0 .. 9.9 m/s^2 (along the axis; 0 lying flat)", "m/s^2",
               (("cm/s^2", 1e-2, 0.0),)),
    # 1e-8 kg/(s Pa) loses 3 g/s at 3 bar gauge, about 150 l/min (ANR): a cylinder that leaks
    # more would not hold a pressure.
    "G1": Range(0.0, 1e-8, "0 .. 1e-8 kg/(s Pa)", "kg/(s Pa)"),
    "G2": Range(0.0, 1e-8, "0 .. 1e-8 kg/(s Pa)", "kg/(s Pa)"),
}  # fmt: skip


class Gains(NamedTuple):
    """Energy-PD controller gains (paper eq. 12, 13, 16) and its sample period."""

    Kp1: float = 0.0458  # proportional gain, valve 1 [V/J]
    Kp2: float = 0.0458  # proportional gain, valve 2 [V/J]
    Kd1: float = 0.0001  # derivative gain, valve 1 [V s/J]
    Kd2: float = 0.0001  # derivative gain, valve 2 [V s/J]
    dE1: float = 0.0  # energy offset added to E1d [J] (eq. 16)
    dE2: float = 0.0  # energy offset added to E2d [J] (eq. 16)
    Tc: float = 1e-3  # controller period, zero-order hold [s]


GAINS_PLAUSIBLE: dict[str, Range] = {
    # A DSP's control period; the gains themselves have no rig-given range (tuning picks them).
    "Tc": Range(1e-5, 0.1, "10 us .. 100 ms", "s", (("ms", 1e-3, 0.0), ("us", 1e-6, 0.0))),
}


class Scenario(NamedTuple):
    """Initial state and set points. Pressures are gauge [Pa], positions [m]."""

    z0: float = 0.03  # initial piston position [m]
    p10: float = 0.23e6  # initial upper-chamber pressure, gauge [Pa]
    p20: float = 0.24366e6  # initial lower-chamber pressure, gauge [Pa]
    zd: float = 0.09  # desired piston position [m]
    p1d: float = 0.3e6  # desired upper-chamber pressure, gauge [Pa]
    p2d: float = 0.31366e6  # desired lower-chamber pressure, gauge [Pa]


PAPER_GAINS = Gains()
PAPER_SCENARIO = Scenario()

T = TypeVar("T", Params, Gains, Scenario)


def _number(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"{name}: expected a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name}: expected a finite number, got {value!r}")
    return value


def _build(cls: type[T], values: Mapping[str, Any], what: str) -> T:
    unknown = sorted(set(values) - set(cls._fields))
    if unknown:
        raise ValueError(
            f"{what}: unknown key(s) {', '.join(unknown)}; known: {' '.join(cls._fields)}"
        )
    return cls(**{name: _number(name, v) for name, v in values.items()})


def _require(cond: bool, name: str, value: float, rule: str) -> None:
    if not cond:
        raise ValueError(f"{name} = {value:g}: must be {rule}")


def check_params(p: Params) -> Params:
    """Refuse non-physical plant parameters (concrete values only); returns ``p``."""
    for name in ("m", "A", "s", "z10", "z20", "Kv", "Kva", "tau_v", "Ts", "R"):
        _require(getattr(p, name) > 0, name, getattr(p, name), "> 0")
    for name in ("Fc", "Bv", "Fs", "g"):
        _require(getattr(p, name) >= 0, name, getattr(p, name), ">= 0")
    _require(0 < p.Cd <= 1, "Cd", p.Cd, "in (0, 1]")
    _require(U_MIN < p.u0 < U_MAX, "u0", p.u0, f"inside ({U_MIN:g}, {U_MAX:g}) V")
    _require(p.ps > 0, "ps", p.ps, "> 0 Pa gauge")
    _require(p.k > 1, "k", p.k, "> 1")
    _require(0 <= p.b < 1, "b", p.b, "in [0, 1)")
    return p


def unusual(tree: Params | Gains) -> list[str]:
    """What is implausible in ``tree`` (:data:`PLAUSIBLE`, :data:`GAINS_PLAUSIBLE`), one message
    per field, each naming the field, its value, the range and the unit it was most likely
    written in."""
    return [_unusual(tree, name) for name in _ranges(tree) if _outside(tree, name)]


def _ranges(tree: Params | Gains) -> Mapping[str, Range]:
    return GAINS_PLAUSIBLE if isinstance(tree, Gains) else PLAUSIBLE


def _outside(tree: Params | Gains, name: str) -> bool:
    r = _ranges(tree)[name]
    return not r.lo <= float(getattr(tree, name)) <= r.hi


def _unusual(tree: Params | Gains, name: str) -> str:
    r, value = _ranges(tree)[name], float(getattr(tree, name))
    default = float(getattr(type(tree)(), name))
    fits = [
        (abs(math.log(si / default)) if si > 0 and default > 0 else 0.0, unit)
        for unit, scale, offset in r.slips
        if r.lo <= (si := value * scale + offset) <= r.hi
    ]
    shown = f"{value:g} {r.unit}".strip()
    hint = f": did you mean {value:g} {min(fits)[1]}?" if fits else ""
    return f"{name} = {shown}{hint} (plausible on a pneumatic rig: {r.span})"


def _slipped(tree: Params | Gains, name: str) -> bool:
    """Whether ``tree.name`` is outside its plausible range and one of its slips explains it."""
    r, value = _ranges(tree)[name], float(getattr(tree, name))
    return _outside(tree, name) and any(r.lo <= value * a + b <= r.hi for _, a, b in r.slips)


def check_plausible(tree: T) -> T:
    """Refuse a value outside its plausible range (concrete values only); returns ``tree``."""
    _refuse(unusual(tree))
    return tree


def _refuse(found: list[str]) -> None:
    if found:
        raise ValueError("; ".join(found) + "; pass allow_unusual=True if it is meant")


GAINS_REQUIRED = Gains._fields
"""Every gains file gives all of these (CONTRACT.md): firmware must not run a default it was not
given. Other keys (a record of the plant they were tuned on, ...) are welcome and ignored."""


def check_gains(g: Gains) -> Gains:
    """Refuse gains that no controller can run (concrete values only); returns ``g``."""
    for name in ("Kp1", "Kp2", "Kd1", "Kd2"):
        value = getattr(g, name)
        _require(value >= 0, name, value, ">= 0 (a negative gain drives the error up)")
    _require(g.Tc > 0, "Tc", g.Tc, "> 0 s")
    return g


def check_scenario(sc: Scenario, p: Params) -> Scenario:
    """Refuse a scenario that does not fit the plant ``p`` (concrete values only): positions
    outside the stroke, pressures below vacuum, set points above the supply (no valve opening
    reaches them)."""
    for name in ("z0", "zd"):
        value = getattr(sc, name)
        _require(0 <= value <= p.s, name, value, f"inside the stroke [0, {p.s:g}] m")
    for name in ("p10", "p20", "p1d", "p2d"):
        value = getattr(sc, name)
        _require(value > -P_ATM, name, value, f"> {-P_ATM:g} Pa gauge (absolute > 0)")
    for name in ("p1d", "p2d"):
        value = getattr(sc, name)
        if value > p.ps:
            raise ValueError(
                f"{name} = {value:g} Pa: above the supply pressure ps = {p.ps:g} Pa gauge; no"
                " valve opening reaches it"
            )
    return sc


RIG_KEYS = ("M", "l_r", "F_gc", "B_g")
"""The hopping rig's keys a ``params.json`` may carry beside MODEL.md's (CONTRACT.md, HOPPING.md):
:func:`params_from_dict` passes over them (the clamped cylinder has no second body), and
:func:`pneuleg_jax.hop_params.body_from_dict` reads them."""


def params_from_dict(values: Mapping[str, Any], allow_unusual: bool = True) -> Params:
    """Parameters from a (partial) mapping of MODEL.md symbols; missing keys take the defaults;
    the hopping rig's :data:`RIG_KEYS` are passed over. ``allow_unusual=False`` also refuses
    values outside :data:`PLAUSIBLE`."""
    p = _build(Params, {k: v for k, v in values.items() if k not in RIG_KEYS}, "params")
    if not allow_unusual:  # a unit slip explains a value better than the physics it breaks
        _refuse([_unusual(p, name) for name in p._fields if _slipped(p, name)])
    check_params(p)
    return p if allow_unusual else check_plausible(p)


def gains_from_dict(
    values: Mapping[str, Any], partial: bool = True, allow_unusual: bool = True
) -> Gains:
    """Gains from a mapping; with ``partial`` missing keys take the paper's values, else every
    key of :data:`GAINS_REQUIRED` must be there. Keys that are not gains are ignored.
    ``allow_unusual=False`` also refuses values outside :data:`GAINS_PLAUSIBLE`."""
    missing = [name for name in GAINS_REQUIRED if name not in values]
    if missing and not partial:
        raise ValueError(f"missing field {', '.join(missing)} (needs {' '.join(GAINS_REQUIRED)})")
    g = check_gains(_build(Gains, {k: v for k, v in values.items() if k in Gains._fields}, ""))
    return g if allow_unusual else check_plausible(g)


def scenario_from_dict(values: Mapping[str, Any], params: Params) -> Scenario:
    """Scenario from a (partial) mapping; missing keys take the paper's scenario."""
    return check_scenario(_build(Scenario, values, "scenario"), params)


def as_dict(tree: Params | Gains | Scenario) -> dict[str, float]:
    """A JSON-ready dict of plain floats."""
    return {name: float(value) for name, value in zip(tree._fields, tree, strict=True)}
