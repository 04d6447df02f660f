"""The hop controller and the touchdown switch (HOPPING.md), as a :class:`loop.Sensor` and a
:class:`controller.Controller` for :func:`pneuleg_jax.loop.run`.

**The switch** (:func:`touchdown_switch`) sits between the hopping rig and the controller: it
reads the rig's ideal observation ``(z, p1, p2, h_f)`` (position [m], GAUGE pressures [Pa],
foot height [m]) and hands the controller ``(z, p1, p2, switch)``. The switch turns on when
``h_f <= h_on`` and off again only above ``h_on + h_hys`` (its state carries the hysteresis);
the DSP sees it ``n_d`` periods late (a shift register in the sensor state, filled with "off"
at release). ``switch`` is a bool array.

**The controller** (:func:`hop_controller`), every ``T_c``, from ``(z, p1, p2, switch)`` only:

- FLIGHT (phase 0): MODEL.md's energy-PD (:func:`pneuleg_jax.controller.energy_pd`, the law
  itself, not a copy) aimed at the flight set points ``(z_f, p1f, p2f)``; its derivative memory
  restarts on entry (the first FLIGHT sample has no derivative term). Leaves for COMPRESSION at
  the first sample with the switch on, once ``t_flight_min`` of flight has passed. The run
  starts in FLIGHT at release (the minimum flight counts from ``t = 0``).
- COMPRESSION (phase 1): both valves at the null ``u_0``.
- THRUST (phase 2): begins at the first sample with ``z`` falling (``z < z_prev``, the sample
  before; trigger ``max_compression``), or ``t_d`` after the switch (trigger ``delay``);
  commands ``u1 = u_0 + 5 a_T``, ``u2 = u_0 - 5 a_T`` for ``T_T``, then the null; ends, and
  FLIGHT begins, at the first sample with the switch off at least ``t_thrust_min`` after THRUST
  began. All commands are saturated to 0..10 V.

Choices where HOPPING.md is silent (each documented here, once):

- Transitions are evaluated in order FLIGHT -> COMPRESSION -> THRUST -> FLIGHT within one
  sample, so ``t_d = 0`` starts the thrust at the very sample the switch is seen, and the
  maximum-compression trigger may fire at that sample too (``z`` compared with the previous
  sample, whatever the phase then).
- The switch going off in COMPRESSION (lift-off before any thrust) returns to FLIGHT: a lost
  hop rather than a controller stuck at the null.
- Minimum times are whole periods, ``round(t / T_c)`` (``k >= n`` periods since entry); they are
  discrete decisions with no gradient to carry.
- **Holding the flight time** (``t_air > 0``; HOPPING.md's thrust is fixed). A fixed thrust
  does not hold the apex when the supply or the friction differ from the tuned plant (+-20 %
  on ``Fc Fs Bv ps`` moves it from 124 to 304 mm for a 200 mm hop), and the DSP sees the hop's
  height only through the switch: the flight time, ``k`` FLIGHT periods from the switch seen
  off to seen on (both ``n_d`` late, so the delay cancels). At each FLIGHT -> COMPRESSION from
  hop :data:`AIR_FROM_HOP` on, a count more than :data:`AIR_DEAD` periods from ``t_air / T_c``
  makes the coming thrust ``length - k_air (k - t_air / T_c)`` periods long, within ``0 ..
  T_T_max / T_c``; it starts at ``T_T / T_c``. The length is a number of periods with a
  fraction: the period that holds its end carries the fraction as a proportionally scaled
  command (a command value, which the DSP can give; the switching times stay whole periods),
  because whole periods alone move the apex in steps of about 5 mm and the rule dithers
  between them (measured). On the DSP (``whole_periods``) the length is held in units of 2^-16
  periods (``k_air`` rounded to them, :data:`AIR_Q`), so the float controller and the
  firmware's integers agree exactly. The flight count is a whole number: the rule carries no
  gradient of the plant, only of ``t_air`` and ``k_air``.

**Whole periods and continuity** (HOPPING.md, "On the DSP the switching times are whole
periods"). The thrust is a window ``[w0, w0 + T_T / T_c)`` in periods from the THRUST entry
sample; the sample ``j`` periods into THRUST commands ``u_0 +- 5 a_T f_j`` with ``f_j`` the
overlap of ``[j, j + 1)`` with the window (0..1). The spool input integral is then exactly
``5 a_T T_T``: the period holding the end carries the fraction of the period as a proportionally
scaled deviation, continuous in ``T_T``; for the ``delay`` trigger the window starts at
``t_d / T_c`` periods after the switch (``w0`` its fraction), continuous in ``t_d``. With
``whole_periods=True`` (what the DSP, the firmware and the reported numbers use) ``T_T / T_c``
and ``t_d / T_c`` are rounded to whole periods first, and every ``f_j`` is 0 or 1 (but for the
last of a held flight time's thrust, above); where they already are whole the two agree
exactly. The ``max_compression`` start is a sample of the
measured ``z`` (a discrete event: no continuity in any tunable).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from .controller import Controller, energy_pd
from .hop_params import TRIGGERS, Hop, HopShape
from .loop import Sensor
from .params import Gains, Params, Scenario
from .valve import saturate

FLIGHT, COMPRESSION, THRUST = 0, 1, 2
"""The ``phase`` values of :class:`HopState`."""

THRUST_SPAN_V = 5.0
"""The thrust command's deviation from the null at ``a_T = 1`` [V] (HOPPING.md)."""

