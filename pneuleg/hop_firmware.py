"""Hop firmware export: the hop controller's constants for ``firmware/pneuleg_hop.c``, and a
bit-exact emulation of its fixed-point state machine.

The hop firmware is the energy-PD firmware (``firmware/pneuleg_ctrl.c``, constants in
``pneuleg_gains.h`` from :func:`pneuleg.firmware.firmware_spec`) with the FLIGHT set points
``(z_f, p1f, p2f)`` as its set points, inside HOPPING.md's state machine
(:mod:`pneuleg_jax.hop_controller`, whole periods). Its own header ``pneuleg_hop_consts.h``
holds what the state machine adds:

    HOP_TRIGGER        0: maximum compression, 1: a delay after the switch
    HOP_N_T            thrust length T_T, whole periods
    HOP_N_D            thrust delay t_d after the switch, whole periods (trigger 1)
    HOP_N_FLIGHT_MIN   minimum flight, whole periods
    HOP_N_THRUST_MIN   minimum THRUST, whole periods
    HOP_DU             the thrust's command deviation 5 a_T [V], and in the Q format of u
    HOP_N_AIR          flight time t_air to hold, whole periods (0: the thrust stays N_T)
    HOP_K_AIR_Q16      thrust-length change per period of flight-time error k_air, Q16
    HOP_N_T_MAX        longest adjusted thrust T_T_max, whole periods
    HOP_AIR_FROM_HOP   the first hop whose flight sets the thrust
    HOP_AIR_DEAD       flight counts this close to N_AIR [periods] leave the thrust

(the last two are :data:`pneuleg_jax.hop_controller.AIR_FROM_HOP` and ``AIR_DEAD``, exported
so that the C has no number of its own).

Whole periods are ``round(t / T_c)`` (halves up), as :func:`pneuleg_jax.hop_controller.whole`.
The switch's delay ``n_d`` is physical (the sensor's and the wiring's), not the firmware's: it
is not exported. The switch is an input of the step (0 off, else on), as the DSP reads it.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from data import io
from pneuleg import firmware as fw
from pneuleg.firmware import files as fw_files
from pneuleg_jax.controller import Controller
from pneuleg_jax.hop_controller import (
    AIR_DEAD,
    AIR_FROM_HOP,
    AIR_Q,
    THRUST_SPAN_V,
    Timing,
    machine,
    touchdown_switch,
)
from pneuleg_jax.hop_params import (
    TRIGGERS,
    Body,
    Hop,
    HopShape,
    check_hop,
    flight_p2,
    hop_from_dict,
)
from pneuleg_jax.hopping import HopTrajectory, hopping_rig, rig_rollout
from pneuleg_jax.params import Gains, Params, Scenario, as_dict
from pneuleg_jax.settings import DEFAULT_SETTINGS, Settings

HOP_HEADER_NAME = "pneuleg_hop_consts.h"
HOP_JSON_NAME = "pneuleg_hop_consts.json"


class HopConstants(NamedTuple):
    """The state machine's constants (module docstring)."""

    trigger: int  # index into TRIGGERS
    n_T: int
    n_d: int
    n_flight_min: int
    n_thrust_min: int
    du: float  # 5 a_T [V]
    du_iq: int  # du in Q_u
    n_air: int = 0  # flight time to hold [whole periods]; 0: no adjustment
    k_air_q16: int = 0  # k_air in Q16 (AIR_Q)
    n_T_max: int = 0  # longest adjusted thrust [whole periods]


class HopSpec(NamedTuple):
    """Everything the hop firmware is built from: the flight law's spec and the machine's."""

    ctrl: fw.FirmwareSpec  # the energy-PD at the flight set points (pneuleg_gains.h)
    hop: HopConstants  # pneuleg_hop_consts.h
    provenance: dict[str, Any]


def whole_periods(t: float, Tc: float, name: str) -> int:
    """``t`` [s] as whole periods of ``Tc``, ``round(t / Tc)`` with halves up."""
    if not (math.isfinite(t) and t >= 0.0):
        raise ValueError(f"{name} = {t!r} s: must be a finite time >= 0")
    n = math.floor(t / Tc + 0.5)
    if n > 2**30:
        raise ValueError(f"{name} = {t!r} s is {n} periods: more than the firmware counts")
    return n


