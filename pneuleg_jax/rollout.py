"""Rollouts: the closed loop (plant + energy-PD controller) and the open loop (plant driven by
recorded voltages, :data:`pneuleg_jax.loop.REPLAY`), each :func:`pneuleg_jax.loop.run`, one
``lax.scan`` over controller periods.

Both are pure functions of pytrees of numbers, so ``jax.jit``, ``jax.vmap`` and ``jax.grad`` go
through them with respect to every parameter and gain; only the period count and the
:class:`Settings` are static. How reverse mode gets through a period is ``Settings.ad``'s choice:
by default (``"jacobian"``) each period's derivative is its forward-mode Jacobian, so reverse
mode stores per period the state and that 6 x 33 Jacobian (about 1.6 kB in float64: a 5 s log
of 5000 periods keeps about 8 MB) and never walks back through the substeps; the scan body is
not checkpointed. With ``ad="native"`` JAX differentiates the substeps, and ``Settings.checkpoint``
(default on) then wraps the body in ``jax.checkpoint``, so only one plant state per period is
stored and the substeps are recomputed.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp

from . import loop, plant, valve
from .controller import energy_pd
from .flow import flow_law
from .params import Gains, Params, Scenario
from .settings import DEFAULT_SETTINGS, Settings


class Trajectory(NamedTuple):
    """Samples at the start of each period ``t_n = n Tc``, n = 0..N (the last one is the final
    state). ``u1 u2`` [V] are the commands held over the period that starts there (for the last
    row: what the controller commands there, or the log's last voltages)."""

    t: jnp.ndarray  # [s]
    z: jnp.ndarray  # [m]
    v: jnp.ndarray  # [m/s]
    p1: jnp.ndarray  # gauge [Pa]
    p2: jnp.ndarray  # gauge [Pa]
    xv1: jnp.ndarray  # [m]
    xv2: jnp.ndarray  # [m]
    u1: jnp.ndarray  # [V]
    u2: jnp.ndarray  # [V]
    stuck: jnp.ndarray  # bool


def row(y: plant.PlantState, u1, u2) -> tuple:
    """A :class:`Trajectory` row but ``t``: the state ``y`` (gauge pressures), the commands held
    from there, the friction mode."""
    x = y.x
    return (x.z, x.v, plant.gauge(x.p1), plant.gauge(x.p2), x.xv1, x.xv2, u1, u2, y.stuck)


def _checkpointed(st: Settings) -> bool:
    return st.checkpoint and st.ad == "native"


@partial(jax.jit, static_argnames=("n_periods", "st"))
def closed_loop(
    p: Params,
    g: Gains,
    sc: Scenario,
    n_periods: int,
    st: Settings = DEFAULT_SETTINGS,
) -> Trajectory:
    """The paper's loop for ``n_periods`` periods of ``g.Tc``: at each period's start the
    controller samples the true ``z`` and gauge pressures, and its commands are held for the
    period (:func:`pneuleg_jax.loop.run` with the clamped rig and ideal sensors). Start: at rest
    at ``sc.z0`` with ``sc.p10 sc.p20``, valves at null."""
    zero = jnp.zeros_like(jnp.asarray(sc.z0, dtype=jnp.result_type(float)))
    y0 = plant.initial_state(sc.z0, sc.p10, sc.p20, zero, zero, p)
    res = loop.run(
        plant.clamped_rig(y0, g.Tc, p, st),
        energy_pd(p, g, sc),
        n_periods,
        record=lambda y, u, _: row(y, *u),
        checkpoint=_checkpointed(st),
    )
    return Trajectory(jnp.arange(n_periods + 1) * g.Tc, *res.rows)


@partial(jax.jit, static_argnames=("st",))
def open_loop(
    p: Params,
    u1: jnp.ndarray,
    u2: jnp.ndarray,
    Tc: jnp.ndarray,
    z0: jnp.ndarray,
    p10: jnp.ndarray,
    p20: jnp.ndarray,
    st: Settings = DEFAULT_SETTINGS,
    xv10: jnp.ndarray | None = None,
    xv20: jnp.ndarray | None = None,
) -> Trajectory:
    """The plant driven by recorded commands ``u1 u2`` [V] (shape ``(N+1,)``, one per log row,
    each held for ``Tc`` [s]; the last row's only labels the final sample). Starts at rest at
    ``z0`` [m] with gauge ``p10 p20`` [Pa] and the spools at rest for the first voltages (CONTRACT),
    or at ``xv10 xv20`` [m] where given (e.g. a segment restarted mid-log, or the valves at null).
    Returns the trajectory on the log's time base (N+1 rows)."""
    law = flow_law(p, st.flow, st.pr_lam)
    xv10 = valve.spool_rest(u1[0], p) if xv10 is None else xv10
    xv20 = valve.spool_rest(u2[0], p) if xv20 is None else xv20
    y0 = plant.initial_state(z0, p10, p20, xv10, xv20, p)
    res = loop.run(
        plant.clamped_rig(y0, Tc, p, st, law),
        loop.REPLAY,
        u1.shape[0] - 1,
        sensor=loop.COMMANDS,
        xs=(u1, u2),
        record=lambda y, u, _: row(y, *u),
        checkpoint=_checkpointed(st),
    )
    return Trajectory(jnp.arange(u1.shape[0]) * Tc, *res.rows)