_K_MAX = 2**30  # period counters saturate here (no int32 overflow on long runs)


# --- the touchdown switch ---------------------------------------------------------------------
class SwitchState(NamedTuple):
    """The switch's own state (hysteresis) and the DSP's view of it, ``n_d`` samples behind."""

    on: jnp.ndarray  # bool: the switch's output now
    queue: jnp.ndarray  # bool[n_d]: the last n_d outputs, oldest first


def switch_output(h_f, on_prev, hop: Hop) -> jnp.ndarray:
    """The switch's output (bool) at foot height ``h_f`` [m] after output ``on_prev``: on at or
    below ``h_on``; once on, stays on up to ``h_on + h_hys``."""
    return (h_f <= hop.h_on) | (jnp.asarray(on_prev, bool) & (h_f <= hop.h_on + hop.h_hys))


def touchdown_switch(hop: Hop, shape: HopShape) -> Sensor:
    """The E2K-X8ME1 as the DSP sees it (module docstring): reads ``(z, p1, p2, h_f)``, gives
    ``(z, p1, p2, switch)`` with ``switch`` a bool, the output ``shape.n_d`` samples ago (off
    before the first ``n_d`` samples)."""
    n_d = int(shape.n_d)
    if n_d < 0:
        raise ValueError(f"n_d = {n_d}: must be a whole number of periods >= 0")

    def init() -> SwitchState:
        return SwitchState(jnp.zeros((), bool), jnp.zeros((n_d,), bool))

    def read(s: SwitchState, observed: tuple, x: Any) -> tuple[tuple, SwitchState]:
        z, p1, p2, h_f = observed
        on = switch_output(h_f, s.on, hop)
        if n_d == 0:
            return (z, p1, p2, on), SwitchState(on, s.queue)
        seen = s.queue[..., 0]
        queue = jnp.concatenate([s.queue[..., 1:], on[..., None]], axis=-1)
        return (z, p1, p2, seen), SwitchState(on, queue)

    return Sensor(init, read)


# --- the state machine ------------------------------------------------------------------------
class HopState(NamedTuple):
    """The hop controller's memory."""

    phase: jnp.ndarray  # int32: FLIGHT, COMPRESSION or THRUST
    k: jnp.ndarray  # int32: periods since the current phase began (0 at its first sample)
    w0: jnp.ndarray  # THRUST: the window's start after the THRUST entry sample [periods], 0..1
    z_prev: jnp.ndarray  # the previous sample's z (maximum-compression trigger)
    flight: Any  # the flight law's state
    length: jnp.ndarray  # the coming thrust's length [periods] (adjusted when t_air > 0)
    thrusts: jnp.ndarray  # int32: THRUSTs ended so far, counted up to AIR_FROM_HOP


class Timing(NamedTuple):
    """The state machine's times in periods (floats; see :func:`timing`)."""

    n_flight_min: Any  # minimum flight [whole periods]
    n_thrust_min: Any  # minimum THRUST [whole periods]
    delay: Any  # thrust start after the switch [periods] (trigger "delay")
    length: Any  # thrust length T_T / T_c [periods], the first hop's
    n_air: Any = 0.0  # flight time to hold t_air / T_c [periods]; 0: the length stays
    k_air: Any = 0.0  # length change per period of flight-time error [periods/period]
    length_max: Any = math.inf  # longest adjusted thrust T_T_max / T_c [periods]


AIR_Q = 16
"""The flight-time regulator's resolution on the DSP: thrust lengths in units of 2^-16
periods, ``k_air`` rounded to a multiple of 2^-16 (:func:`timing` with ``whole_periods``), so
that the regulator's arithmetic is exact in float64 and equal to the firmware's integers."""

