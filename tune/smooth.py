"""A smoothed plant and closed loop for the solver cross-check: the exact model's equations,
evaluated by JAX and by CasADi.

Only for the cross-check: IPOPT needs a differentiable problem, and the exact plant's stick-slip
events (located inside a step, with mode switches) are not something CasADi can take. Every
other equation is the exact model's own function, called with an array namespace ``xp``
(:mod:`pneuleg_jax.xp`: ``jax.numpy`` for optax, CasADi symbols for IPOPT): the chambers
(:mod:`pneuleg_jax.chamber`, eq. 3, 5), the valves and their flow in the form the exact model is
run with (:mod:`pneuleg_jax.valve`, :mod:`pneuleg_jax.flow`, ``Smoothing.flow`` and ``pr_lam``
as in :class:`pneuleg_jax.Settings`), the applied force (:mod:`pneuleg_jax.mechanics`) and the
energy-PD law with its clip (:mod:`pneuleg_jax.controller`, eq. 9-16). The closed loop is the
exact one's too: one period is :func:`pneuleg_jax.loop.body` (sample, command, hold) with the
smoothed rig and :func:`~pneuleg_jax.controller.energy_pd` on ``xp``.

What differs, and only here:
- friction ``F_f = F_c tanh(v / v_eps) + B_v v``: below ``|v| ~ v_eps`` a stiff viscous
  region of slope ``F_c / v_eps`` stands in for stiction. It lets the piston creep whenever
  ``F_app != 0``; its effect is measured (:func:`tune.crosscheck.smoothing_effect`). ``v_eps``
  is bounded below by RK4's stability: ``h (F_c / v_eps + B_v) / m < 2.78`` with ``h = Tc/n_sub``.
- end stops as stiff springs ``k_stop`` [N/m] acting past ``z = 0`` and ``z = s``.
- the integrator: ``n_sub`` classical RK4 steps per controller period (the exact plant's ETDRK4
  with event location is not smooth in the state).
State: ``(z, v, p1, p2, xv1, xv2)``, absolute pressures; the loop's carry adds the previous
energy errors ``(e1, e2)`` [J] of the PD derivative.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pneuleg_jax import Gains, Params, Scenario, Settings, chamber, loop, mechanics, valve
from pneuleg_jax.constants import P_ATM
from pneuleg_jax.controller import ControllerState, energy_pd, setpoint_energies
from pneuleg_jax.controller import energy_errors as _energy_errors
from pneuleg_jax.flow import flow_law
from pneuleg_jax.settings import DEFAULT_SETTINGS
from pneuleg_jax.xp import JNP

from .objective import Weights, constraint_mm, direction, period_weights, scales, stage_parts


class Smoothing(NamedTuple):
    """The smoothed plant's own choices (friction, stops, integrator) and the flow form."""

    v_eps: float = 3e-3  # velocity scale of the tanh friction [m/s]
    k_stop: float = 1e6  # end-stop spring stiffness [N/m]
    n_sub: int = DEFAULT_SETTINGS.n_sub  # RK4 substeps per controller period (as Settings)
    pr_lam: float = DEFAULT_SETTINGS.pr_lam  # laminar limit of the flow form (as Settings)
    flow: str = DEFAULT_SETTINGS.flow  # flow form (as Settings)


def for_settings(st: Settings, **kw) -> Smoothing:
    """The smoothing that runs the exact model's flow form, laminar limit and substep count
    (``st``); ``kw`` sets the friction and stop parameters."""
    return Smoothing(n_sub=st.n_sub, pr_lam=st.pr_lam, flow=st.flow, **kw)


def rhs(x, u1, u2, p: Params, sm: Smoothing, xp=JNP):
    """Time derivative of ``x = (z, v, p1, p2, xv1, xv2)`` (absolute pressures) with the
    saturated commands ``u1 u2`` [V] held; any backend ``xp``."""
    z, v, p1, p2, xv1, xv2 = x
    law = flow_law(p, sm.flow, sm.pr_lam, xp)
    V1, V2 = chamber.volumes(z, p)
    sT1 = chamber.sqrt_temperature(p1, p, xp)
    sT2 = chamber.sqrt_temperature(p2, p, xp)
    qi1, qo1 = valve.port_flows(xv1, p1, sT1, p, law, sm.flow, xp)
    qi2, qo2 = valve.port_flows(xv2, p2, sT2, p, law, sm.flow, xp)
    qo1 = qo1 + chamber.leak_flow(p1, p.G1)
    qo2 = qo2 + chamber.leak_flow(p2, p.G2)
    dp1 = chamber.pressure_rate(p1, V1, -p.A * v, qi1, qo1, sT1, p)
    dp2 = chamber.pressure_rate(p2, V2, p.A * v, qi2, qo2, sT2, p)
    # The smoothed friction and stops (module docstring): the one law that is not the exact one.
    F_f = p.Fc * xp.tanh(v / sm.v_eps) + p.Bv * v
    F_stop = sm.k_stop * (xp.maximum(-z, 0.0) - xp.maximum(z - p.s, 0.0))
    acc = (mechanics.applied_force(p1, p2, p) - F_f + F_stop) / p.m
    return (v, acc, dp1, dp2, valve.spool_rate(xv1, u1, p), valve.spool_rate(xv2, u2, p))


