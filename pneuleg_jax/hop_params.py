"""The hopping rig's own numbers (HOPPING.md, CONTRACT.md's ``hop.json``), as pytrees.

- :class:`Body`: the second body of the rig (cylinder, payload, carriage on the guide) and the
  leg's length; ``params.json`` may carry these keys beside MODEL.md's (CONTRACT.md).
- :class:`Hop`: the hop controller's tunables and the switch, and the release height. Every
  field is a float leaf (``jax.grad`` and ``vmap`` see it); the two discrete choices that fix
  the program's shape, the thrust trigger and the switch's delay in whole periods, are
  :class:`HopShape` (static: a change recompiles).

Defaults are HOPPING.md's table (each an assumption of this project, the paper gives none).
``p2f`` defaults to the flight equilibrium ``p1f + F_c / A`` (HOPPING.md: gravity drops out of
the relative motion in flight), so it depends on the plant: :func:`hop_from_dict` fills it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, NamedTuple

from .constants import P_ATM
from .params import RIG_KEYS, Params

TRIGGERS = ("max_compression", "delay")
"""When THRUST starts: at the first sample with ``z`` falling after touchdown (maximum
compression), or ``t_d`` after the switch turned on."""


class Body(NamedTuple):
    """The rig's second body and the leg (HOPPING.md, "Bodies and coordinates"). SI."""

    M: float = 10.0  # cylinder + payload + carriage [kg] (assumed; mass ratio near 8)
    l_r: float = 0.35  # rod length piston -> sole [m] (an offset only)
    F_gc: float = 0.0  # guide Coulomb friction [N]
    B_g: float = 0.0  # guide viscous friction [N s/m]


class Hop(NamedTuple):
    """The hop controller, the touchdown switch and the release (HOPPING.md's defaults)."""

    z_f: float = 0.05  # flight set point, piston position [m]
    p1f: float = 0.25e6  # flight set point, upper chamber, gauge [Pa]
    p2f: float = math.nan  # flight set point, lower chamber, gauge [Pa]; nan: p1f + Fc/A
    a_T: float = 1.0  # thrust amplitude, 0 < a_T <= 1 (u = u0 +- 5 a_T)
    T_T: float = 0.030  # thrust duration [s]
    t_d: float = 0.0  # thrust delay after the switch [s] (trigger "delay")
    h_on: float = 0.002  # switch on at or below this foot height [m]
    h_hys: float = 0.0008  # switch hysteresis: off again above h_on + h_hys [m]
    t_flight_min: float = 0.020  # minimum flight before COMPRESSION may start [s]
    t_thrust_min: float = 0.005  # THRUST lasts at least this long [s]
    h0: float = 0.05  # foot height at release [m]
    t_air: float = 0.0  # flight time the thrust length is adjusted to hold [s]; 0: fixed T_T
    k_air: float = 0.15  # thrust-length change per flight-time error [s/s] (t_air > 0)
    T_T_max: float = 0.08  # longest adjusted thrust [s] (t_air > 0)


class HopShape(NamedTuple):
    """The hop program's discrete choices (static under ``jit``)."""

    trigger: str = "max_compression"  # one of TRIGGERS
    n_d: int = 3  # periods the DSP sees the switch late


HOP_KEYS = tuple(Hop._fields) + tuple(HopShape._fields)
"""The keys of ``hop.json`` (CONTRACT.md)."""


def flight_p2(p: Params, hop: Hop) -> float:
    """``p2f`` [Pa gauge]: the given one, or the flight equilibrium ``p1f + F_c / A``."""
    return hop.p1f + p.Fc / p.A if math.isnan(hop.p2f) else hop.p2f


def hop_from_dict(values: Mapping[str, Any], p: Params) -> tuple[Hop, HopShape]:
    """``(Hop, HopShape)`` from a (partial) ``hop.json`` mapping; missing keys take the
    defaults, ``p2f`` the flight equilibrium of plant ``p``. Unknown keys, non-numbers and
    values outside their physical range raise ``ValueError`` naming the field."""
    unknown = sorted(set(values) - set(HOP_KEYS))
    if unknown:
        raise ValueError(f"unknown hop keys: {', '.join(unknown)} (known: {', '.join(HOP_KEYS)})")
    nums: dict[str, float] = {}
    for name in Hop._fields:
        if name in values:
            v = values[name]
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ValueError(f"{name}: expected a finite number, got {v!r}")
            nums[name] = float(v)
    trigger = values.get("trigger", HopShape().trigger)
    if trigger not in TRIGGERS:
        raise ValueError(f"trigger = {trigger!r}: must be one of {', '.join(TRIGGERS)}")
    n_d = values.get("n_d", HopShape().n_d)
    if isinstance(n_d, bool) or not isinstance(n_d, int) or n_d < 0:
        raise ValueError(f"n_d = {n_d!r}: must be a whole number of periods >= 0")
    hop = Hop(**nums)
    hop = hop._replace(p2f=flight_p2(p, hop))
    return hop, HopShape(trigger=trigger, n_d=n_d)