AIR_FROM_HOP = 2
"""The first hop whose flight sets the thrust: the first hop climbs from the drop at ``h0``,
its flight says nothing about the thrust (measured: acting on it overshoots the tuned plant's
second and third hops by 20 to 40 mm)."""

AIR_DEAD = 2
"""Flight counts within this many periods of ``t_air / T_c`` leave the thrust as it is: the
count's own jitter on the tuned plant with a fixed thrust (the 200 mm hop of ``pneuleg tune
--hop``: 386 to 389 periods over hops 2..7; with 1 the rule chases that jitter and the tuned
plant's hops move by up to 3 mm, measured)."""


def whole(x):
    """``x`` rounded to the nearest whole number (halves up), as the firmware export rounds."""
    return jnp.floor(jnp.asarray(x) + 0.5)


def timing(hop: Hop, Tc, whole_periods: bool) -> Timing:
    """:class:`Timing` of ``hop`` at period ``Tc`` [s]; ``whole_periods`` rounds the thrust's
    start and length as the DSP does (the minimum times always are whole)."""
    delay, length = jnp.asarray(hop.t_d) / Tc, jnp.asarray(hop.T_T) / Tc
    n_air, length_max = jnp.asarray(hop.t_air) / Tc, jnp.asarray(hop.T_T_max) / Tc
    k_air = jnp.asarray(hop.k_air)
    if whole_periods:
        delay, length, n_air, length_max = (whole(x) for x in (delay, length, n_air, length_max))
        k_air = whole(k_air * 2.0**AIR_Q) / 2.0**AIR_Q
    return Timing(whole(hop.t_flight_min / Tc), whole(hop.t_thrust_min / Tc), delay, length,
                  n_air, k_air, length_max)  # fmt: skip


def machine(
    flight: Controller,
    null: Callable[[], tuple],
    thrust: Callable[[Any], tuple],
    tm: Timing,
    trigger: str,
    emit_phase: bool = False,
) -> Controller:
    """The FLIGHT / COMPRESSION / THRUST state machine around any flight law (the float
    energy-PD here, the firmware's fixed-point one in :mod:`pneuleg.hop_firmware`): ``null()``
    gives the COMPRESSION command, ``thrust(f)`` the THRUST command for the window fraction
    ``f`` (0..1) of the sample's period. ``step(c, z, p1, p2, switch) -> ((u1, u2), c)``, or
    ``((u1, u2, phase), c)`` with ``emit_phase``."""
    if trigger not in TRIGGERS:
        raise ValueError(f"trigger = {trigger!r}: must be one of {', '.join(TRIGGERS)}")

    def init() -> HopState:
        return HopState(
            jnp.asarray(FLIGHT, jnp.int32),
            jnp.zeros((), jnp.int32),
            jnp.zeros(()),
            jnp.full((), -jnp.inf),
            flight.init(),
            jnp.asarray(tm.length, jnp.result_type(float)),
            jnp.zeros((), jnp.int32),
        )

    def step(c: HopState, z, p1, p2, switch):
        sw = jnp.asarray(switch) > 0.5
        ph, k = c.phase, c.k
        # FLIGHT -> COMPRESSION: the switch on, after the minimum flight
        go = (ph == FLIGHT) & sw & (k >= tm.n_flight_min)
        # the flight just ended (k periods, switch seen off to seen on) sets the next thrust
        err = k.astype(c.length.dtype) - tm.n_air
        adjusted = jnp.clip(c.length - tm.k_air * err, 0.0, tm.length_max)
        held = (tm.n_air > 0) & (c.thrusts >= AIR_FROM_HOP) & (jnp.abs(err) > AIR_DEAD)
        length = jnp.where(go & held, adjusted, c.length)
        ph, k = jnp.where(go, COMPRESSION, ph), jnp.where(go, 0, k)
        # COMPRESSION -> THRUST (trigger), or back to FLIGHT if the switch went off
        if trigger == "max_compression":
            fire, w0 = z < c.z_prev, jnp.zeros_like(c.w0)
        else:
            fire, w0 = k + 1 > tm.delay, tm.delay - k
        in_c = ph == COMPRESSION
        go, lost = in_c & sw & fire, in_c & ~sw
        w0 = jnp.where(go, w0, c.w0)
        ph = jnp.where(go, THRUST, jnp.where(lost, FLIGHT, ph))
        k = jnp.where(go | lost, 0, k)
        # THRUST -> FLIGHT: the switch off, after the minimum thrust time
        go = (ph == THRUST) & ~sw & (k >= tm.n_thrust_min)
        ph, k = jnp.where(go, FLIGHT, ph), jnp.where(go, 0, k)
        thrusts = jnp.minimum(c.thrusts + go, AIR_FROM_HOP)
        # the commands of the phase the sample ends in
        entered = (ph == FLIGHT) & (c.phase != FLIGHT)
        fs = jax.tree.map(lambda a, b: jnp.where(entered, a, b), flight.init(), c.flight)
        u_f, fs_next = flight.step(fs, z, p1, p2)
        kf = k.astype(jnp.result_type(float))
        f = jnp.clip(jnp.minimum(kf + 1.0, w0 + length) - jnp.maximum(kf, w0), 0.0, 1.0)
        u_t, u_n = thrust(f), null()
        u = tuple(
            jnp.where(ph == FLIGHT, a, jnp.where(ph == THRUST, b, n))
            for a, b, n in zip(u_f, u_t, u_n, strict=True)
        )
        fs = jax.tree.map(lambda a, b: jnp.where(ph == FLIGHT, a, b), fs_next, fs)
        state = HopState(ph.astype(jnp.int32), jnp.minimum(k + 1, _K_MAX).astype(jnp.int32), w0,
                         jnp.asarray(z, c.z_prev.dtype), fs, length,
                         thrusts.astype(jnp.int32))  # fmt: skip
        return ((*u, ph) if emit_phase else u), state

    return Controller(init, step)  # type: ignore[arg-type]