def flight_scenario(p: Params, hop: Hop) -> Scenario:
    """The flight set points as the energy-PD firmware's scenario (``zd p1d p2d``; the start
    fields keep their defaults, the firmware does not use them)."""
    return Scenario(zd=float(hop.z_f), p1d=float(hop.p1f), p2d=float(flight_p2(p, hop)))


def hop_spec(
    p: Params,
    g: Gains,
    hop: Hop,
    shape: HopShape,
    q: int | None = None,
    provenance: Mapping[str, Any] | None = None,
    dead_band: tuple[float, float] = (0.0, 0.0),
) -> HopSpec:
    """The hop firmware's constants for plant ``p``, gains ``g``, hop ``hop`` and ``shape``;
    ``q`` and ``dead_band`` as in :func:`pneuleg.firmware.firmware_spec` (the dead band off by
    default: the float hop controller has none). Refuses, naming the field, an amplitude outside
    ``0 < a_T <= 1``, a thrust shorter than one period, negative times."""
    if shape.trigger not in TRIGGERS:
        raise ValueError(f"trigger = {shape.trigger!r}: must be one of {', '.join(TRIGGERS)}")
    if not (0.0 < hop.a_T <= 1.0):
        raise ValueError(f"a_T = {hop.a_T!r}: the thrust amplitude must be in (0, 1]")
    sc = flight_scenario(p, hop)
    prov = dict(provenance or {})
    prov.setdefault("hop", {**as_dict(hop), "p2f": sc.p2d, **shape._asdict()})
    ctrl = fw.firmware_spec(p, g, sc, q, prov, dead_band)
    n_T = whole_periods(hop.T_T, g.Tc, "T_T")
    if n_T < 1:
        raise ValueError(f"T_T = {hop.T_T!r} s: shorter than half a period ({g.Tc} s)")
    du = THRUST_SPAN_V * float(hop.a_T)
    qu = ctrl.q["u"]
    fw.to_iq(p.u0 + du, qu, "u0 + 5 a_T")  # the thrust command must fit the command's format
    n_air = whole_periods(hop.t_air, g.Tc, "t_air")
    n_T_max = whole_periods(hop.T_T_max, g.Tc, "T_T_max") if n_air else n_T
    k_air_q16 = math.floor(float(hop.k_air) * 2.0**AIR_Q + 0.5) if n_air else 0
    longest = 2 ** (31 - AIR_Q) - 1  # the thrust length is held in Q16 periods (int32)
    if n_T > longest:
        raise ValueError(f"T_T = {hop.T_T!r} s: more than the firmware's {longest} periods")
    if n_air and not (n_T <= n_T_max <= longest and 1 <= k_air_q16 <= 2**AIR_Q):
        raise ValueError(
            f"T_T_max = {hop.T_T_max!r} s, k_air = {hop.k_air!r}: the firmware's flight-time"
            f" regulator needs T_T <= T_T_max <= {longest} periods and 0 < k_air <= 1"
        )
    consts = HopConstants(
        trigger=TRIGGERS.index(shape.trigger),
        n_T=n_T,
        n_d=whole_periods(hop.t_d, g.Tc, "t_d"),
        n_flight_min=whole_periods(hop.t_flight_min, g.Tc, "t_flight_min"),
        n_thrust_min=whole_periods(hop.t_thrust_min, g.Tc, "t_thrust_min"),
        du=du,
        du_iq=fw.to_iq(du, qu, "5 a_T"),
        n_air=n_air,
        k_air_q16=k_air_q16,
        n_T_max=n_T_max,
    )
    return HopSpec(ctrl, consts, prov)