def _field(values: Mapping[str, Any], name: str, default: float) -> float:
    v = values.get(name, default)
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise ValueError(f"{name}: expected a finite number, got {v!r}")
    return float(v)


def body_from_dict(values: Mapping[str, Any]) -> Body:
    """The :class:`Body` of a ``params.json`` mapping (its :data:`~pneuleg_jax.params.RIG_KEYS`;
    MODEL.md's keys are left to :func:`~pneuleg_jax.params.params_from_dict`); missing keys take
    HOPPING.md's defaults. A non-physical value raises ``ValueError`` naming the field."""
    body = Body(*(_field(values, name, getattr(Body(), name)) for name in RIG_KEYS))
    for name in ("M", "l_r"):
        if not getattr(body, name) > 0:
            raise ValueError(f"{name} = {getattr(body, name):g}: must be > 0")
    for name in ("F_gc", "B_g"):
        if getattr(body, name) < 0:
            raise ValueError(f"{name} = {getattr(body, name):g}: must be >= 0")
    return body


SWITCH_RANGE = 0.008
"""The E2K-X8ME1's sensing range [m] (HOPPING.md): ``h_on`` beyond it cannot be seen."""


def check_hop(hop: Hop, p: Params, body: Body) -> Hop:
    """Refuse a hop that cannot run on plant ``p`` with body ``body`` (concrete values), naming
    the field: a thrust that cannot lift the rig, flight set points outside the stroke or the
    supply, a switch outside its range, a drop height the switch already sees. Returns ``hop``."""

    def need(ok: bool, name: str, rule: str) -> None:
        if not ok:
            raise ValueError(f"{name} = {getattr(hop, name):g}: {rule}")

    need(0.0 < hop.a_T <= 1.0, "a_T", "must be in (0, 1] (a_T = 0 gives no thrust)")
    need(hop.T_T > 0.0, "T_T", "must be > 0 s (no thrust, no hop)")
    lift = max(p.Fs, p.Fc) + body.M * p.g
    need(
        p.ps * p.A > lift,
        "a_T",
        f"the thrust cannot lift the rig: even the full supply on the upper chamber,"
        f" ps A = {p.ps * p.A:.4g} N, is below M g + max(F_s, F_c) = {lift:.4g} N",
    )
    need(0.0 <= hop.z_f <= p.s, "z_f", f"must be inside the stroke [0, {p.s:g}] m")
    for name in ("p1f", "p2f"):
        need(getattr(hop, name) > -P_ATM, name, f"must be > {-P_ATM:g} Pa gauge (absolute > 0)")
        need(
            getattr(hop, name) <= p.ps,
            name,
            f"above the supply pressure ps = {p.ps:g} Pa gauge; no valve opening reaches it",
        )
    for name in ("t_d", "t_flight_min", "t_thrust_min", "h_hys", "t_air"):
        need(getattr(hop, name) >= 0.0, name, "must be >= 0")
    if hop.t_air > 0.0:
        need(
            hop.t_air > hop.t_flight_min,
            "t_air",
            f"a flight time to hold must be longer than the minimum flight"
            f" t_flight_min = {hop.t_flight_min:g} s (0 turns the adjustment off)",
        )
        need(0.0 < hop.k_air <= 1.0, "k_air", "must be in (0, 1] s/s (0.15 by default)")
        need(hop.T_T_max >= hop.T_T, "T_T_max", f"must be at least T_T = {hop.T_T:g} s")
    need(
        0.0 < hop.h_on <= SWITCH_RANGE,
        "h_on",
        f"must be inside the switch's sensing range (0, {SWITCH_RANGE:g}] m",
    )
    off = hop.h_on + hop.h_hys
    need(
        hop.h0 > off,
        "h0",
        f"below the switch's range: the foot must start above h_on + h_hys = {off:g} m, where"
        " the switch is off",
    )
    return hop