def _rk4(x, u1, u2, h, p, sm, xp):
    def f(y):
        return rhs(y, u1, u2, p, sm, xp)

    def axpy(a, dx, y):
        return tuple(yi + a * di for yi, di in zip(y, dx, strict=True))

    k1 = f(x)
    k2 = f(axpy(0.5 * h, k1, x))
    k3 = f(axpy(0.5 * h, k2, x))
    k4 = f(axpy(h, k3, x))
    return tuple(
        xi + h / 6.0 * (a + 2.0 * b + 2.0 * c + e)
        for xi, a, b, c, e in zip(x, k1, k2, k3, k4, strict=True)
    )


def energy_errors(z, p1_abs, p2_abs, p: Params, g: Gains, sc: Scenario):
    """``(e1, e2)`` [J]: ``E_id - E_i`` of eq. 9-16 (gauge pressures in the energies)."""
    return _energy_errors(setpoint_energies(p, g, sc), z, p1_abs - P_ATM, p2_abs - P_ATM, p)


def _rig_period(p: Params, g: Gains, sm: Smoothing, xp):
    """The smoothed rig's period: the commands clipped (the valve amplifier, as in
    :func:`pneuleg_jax.plant.period`) and held for ``n_sub`` RK4 steps of ``Tc / n_sub``."""
    h = g.Tc / sm.n_sub

    def period(x, u1, u2):
        u1, u2 = valve.saturate(u1, xp), valve.saturate(u2, xp)
        for _ in range(sm.n_sub):
            x = _rk4(x, u1, u2, h, p, sm, xp)
        return x

    return period


def observe(x) -> tuple:
    """What the rig's ideal sensors read of the smoothed state: ``(z [m], p1, p2 gauge [Pa])``."""
    return x[0], x[2] - P_ATM, x[3] - P_ATM


def period(carry, wts, p: Params, g: Gains, sc: Scenario, sm: Smoothing, w: Weights, xp=JNP):
    """One controller period of the smoothed closed loop: the loop's own body
    (:func:`pneuleg_jax.loop.body`) with the smoothed rig and the energy-PD controller
    (:func:`pneuleg_jax.controller.energy_pd` on ``xp``, its commands taken before the clip for
    the saturation penalty), plus the period's objective terms.

    ``carry = (z, v, p1, p2, xv1, xv2, e1_prev, e2_prev)``; ``wts`` the period's 4 objective
    weights (:func:`tune.objective.period_weights`). Returns ``(carry', (cost_n, c_n, z_n))``:
    the weighted stage cost, the constraint row [mm] and the position of the state at the
    period's end."""
    # The previous errors start equal to the first ones (initial_carry): the rate is 0 there, so
    # the controller's memory always counts as started.
    state = ControllerState(carry[6], carry[7], True)
    ctrl = energy_pd(p, g, sc, xp=xp, saturated=False)
    body = loop.body(_rig_period(p, g, sm, xp), observe, ctrl, record=lambda y, u, m: u)
    (x, state, _), (u1raw, u2raw) = body((tuple(carry[:6]), state, ()), None)
    dz, dp = scales(sc)
    parts = stage_parts(x[0], x[2] - P_ATM, x[3] - P_ATM, u1raw, u2raw, sc, w, dz, dp, xp)
    cost = wts[0] * parts[0] + wts[1] * parts[1] + wts[2] * parts[2] + wts[3] * parts[3]
    c = constraint_mm(x[0], sc, direction(sc))
    return (*x, state.e1, state.e2), (cost, c, x[0])


def initial_carry(p: Params, g: Gains, sc: Scenario):
    """At rest at ``z0`` with ``p10 p20``, spools at null; the previous energy errors equal the
    first ones, so the PD derivative is 0 at the first sample (as in the controller)."""
    p1 = sc.p10 + P_ATM
    p2 = sc.p20 + P_ATM
    e1, e2 = energy_errors(sc.z0, p1, p2, p, g, sc)
    return (sc.z0, 0.0, p1, p2, 0.0, 0.0, e1, e2)


def rollout_jax(p: Params, g: Gains, sc: Scenario, n: int, sm: Smoothing, w: Weights):
    """The smoothed closed loop in JAX (``lax.scan``): ``(J, c [mm] (n,), z [m] (n,))``."""
    wts = jnp.asarray(period_weights(n, float(g.Tc), w).T)
    carry0 = tuple(jnp.asarray(v, dtype=float) for v in initial_carry(p, g, sc))

    def body(carry, wt):
        return period(carry, wt, p, g, sc, sm, w, JNP)

    _, (cost, c, z) = jax.lax.scan(jax.checkpoint(body), carry0, wts)
    return jnp.sum(cost), c, z


def smoothed_states(p: Params, g: Gains, sc: Scenario, n: int, sm: Smoothing) -> np.ndarray:
    """``(n + 1, 6)`` states of the smoothed loop (absolute pressures), for plots and checks."""
    w = Weights()
    wts = jnp.asarray(period_weights(n, float(g.Tc), w).T)
    carry0 = tuple(jnp.asarray(v, dtype=float) for v in initial_carry(p, g, sc))

    def body(carry, wt):
        new, _ = period(carry, wt, p, g, sc, sm, w, JNP)
        return new, jnp.stack(new[:6])

    _, rows = jax.lax.scan(body, carry0, wts)
    return np.vstack([np.asarray(jnp.stack(carry0[:6]))[None], np.asarray(rows)])