# --- files ------------------------------------------------------------------------------------
_HOP_DOC = {
    "TRIGGER": "thrust start: 0 maximum compression (z falls), 1 HOP_N_D periods after the switch",
    "N_T": "thrust length T_T [whole periods]",
    "N_D": "thrust delay t_d after the switch [whole periods] (trigger 1)",
    "N_FLIGHT_MIN": "minimum flight before COMPRESSION [whole periods]",
    "N_THRUST_MIN": "minimum THRUST before FLIGHT [whole periods]",
    "N_AIR": "flight time t_air to hold [whole periods]; 0: the thrust stays HOP_N_T",
    "K_AIR_Q16": "thrust-length change per period of flight-time error k_air, Q16",
    "N_T_MAX": "longest adjusted thrust T_T_max [whole periods]",
    "AIR_FROM_HOP": "the first hop whose flight sets the thrust (the first climbs from the drop)",
    "AIR_DEAD": "flight counts this close to HOP_N_AIR [periods] leave the thrust as it is",
}


def hop_header(spec: HopSpec) -> str:
    """The text of ``pneuleg_hop_consts.h`` (module docstring)."""
    h = spec.hop
    lines = [
        "/* pneuleg_hop_consts.h: constants of the hop state machine in firmware/pneuleg_hop.c.",
        " * GENERATED by pneuleg.hop_firmware; do not edit. The flight law's constants (set points",
        " * z_f p1f p2f as PNEULEG_ZD P1D P2D) are in pneuleg_gains.h, exported with it.",
    ]
    if "hop" in spec.provenance:
        body = " ".join(f"{k}={v!r}" for k, v in spec.provenance["hop"].items())
        lines += fw_files._wrap(f"hop (SI, gauge Pa): {body}")
    lines += [" */", "#ifndef PNEULEG_HOP_CONSTS_H", "#define PNEULEG_HOP_CONSTS_H", ""]
    lines += ["#include <stdint.h>", ""]
    ints = (("TRIGGER", h.trigger), ("N_T", h.n_T), ("N_D", h.n_d),
            ("N_FLIGHT_MIN", h.n_flight_min), ("N_THRUST_MIN", h.n_thrust_min),
            ("N_AIR", h.n_air), ("K_AIR_Q16", h.k_air_q16), ("N_T_MAX", h.n_T_max),
            ("AIR_FROM_HOP", AIR_FROM_HOP), ("AIR_DEAD", AIR_DEAD))  # fmt: skip
    for name, value in ints:
        lines += [f"/* {_HOP_DOC[name]} */", f"#define PNEULEG_HOP_{name} INT32_C({value})"]
    qu = spec.ctrl.q["u"]
    lines += [
        f"/* thrust command deviation 5 a_T [V]; stored {h.du_iq / 2.0**qu:.10g} in Q{qu} */",
        f"#define PNEULEG_HOP_DU {fw_files._c_double(h.du)}",
        f"#define PNEULEG_HOP_DU_IQ {fw_files._c_int32(h.du_iq)}",
        "",
        "#endif /* PNEULEG_HOP_CONSTS_H */",
        "",
    ]
    return "\n".join(lines)


def hop_json(spec: HopSpec) -> dict[str, Any]:
    """The hop constants as a JSON-ready dict (beside :func:`pneuleg.firmware.export_json`)."""
    h = spec.hop
    return {
        "trigger": TRIGGERS[h.trigger],
        "n_T": h.n_T,
        "n_d": h.n_d,
        "n_flight_min": h.n_flight_min,
        "n_thrust_min": h.n_thrust_min,
        "n_air": h.n_air,
        "k_air_q16": h.k_air_q16,
        "n_T_max": h.n_T_max,
        "du_V": h.du,
        "du_q": spec.ctrl.q["u"],
        "du_iq": h.du_iq,
        "provenance": spec.provenance,
    }


# --- `pneuleg export GAINS.json --hop HOP.json` ---------------------------------------------
def load_hop(path: str | Path, p: Params, body: Body | None = None) -> tuple[Hop, HopShape]:
    """Read ``hop.json`` (CONTRACT.md) for plant ``p`` and checked as ``pneuleg hop`` checks
    it (:func:`pneuleg_jax.hop_params.check_hop`, with ``body``: the default rig if None);
    errors name the file and the field."""
    try:
        hop, shape = hop_from_dict(io.read_json_object(path, "hop"), p)
        check_hop(hop, p, Body() if body is None else body)
        return hop, shape
    except ValueError as exc:
        msg = str(exc)
        raise ValueError(msg if msg.startswith("hop file") else f"hop file {path}: {msg}") from None


