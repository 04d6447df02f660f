"""The discrete energy-PD controller (paper eq. 9-16, MODEL.md), as an ``(init, step)`` pair.

The set-point quantity is the chambers' "gas internal energy" from GAUGE pressure, as the DSP
computes it from the PSE520 readings:

    E1 = p1 A (s - z + z10) / (k - 1)        E2 = p2 A (z + z20) / (k - 1)
    u_i = u_0 + K_pi dE_i + K_di (dE_i - dE_i,prev) / T_c,   dE_i = E_id - E_i

with ``E_id`` the same expression at ``(z_d, p_id)`` plus the offset ``dE_i`` (eq. 16). The
paper writes ``u_i = PD_i``; with its gains only ``u_0 + PD_i`` works (zero error leaves the valve
at its null). The derivative is the backward difference over one period, 0 at the first sample.
The output is saturated to 0..10 V, as on the rig's DAC.

The law's pieces (:func:`chamber_energies`, :func:`setpoint_energies`, :func:`energy_errors`,
:func:`pd_command`) are plain arithmetic, and :func:`energy_pd` takes an array namespace, so
the smoothed loop of the cross-check (:mod:`tune.smooth`) runs the same controller on CasADi
symbols.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from .params import Gains, Params, Scenario
from .valve import saturate
from .xp import JNP


def chamber_energies(
    z: jnp.ndarray, p1: jnp.ndarray, p2: jnp.ndarray, p: Params
) -> tuple[jnp.ndarray, jnp.ndarray]:
    """``(E1, E2)`` [J] of eq. 9 at position ``z`` [m] and GAUGE pressures ``p1 p2`` [Pa]
    (arithmetic only: any backend)."""
    return (
        p1 * p.A * (p.s - z + p.z10) / (p.k - 1.0),
        p2 * p.A * (z + p.z20) / (p.k - 1.0),
    )


def setpoint_energies(p: Params, g: Gains, sc: Scenario) -> tuple[jnp.ndarray, jnp.ndarray]:
    """``(E1d, E2d)`` [J]: eq. 10 at the scenario's set points plus the offsets (eq. 16)."""
    E1d, E2d = chamber_energies(sc.zd, sc.p1d, sc.p2d, p)
    return E1d + g.dE1, E2d + g.dE2


def energy_errors(
    E_d: tuple[jnp.ndarray, jnp.ndarray],
    z: jnp.ndarray,
    p1: jnp.ndarray,
    p2: jnp.ndarray,
    p: Params,
) -> tuple[jnp.ndarray, jnp.ndarray]:
    """``(E1d - E1, E2d - E2)`` [J]: the errors the PD law acts on, for the set-point energies
    ``E_d`` (:func:`setpoint_energies`) at position ``z`` [m] and GAUGE ``p1 p2`` [Pa]."""
    E1, E2 = chamber_energies(z, p1, p2, p)
    return E_d[0] - E1, E_d[1] - E2


def pd_command(
    e: jnp.ndarray, de: jnp.ndarray, Kp: jnp.ndarray, Kd: jnp.ndarray, p: Params
) -> jnp.ndarray:
    """Unsaturated command [V] ``u_0 + K_p e + K_d de`` (eq. 11-13 with MODEL.md's ``u_0``) for
    the energy error ``e`` [J] and its rate ``de`` [J/s], the backward difference over one
    period (0 at the first sample)."""
    return p.u0 + Kp * e + Kd * de


class ControllerState(NamedTuple):
    """Memory of the PD law: the previous period's energy errors."""

    e1: jnp.ndarray  # previous dE_1 [J]
    e2: jnp.ndarray  # previous dE_2 [J]
    started: jnp.ndarray  # bool: a previous sample exists


class Controller(NamedTuple):
    """``init() -> state``; ``step(state, z, p1, p2) -> ((u1, u2), state)`` with the measured
    position [m] and gauge pressures [Pa], once per period ``Tc``; commands in V."""

    init: Callable[[], ControllerState]
    step: Callable[..., tuple[tuple[jnp.ndarray, jnp.ndarray], ControllerState]]


def energy_pd(p: Params, g: Gains, sc: Scenario, *, xp=JNP, saturated: bool = True) -> Controller:
    """The paper's controller for plant ``p``, gains ``g`` and set points ``sc``.

    ``xp``: the array namespace its step runs on (:mod:`pneuleg_jax.xp`; the smoothed loop of
    the cross-check steps it on CasADi symbols, with a state it builds itself: ``init`` is
    ``jax.numpy``'s). ``saturated=False``: the commands before the DAC's clip (that loop's
    saturation penalty needs them; the rig's valve amplifier clips them anyway,
    :func:`pneuleg_jax.plant.period`)."""
    E1d, E2d = setpoint_energies(p, g, sc)

    def init() -> ControllerState:
        zero = jnp.zeros_like(jnp.asarray(E1d))
        return ControllerState(zero, zero, jnp.zeros(zero.shape, bool))

    def step(state: ControllerState, z, p1, p2):
        e1, e2 = energy_errors((E1d, E2d), z, p1, p2, p)
        de1 = xp.where(state.started, (e1 - state.e1) / g.Tc, 0.0)
        de2 = xp.where(state.started, (e2 - state.e2) / g.Tc, 0.0)
        u1 = pd_command(e1, de1, g.Kp1, g.Kd1, p)
        u2 = pd_command(e2, de2, g.Kp2, g.Kd2, p)
        if saturated:
            u1, u2 = saturate(u1, xp), saturate(u2, xp)
        started = jnp.ones_like(state.started) if xp is JNP else True
        return (u1, u2), ControllerState(e1, e2, started)

    return Controller(init, step)


@jax.jit
def run_controller(
    p: Params, g: Gains, sc: Scenario, z: jnp.ndarray, p1: jnp.ndarray, p2: jnp.ndarray
) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Commands ``(u1, u2)`` [V] the controller gives for measured traces ``z`` [m] and gauge
    ``p1 p2`` [Pa] (1-D, one sample per period): the reference for the firmware's C version."""
    ctrl = energy_pd(p, g, sc)

    def body(state, meas):
        u, state = ctrl.step(state, *meas)
        return state, u

    _, (u1, u2) = jax.lax.scan(body, ctrl.init(), (z, p1, p2))
    return u1, u2
