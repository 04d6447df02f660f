"""Model parameters, controller gains and the scenario, as immutable pytrees.

All three are ``NamedTuple`` s of floats: every number is a pytree leaf, so ``jax.grad`` and
``jax.vmap`` see it, and changing a value never retraces a jitted rollout. Values are SI;
pressures in :class:`Scenario` and ``Params.ps`` are gauge (MODEL.md), the plant converts to
absolute where thermodynamics needs it.

The ``*_from_dict`` builders are the checked entry points used by files and the CLI: they
refuse unknown keys, non-numbers and non-physical values with a ``ValueError`` naming the field.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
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


class Gains(NamedTuple):
    """Energy-PD controller gains (paper eq. 12, 13, 16) and its sample period."""

    Kp1: float = 0.0458  # proportional gain, valve 1 [V/J]
    Kp2: float = 0.0458  # proportional gain, valve 2 [V/J]
    Kd1: float = 0.0001  # derivative gain, valve 1 [V s/J]
    Kd2: float = 0.0001  # derivative gain, valve 2 [V s/J]
    dE1: float = 0.0  # energy offset added to E1d [J] (eq. 16)
    dE2: float = 0.0  # energy offset added to E2d [J] (eq. 16)
    Tc: float = 1e-3  # controller period, zero-order hold [s]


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


def check_gains(g: Gains) -> Gains:
    """Refuse gains that no controller can run (concrete values only); returns ``g``."""
    _require(g.Tc > 0, "Tc", g.Tc, "> 0 s")
    return g


def check_scenario(sc: Scenario, p: Params) -> Scenario:
    """Refuse a scenario that does not fit the plant ``p`` (concrete values only)."""
    for name in ("z0", "zd"):
        value = getattr(sc, name)
        _require(0 <= value <= p.s, name, value, f"inside the stroke [0, {p.s:g}] m")
    for name in ("p10", "p20", "p1d", "p2d"):
        value = getattr(sc, name)
        _require(value > -P_ATM, name, value, f"> {-P_ATM:g} Pa gauge (absolute > 0)")
    return sc


def params_from_dict(values: Mapping[str, Any]) -> Params:
    """Parameters from a (partial) mapping of MODEL.md symbols; missing keys take the defaults."""
    return check_params(_build(Params, values, "params"))


def gains_from_dict(values: Mapping[str, Any]) -> Gains:
    """Gains from a (partial) mapping; missing keys take the paper's values."""
    return check_gains(_build(Gains, values, "gains"))


def scenario_from_dict(values: Mapping[str, Any], params: Params) -> Scenario:
    """Scenario from a (partial) mapping; missing keys take the paper's scenario."""
    return check_scenario(_build(Scenario, values, "scenario"), params)


def read_json_object(path: str | Path, what: str) -> dict[str, Any]:
    """Read a flat JSON object from ``path``, refusing anything else with a ``ValueError``."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ValueError(f"{what} file {path}: cannot read ({exc.strerror})") from None
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(
            f"{what} file {path}: not valid JSON ({exc.msg}, line {exc.lineno})"
        ) from None
    if not isinstance(obj, dict):
        raise ValueError(f"{what} file {path}: expected a JSON object, got {type(obj).__name__}")
    return obj


def _from_file(path: str | Path, what: str, build: Any) -> Any:
    try:
        return build(read_json_object(path, what))
    except ValueError as exc:
        msg = str(exc)
        raise ValueError(
            msg if msg.startswith(f"{what} file") else f"{what} file {path}: {msg}"
        ) from None


def load_params(path: str | Path) -> Params:
    """Read ``params.json`` (CONTRACT.md): a flat object of SI values keyed by MODEL.md symbols."""
    return _from_file(path, "params", params_from_dict)


GAINS_EXTRA_KEYS = ("plant", "dead_band_J")
"""Keys of ``gains.json`` beside the gains (CONTRACT.md allows extra keys): the plant the gains
were tuned on, and the firmware's energy-error dead band. Readers of the gains skip them."""


def load_gains(path: str | Path) -> Gains:
    """Read ``gains.json`` (CONTRACT.md); the extra keys of :data:`GAINS_EXTRA_KEYS` are skipped."""
    return _from_file(
        path,
        "gains",
        lambda d: gains_from_dict({k: v for k, v in d.items() if k not in GAINS_EXTRA_KEYS}),
    )


def load_scenario(path: str | Path, params: Params) -> Scenario:
    """Read a scenario JSON file (keys of :class:`Scenario`, SI, gauge pressures)."""
    return _from_file(path, "scenario", lambda d: scenario_from_dict(d, params))


def as_dict(tree: Params | Gains | Scenario) -> dict[str, float]:
    """A JSON-ready dict of plain floats."""
    return {name: float(value) for name, value in zip(tree._fields, tree, strict=True)}