def export_command(
    args: argparse.Namespace,
    g: Gains,
    p: Params,
    band_of: Callable[[Scenario], tuple[float, float]],
) -> int:
    """``pneuleg export GAINS.json --hop HOP.json``: ``pneuleg_gains.h`` at the hop's flight set
    points and ``pneuleg_hop_consts.h`` (``--format json``: the two ``.json``), for
    ``firmware/pneuleg_hop.c``. ``--q`` as for the servo export; ``--dead-band`` through
    ``band_of`` (the export command's rule, at the flight set points). ``--scenario`` is refused:
    the hop's flight set points are the set points."""
    if getattr(args, "scenario", None):
        raise ValueError("--scenario with --hop: the hop file's flight set points are used")
    body = io.load_body(args.params or None)
    hop, shape = load_hop(args.hop, p, body)
    prov = fw.provenance(p, g, flight_scenario(p, hop), gains_file=args.gains,
                         params_file=args.params)  # fmt: skip
    prov.pop("scenario_file", None)
    prov.update(hop_file=str(args.hop), hop_sha256=fw.file_sha256(args.hop))
    band = band_of(flight_scenario(p, hop))
    prov["dead_band_J"] = list(band)
    spec = hop_spec(p, g, hop, shape, args.q, prov, band)
    out = io.prepare_out(args.out)
    if args.format == "json":
        paths = (out / fw.JSON_NAME, out / HOP_JSON_NAME)
        io.write_json(paths[0], fw.export_json(spec.ctrl))
        io.write_json(paths[1], hop_json(spec))
    else:
        paths = (out / fw.HEADER_NAME, out / HOP_HEADER_NAME)
        io.atomic_write_text(paths[0], fw.c_header(spec.ctrl))
        io.atomic_write_text(paths[1], hop_header(spec))
    h, q = spec.hop, spec.ctrl.q
    print(
        f"{paths[0]}, {paths[1]}: Q z{q['z']} p{q['p']} u{q['u']}; trigger {TRIGGERS[h.trigger]},"
        f" thrust {h.n_T} periods at 5 a_T = {h.du:g} V, delay {h.n_d}, minimum flight"
        f" {h.n_flight_min}, minimum thrust {h.n_thrust_min} periods"
        + (f"; flight time held at {h.n_air} periods (k_air {h.k_air_q16 / 2.0**AIR_Q:g}, thrust"
           f" at most {h.n_T_max})" if h.n_air else "")
    )  # fmt: skip
    return 0


# --- the fixed-point hop controller, bit-exact with firmware/pneuleg_hop.c ----------------------
def fixed_hop_controller(spec: HopSpec, *, emit_phase: bool = False) -> Controller:
    """The firmware's fixed-point hop controller: ``step(c, z_q, p1_q, p2_q, switch) ->
    ((u1_q, u2_q), c)`` (``Q_z``/``Q_p`` inputs, ``Q_u`` commands, int64 arrays holding int32
    values), the state machine of :func:`pneuleg_jax.hop_controller.machine` around
    :func:`pneuleg.firmware.fixed_controller`. Bit-exact with ``pneuleg_hop_q_step``."""
    init, step = fw.fixed_controller(spec.ctrl)
    h, c = spec.hop, spec.ctrl.constants
    i64 = jnp.int64
    u0, du = jnp.asarray(c["U0"].iq, i64), jnp.asarray(h.du_iq, i64)
    lo, hi = c["U_MIN"].iq, c["U_MAX"].iq

    def null():
        return u0, u0

    def thrust(f):
        # f: the window's share of the period, a multiple of 2^-AIR_Q (0 or 1 but for the last
        # period of a held flight time's thrust): du f in Q_u, floored as the C's shift
        part = (du * jnp.asarray(f * 2.0**AIR_Q).astype(i64)) >> AIR_Q
        return jnp.clip(u0 + part, lo, hi), jnp.clip(u0 - part, lo, hi)

    tm = Timing(h.n_flight_min, h.n_thrust_min, h.n_d, h.n_T, h.n_air, h.k_air_q16 / 2.0**AIR_Q,
                h.n_T_max)  # fmt: skip
    return machine(Controller(init, step), null, thrust, tm, TRIGGERS[h.trigger], emit_phase)  # type: ignore[arg-type]