def flight_setpoints(p: Params, hop: Hop) -> Scenario:
    """The flight set points as a :class:`Scenario` for the energy-PD (``zd, p1d, p2d``);
    ``p2f = nan`` means the flight equilibrium ``p1f + F_c / A`` (HOPPING.md)."""
    p2f = jnp.asarray(hop.p2f)
    p2f = jnp.where(jnp.isnan(p2f), hop.p1f + p.Fc / p.A, p2f)
    return Scenario(zd=hop.z_f, p1d=hop.p1f, p2d=p2f)  # type: ignore[arg-type]


def hop_controller(
    p: Params,
    g: Gains,
    hop: Hop,
    shape: HopShape,
    *,
    whole_periods: bool = False,
    emit_phase: bool = False,
) -> Controller:
    """The hop controller of HOPPING.md (module docstring) for plant ``p``, gains ``g`` (the
    flight law's, and ``T_c``), the hop's tunables ``hop`` and its shape; ``step(c, z, p1, p2,
    switch) -> ((u1, u2), c)`` [V], ``c.phase`` the phase the sample ended in. ``whole_periods``
    (static): the DSP's whole-period thrust (reports, firmware) instead of the continuous one
    (gradients). ``emit_phase``: ``step`` gives ``((u1, u2, phase), c)`` (a rig that records the
    phase takes it as a third command)."""
    flight = energy_pd(p, g, flight_setpoints(p, hop))
    span = THRUST_SPAN_V * jnp.asarray(hop.a_T)

    def null():
        u0 = saturate(jnp.asarray(p.u0, float))
        return u0, u0

    def thrust(f):
        return saturate(p.u0 + span * f), saturate(p.u0 - span * f)

    tm = timing(hop, g.Tc, whole_periods)
    return machine(flight, null, thrust, tm, shape.trigger, emit_phase)


@partial(jax.jit, static_argnames=("shape", "whole_periods"))
def run_hop_controller(
    p: Params,
    g: Gains,
    hop: Hop,
    shape: HopShape,
    z: jnp.ndarray,
    p1: jnp.ndarray,
    p2: jnp.ndarray,
    switch: jnp.ndarray,
    whole_periods: bool = False,
) -> tuple[jnp.ndarray, jnp.ndarray, jnp.ndarray]:
    """``(u1, u2, phase)`` the hop controller gives for measured traces (1-D, one sample per
    period): ``z`` [m], gauge ``p1 p2`` [Pa] and the switch as the DSP sees it (already
    delayed): the reference for the firmware's C version (which uses ``whole_periods=True``)."""
    ctrl = hop_controller(p, g, hop, shape, whole_periods=whole_periods, emit_phase=True)

    def body(c, meas):
        u, c = ctrl.step(c, *meas)
        return c, u

    _, (u1, u2, phase) = jax.lax.scan(body, ctrl.init(), (z, p1, p2, switch))
    return u1, u2, phase


__all__ = [
    "COMPRESSION",
    "FLIGHT",
    "THRUST",
    "AIR_DEAD",
    "AIR_FROM_HOP",
    "AIR_Q",
    "THRUST_SPAN_V",
    "HopState",
    "SwitchState",
    "Timing",
    "flight_setpoints",
    "hop_controller",
    "machine",
    "run_hop_controller",
    "switch_output",
    "timing",
    "touchdown_switch",
    "whole",
]