def run_fixed_hop_controller(
    spec: HopSpec, z_q, p1_q, p2_q, switch
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(u1_q, u2_q, phase)`` of the fixed-point hop controller on traces of integer inputs
    and the switch as the DSP reads it, one per period."""
    ctrl = fixed_hop_controller(spec, emit_phase=True)

    def body(state, meas):
        u, state = ctrl.step(state, *meas)
        return state, u

    args = tuple(jnp.asarray(np.asarray(v, np.int64)) for v in (z_q, p1_q, p2_q))
    sw = jnp.asarray(np.asarray(switch) != 0)
    _, (u1, u2, ph) = jax.lax.scan(body, ctrl.init(), (*args, sw))
    return np.asarray(u1), np.asarray(u2), np.asarray(ph)


def firmware_hop_controller(
    spec: HopSpec, *, quantise_sensors: bool = False, emit_phase: bool = False
) -> Controller:
    """The fixed-point hop controller as the loop drives it: ``step(c, z, p1, p2, switch) ->
    ((u1, u2), c)`` with SI readings in and volts out, as ``pneuleg_hop_q_step_f`` converts;
    with ``quantise_sensors`` the readings first pass the encoder's grid and the 12-bit converter
    (:func:`pneuleg.firmware.measure`). Drop-in for
    :func:`pneuleg_jax.hop_controller.hop_controller` in :func:`pneuleg_jax.loop.run`."""
    inner = fixed_hop_controller(spec, emit_phase=emit_phase)
    qu = spec.ctrl.q["u"]

    def step(c, z, p1, p2, switch):
        if quantise_sensors:
            z, p1, p2 = fw.measure(z, p1, p2)
        out, c = inner.step(c, *quantise_inputs(spec, z, p1, p2), switch)
        volts = tuple(u / 2.0**qu for u in out[:2])
        return ((*volts, out[2]) if emit_phase else volts), c

    return Controller(inner.init, step)  # type: ignore[arg-type]


def cosimulate_hop(
    p: Params,
    body: Body,
    hop: Hop,
    shape: HopShape,
    spec: HopSpec,
    n_periods: int,
    st: Settings = DEFAULT_SETTINGS,
    *,
    quantise_sensors: bool = False,
) -> HopTrajectory:
    """The hopping rig of :func:`pneuleg_jax.hopping.hop_rollout` with the firmware's
    fixed-point hop controller (``spec``; its ``TC`` the period) in place of the float one,
    seeing the same touchdown switch; with ``quantise_sensors`` it reads the encoder and the
    12-bit converter. ``u1 u2`` are the volts the firmware commanded (``Q_u`` exactly)."""
    Tc = spec.ctrl.constants["TC"].value
    ctrl = firmware_hop_controller(spec, quantise_sensors=quantise_sensors, emit_phase=True)
    rig = hopping_rig(p, body, hop, Tc, st)
    return rig_rollout(rig, ctrl, n_periods, body, Tc, sensor=touchdown_switch(hop, shape))


def quantise_inputs(spec: HopSpec, z, p1, p2):
    """SI readings as the firmware's Q inputs (clamped, truncated as ``_IQN``)."""
    s = spec.ctrl
    return (fw.to_q_input(z, s.q["z"], *s.inputs["z"]),
            fw.to_q_input(p1, s.q["p"], *s.inputs["p"]),
            fw.to_q_input(p2, s.q["p"], *s.inputs["p"]))  # fmt: skip


__all__ = [
    "HOP_HEADER_NAME",
    "HOP_JSON_NAME",
    "HopConstants",
    "HopSpec",
    "cosimulate_hop",
    "firmware_hop_controller",
    "fixed_hop_controller",
    "flight_scenario",
    "hop_header",
    "hop_json",
    "hop_spec",
    "export_command",
    "load_hop",
    "quantise_inputs",
    "run_fixed_hop_controller",
    "whole_periods",
]
