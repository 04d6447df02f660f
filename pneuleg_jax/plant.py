"""The plant's state, its right-hand side, and one controller period of integration.

Integration: ``Settings.n_sub`` fixed substeps per controller period of exponential RK4 (ETDRK4,
:mod:`pneuleg_jax.etdrk4`: the chambers' stiff relaxation integrated exactly, the rest as
explicit RK4). The spool lag and
the chambers are smooth inside a substep; the friction and the stops are not, so each substep
predicts, from the state and its rate at the substep's start (for a break-away, also the applied
force's curvature, :func:`curvature`), whether the piston comes to rest, breaks away or reaches a
stop within it. If so, the substep is split there: RK4 up to the event,
the mode switch (``v := 0``, stuck or sliding the other way, ``z :=`` the stop), RK4 for the rest.
Because the event time is a smooth function of the state, the rollout stays continuous in the
parameters and its gradients carry the events' sensitivities. A prediction that misses (the
event lands after a substep although it was not foreseen) is repaired at the substep's end:
the velocity is zeroed where it changed sign, a position past a stop is put back on it.

The substep (:func:`hybrid_substep`) is written once for every set of mechanics: a
:class:`Mechanics` says what the rate of the state is in its current mode, predicts the next event
inside the substep, switches the mode there and repairs a missed event. The clamped cylinder of
MODEL.md is :func:`clamped_mechanics`; the hopping rig's flight and stance
(:mod:`pneuleg_jax.hopping_plant`) are another :class:`Mechanics` over a larger state, sharing the
piston's stick-slip rule with the phase's ``(m_eff, F_app)`` (HOPPING.md).

Under ``vmap`` the substep's two segments both run for every lane (its ``lax.cond`` becomes a
select). :func:`hybrid_pass` is the same substep one segment at a time, and
:func:`hybrid_passes` a rig of such passes for :func:`pneuleg_jax.loop.run_lanes`, where each
lane runs its own passes and a lane without an event does not pay for the second segment.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from . import chamber, mechanics, valve
from .constants import P_ATM
from .etdrk4 import STIFF, etdrk4, stiff_part
from .flow import FlowLaw, flow_law
from .loop import PassRig, Rig
from .params import Params
from .settings import Settings


class Continuous(NamedTuple):
    """The integrated state (absolute pressures)."""

    z: jnp.ndarray  # piston position [m]
    v: jnp.ndarray  # piston velocity [m/s]
    p1: jnp.ndarray  # upper-chamber pressure, absolute [Pa]
    p2: jnp.ndarray  # lower-chamber pressure, absolute [Pa]
    xv1: jnp.ndarray  # spool displacement, valve 1 [m]
    xv2: jnp.ndarray  # spool displacement, valve 2 [m]


class PlantState(NamedTuple):
    """Continuous state plus the friction mode."""

    x: Continuous
    stuck: jnp.ndarray  # bool: piston at rest held by static friction or a stop
    d: jnp.ndarray  # +-1.0: sliding direction (kept, unused, while stuck)


def initial_state(
    z0: jnp.ndarray,
    p1_gauge: jnp.ndarray,
    p2_gauge: jnp.ndarray,
    xv1: jnp.ndarray,
    xv2: jnp.ndarray,
    p: Params,
) -> PlantState:
    """The piston at rest at ``z0`` [m] with gauge pressures [Pa] and spools at ``xv`` [m]."""
    z0 = jnp.asarray(z0, dtype=jnp.result_type(float))
    x = Continuous(z0, jnp.zeros_like(z0), p1_gauge + P_ATM, p2_gauge + P_ATM, xv1, xv2)
    stuck, d = mechanics.at_rest_mode(
        mechanics.applied_force(x.p1, x.p2, p), z0, jnp.ones_like(z0), p
    )
    return PlantState(x, stuck, d)


def pneumatic_rates(
    x: Any, v: jnp.ndarray, u1: jnp.ndarray, u2: jnp.ndarray, p: Params, law: FlowLaw, st: Settings
) -> tuple[jnp.ndarray, ...]:
    """``(dp1/dt, dp2/dt, dx_v1/dt, dx_v2/dt, q_in,1, q_in,2)`` of a state ``x`` with fields
    ``z p1 p2 xv1 xv2`` and the piston's velocity ``v`` relative to the cylinder (0 while stuck):
    MODEL.md's valves, flow and chambers, the same for every set of mechanics."""
    V1, V2 = chamber.volumes(x.z, p)
    sT1 = chamber.sqrt_temperature(x.p1, p)
    sT2 = chamber.sqrt_temperature(x.p2, p)
    qi1, qo1 = valve.port_flows(x.xv1, x.p1, sT1, p, law, st.flow)
    qi2, qo2 = valve.port_flows(x.xv2, x.p2, sT2, p, law, st.flow)
    qo1 = qo1 + chamber.leak_flow(x.p1, p.G1)
    qo2 = qo2 + chamber.leak_flow(x.p2, p.G2)
    dp1 = chamber.pressure_rate(x.p1, V1, -p.A * v, qi1, qo1, sT1, p)
    dp2 = chamber.pressure_rate(x.p2, V2, p.A * v, qi2, qo2, sT2, p)
    return dp1, dp2, valve.spool_rate(x.xv1, u1, p), valve.spool_rate(x.xv2, u2, p), qi1, qi2


def rhs(
    x: Continuous,
    stuck: jnp.ndarray,
    d: jnp.ndarray,
    u1: jnp.ndarray,
    u2: jnp.ndarray,
    p: Params,
    law: FlowLaw,
    st: Settings,
) -> Continuous:
    """Time derivative of ``x`` in the given friction mode, valves commanded to ``u1 u2`` [V]
    (already saturated); ``law`` is :func:`flow_law` of ``p`` (computed once per rollout)."""
    v = jnp.where(stuck, 0.0, x.v)
    dp1, dp2, dxv1, dxv2, _, _ = pneumatic_rates(x, v, u1, u2, p, law, st)
    acc = mechanics.sliding_acceleration(mechanics.applied_force(x.p1, x.p2, p), v, d, p)
    return Continuous(z=v, v=jnp.where(stuck, 0.0, acc), p1=dp1, p2=dp2, xv1=dxv1, xv2=dxv2)


def curvature(f: Callable[[Any], Any], x: Any, k1: Any, lam: tuple) -> Any:
    """The second time derivative of the state at ``x`` along the field ``f`` (its rate there
    ``k1 = f(x)``), with the mode and the commands held: ``d/dt f(x(t)) = f'(x) k1``, one
    forward-mode product, less the chambers' stiff relaxation ``lam * k1`` (``lam``:
    :func:`~pneuleg_jax.etdrk4.stiff_part`'s). The break-away's prediction extrapolates the
    applied force with it (:func:`pneuleg_jax.mechanics.time_to_break`). Why less the stiff
    part: a chamber relaxing towards the supply or the atmosphere settles in tens of
    microseconds (``p'' = lam p'``), and a parabola through that curvature bends on where the
    pressure has long settled; it predicted break-aways that never came (a piston held at a stop
    at supply pressure, ``tests/test_gradients.py``). What is left is the bend the opening spool
    and the moving piston give, the one a linear extrapolation missed."""
    k2 = jax.jvp(f, (x,), (k1,))[1]
    return type(k2)(
        *(c if li is None else c - li * r for c, li, r in zip(k2, lam, k1, strict=True))
    )


class Mechanics(NamedTuple):
    """One rig's mechanics as the substep sees them (all closures over the rig's parameters).

    - ``field(y, u1, u2) -> f``: the rate ``f(x) = dx/dt`` of the continuous state in ``y``'s mode.
    - ``predict(y, k1, k2) -> (t_event, info)``: the time [s] to the next event from ``y`` with
      rate ``k1 = f(y.x)`` and curvature ``k2`` (:func:`curvature`) (``inf`` if none is
      foreseen), and what ``switch`` needs to know about it.
    - ``switch(y, x_a, info, event) -> y_a``: the state at the event (``x_a`` integrated up to
      it) in its new mode, with the event's reset applied where ``event``; ``y``'s mode elsewhere.
    - ``repair(y) -> y``: the end of a substep, where an event that was not foreseen is caught.
    """

    field: Callable[..., Callable[[Any], Any]]
    predict: Callable[[Any, Any, Any], tuple[jnp.ndarray, Any]]
    switch: Callable[[Any, Any, Any, jnp.ndarray], Any]
    repair: Callable[[Any], Any]


def hybrid_substep(y: Any, u1: jnp.ndarray, u2: jnp.ndarray, h: jnp.ndarray, mech: Mechanics):
    """Advance ``y`` (a NamedTuple with the continuous state in ``x`` and the mode in its other
    fields) by ``h`` [s] with the commands ``u1 u2`` held, splitting at the event ``mech``
    predicts inside the substep (module docstring)."""
    f_a = mech.field(y, u1, u2)
    k1, lam = stiff_part(y.x, f_a)
    t_event, info = mech.predict(y, k1, curvature(f_a, y.x, k1, lam))
    event = t_event <= h
    h_a = jnp.where(event, t_event, h)

    # First segment, up to the event (or the whole substep); the mode switch there.
    y_a = mech.switch(y, etdrk4(y.x, k1, h_a, f_a, lam), info, event)

    # Second segment, the rest of the substep in the new mode (zero length without an event).
    # Skipped when there is no event (unbatched); under vmap both branches run, as a select.
    def second_segment(y_a):
        f_b = mech.field(y_a, u1, u2)
        return y_a._replace(x=etdrk4(y_a.x, f_b(y_a.x), h - h_a, f_b, lam))

    return mech.repair(jax.lax.cond(event, second_segment, lambda y_a: y_a, y_a))


class Pending(NamedTuple):
    """Where a lane stands inside a substep (:func:`hybrid_pass`): ``cont`` (bool) once its
    event is done and the rest of the substep is left, that rest ``h_left`` [s], and the
    substep's frozen stiff parts ``lam`` (one per stiff field, ``p1 p2``) for the rest."""

    cont: jnp.ndarray
    h_left: jnp.ndarray
    lam: tuple


def no_pending(x: Any) -> Pending:
    """The :class:`Pending` of a lane at a substep's start (``x``: the continuous state)."""
    zero = jnp.zeros_like(x.p1)
    return Pending(jnp.zeros(jnp.shape(zero), bool), zero, tuple(zero for _ in STIFF))


def _select(c: jnp.ndarray, a: Any, b: Any) -> Any:
    """``a`` where ``c``, ``b`` elsewhere, leaf by leaf."""
    return jax.tree.map(lambda ai, bi: jnp.where(c, ai, bi), a, b)


def hybrid_pass(
    y: Any, pending: Pending, u1: jnp.ndarray, u2: jnp.ndarray, h: jnp.ndarray, mech: Mechanics
) -> tuple[Any, Pending, jnp.ndarray]:
    """One pass of ETDRK4 stages of :func:`hybrid_substep`: from a substep's start (``pending``
    :func:`no_pending`), the first segment (up to the predicted event, switching mode there, or
    the whole substep); in the rest of a split substep (``pending.cont``), the second segment,
    with the substep's stiff part. Returns ``(y', pending', done)``, ``done`` when the substep
    is over (then repaired, as :func:`hybrid_substep` does); passes until ``done`` give
    :func:`hybrid_substep`'s result bit for bit.

    A batch whose lanes may stand at different points in time (a Monte Carlo study, the
    identification's segments: :func:`pneuleg_jax.loop.run_lanes`) runs one pass per lane at a
    time, so a lane without an event does not pay for the second segment as it does in a
    vmapped :func:`hybrid_substep`."""
    start = ~pending.cont
    f = mech.field(y, u1, u2)
    k1, lam = stiff_part(y.x, f)
    k2 = curvature(f, y.x, k1, lam)
    held = iter(pending.lam)
    lam = tuple(None if li is None else jnp.where(start, li, next(held)) for li in lam)
    t_event, info = mech.predict(y, k1, k2)
    event = start & (t_event <= h)
    h_a = jnp.where(event, t_event, jnp.where(start, h, pending.h_left))
    x_a = etdrk4(y.x, k1, h_a, f, lam)
    # At a substep's start the mode switch (a no-op without an event); the rest goes on as is.
    y_a = _select(start, mech.switch(y, x_a, info, event), y._replace(x=x_a))
    done = ~event
    stiff = tuple(li for li in lam if li is not None)
    return _select(done, mech.repair(y_a), y_a), Pending(event, h - h_a, stiff), done


def clamped_mechanics(p: Params, law: FlowLaw, st: Settings) -> Mechanics:
    """MODEL.md's mechanics (the cylinder clamped to the frame) over :class:`PlantState`: the
    stick-slip rule with ``(m_eff, F_app) = (m, (p2 - p1) A - m g)`` and inelastic stops."""

    def field(y: PlantState, u1, u2):
        return lambda xx: rhs(xx, y.stuck, y.d, u1, u2, p, law, st)

    def predict(y: PlantState, k1: Continuous, k2: Continuous):
        F0 = mechanics.applied_force(y.x.p1, y.x.p2, p)
        dF, ddF = (k1.p2 - k1.p1) * p.A, (k2.p2 - k2.p1) * p.A
        ev = mechanics.piston_events(y.x, k1, y.stuck, y.d, F0, dF, ddF, p)
        return ev.t, ev

    def switch(y: PlantState, xa: Continuous, ev: mechanics.PistonEvents, event) -> PlantState:
        F_a = mechanics.applied_force(xa.p1, xa.p2, p)
        z_a, v_a, stuck_a, d_a, _ = mechanics.piston_switch(xa, ev, y.stuck, y.d, event, F_a, p)
        return PlantState(xa._replace(z=z_a, v=v_a), stuck_a, d_a)

    def repair(y: PlantState) -> PlantState:
        xb = y.x
        F_b = mechanics.applied_force(xb.p1, xb.p2, p)
        z_b, v_b, stuck_b, d_b, _, _ = mechanics.piston_repair(xb, y.stuck, y.d, lambda z: F_b, p)
        return PlantState(xb._replace(z=z_b, v=v_b), stuck_b, d_b)

    return Mechanics(field, predict, switch, repair)


def substep(
    y: PlantState,
    u1: jnp.ndarray,
    u2: jnp.ndarray,
    h: jnp.ndarray,
    p: Params,
    law: FlowLaw,
    st: Settings,
) -> PlantState:
    """Advance ``y`` by ``h`` [s] with the commands ``u1 u2`` held, splitting at a friction or
    stop event if one is predicted inside the substep (the clamped cylinder)."""
    return hybrid_substep(y, u1, u2, h, clamped_mechanics(p, law, st))


_MAX_UNROLL = 16  # substeps per period written out inline; more run as a loop (compile time)


def _clamped(p: Params, law: FlowLaw, st: Settings) -> Mechanics:
    return clamped_mechanics(p, law, st)


def period(
    y: PlantState,
    u1: jnp.ndarray,
    u2: jnp.ndarray,
    Tc: jnp.ndarray,
    p: Params,
    st: Settings,
    law: FlowLaw | None = None,
) -> PlantState:
    """Advance ``y`` by one controller period ``Tc`` [s] with ``u1 u2`` [V] held (zero-order
    hold); the commands are saturated here, as the valve amplifier does (eq. 7). Pass ``law``
    (:func:`flow_law`) from outside a loop so its constants are computed once.

    With ``st.ad == "jacobian"`` derivatives of a period (forward and reverse alike) come from
    its Jacobian with respect to every float input, computed in forward mode, vectorised over
    the ~35 input directions: reverse mode then stores one small Jacobian per period and never
    walks back through the substeps. With ``"native"`` JAX differentiates the substeps itself."""
    if law is None:
        law = flow_law(p, st.flow, st.pr_lam)
    return hybrid_period(y, u1, u2, Tc, p, st, _clamped, law)


def hybrid_period(y, u1, u2, Tc, args, st: Settings, build, law: FlowLaw):
    """:func:`period` for any mechanics: ``build(args, law, st) -> Mechanics`` (a module-level
    function: it is a static argument) with the rig's parameters ``args`` (a pytree, e.g.
    ``Params`` or ``(Params, Body)``), differentiated as ``st.ad`` says."""
    if st.ad == "jacobian":
        return _period_jacobian(y, u1, u2, Tc, args, law, st, build)
    return _period(y, u1, u2, Tc, args, law, st, build)


def _period(y, u1, u2, Tc, args, law, st, build):
    mech = build(args, law, st)
    u1 = valve.saturate(u1)
    u2 = valve.saturate(u2)
    h = Tc / st.n_sub
    if st.n_sub <= _MAX_UNROLL:
        for _ in range(st.n_sub):
            y = hybrid_substep(y, u1, u2, h, mech)
        return y
    return jax.lax.fori_loop(0, st.n_sub, lambda _, y: hybrid_substep(y, u1, u2, h, mech), y)


@partial(jax.custom_jvp, nondiff_argnums=(6, 7))
def _period_jacobian(y, u1, u2, Tc, args, law, st, build):
    return _period(y, u1, u2, Tc, args, law, st, build)


def _zero_tangent(a):
    """The tangent of a mode leaf: zeros (float0 for bools and integers)."""
    if jnp.issubdtype(jnp.result_type(a), jnp.inexact):
        return jnp.zeros_like(a)
    return np.zeros(np.shape(a), dtype=jax.dtypes.float0)


@_period_jacobian.defjvp
def _period_jacobian_jvp(st, build, primals, tangents):
    y, u1, u2, Tc, args, law = primals
    ty, tu1, tu2, tTc, targs, tlaw = tangents
    flat, unravel = ravel_pytree((y.x, u1, u2, Tc, args, law))
    t_flat, _ = ravel_pytree((ty.x, tu1, tu2, tTc, targs, tlaw))

    def flat_period(v):
        x, u1_, u2_, Tc_, args_, law_ = unravel(v)
        out = _period(y._replace(x=x), u1_, u2_, Tc_, args_, law_, st, build)
        return ravel_pytree(out.x)[0], out

    jac, out = jax.jacfwd(flat_period, has_aux=True)(flat)
    _, unravel_x = ravel_pytree(out.x)
    t_out = jax.tree.map(_zero_tangent, out._replace(x=None))._replace(x=unravel_x(jac @ t_flat))
    return out, t_out


def gauge(p_abs: jnp.ndarray) -> jnp.ndarray:
    """Gauge pressure [Pa] of an absolute one, as the PSE520 sensors read it."""
    return p_abs - P_ATM


def observe(y: PlantState) -> tuple[jnp.ndarray, jnp.ndarray, jnp.ndarray]:
    """What the rig's ideal sensors read: ``(z [m], p1, p2 gauge [Pa])``."""
    return y.x.z, gauge(y.x.p1), gauge(y.x.p2)


def clamped_rig(
    y0: PlantState, Tc: jnp.ndarray, p: Params, st: Settings, law: FlowLaw | None = None
) -> Rig:
    """MODEL.md's rig (the cylinder clamped to the frame) from ``y0``, as the closed loop
    (:func:`pneuleg_jax.loop.run`) drives it: one :func:`period` of ``Tc`` [s] per sample."""
    law = flow_law(p, st.flow, st.pr_lam) if law is None else law
    return Rig(y0, lambda y, u1, u2: period(y, u1, u2, Tc, p, st, law), observe)


class InPeriod(NamedTuple):
    """Where a lane stands inside a controller period (:func:`hybrid_passes`): the commands
    held (saturated) [V], the substeps done, and where it stands in the current one."""

    u1: jnp.ndarray
    u2: jnp.ndarray
    j: jnp.ndarray  # substeps done in this period (int32)
    pending: Pending


def hybrid_passes(y0, Tc, args, st: Settings, build, law: FlowLaw, observe) -> PassRig:
    """:func:`hybrid_period`'s rig as :func:`pneuleg_jax.loop.run_lanes` drives it: one
    :func:`hybrid_pass` at a time, ``st.n_sub`` substeps of ``Tc / n_sub`` per period, the
    commands saturated at the period's start (eq. 7). The states after each period equal
    :func:`hybrid_period`'s bit for bit. Forward only: no derivative rule (``st.ad``) applies."""
    mech = build(args, law, st)
    h = Tc / st.n_sub

    def begin(y, u1, u2) -> InPeriod:
        zero = jnp.zeros((), jnp.int32)
        return InPeriod(valve.saturate(u1), valve.saturate(u2), zero, no_pending(y.x))

    def step(y, q: InPeriod):
        y, pending, done = hybrid_pass(y, q.pending, q.u1, q.u2, h, mech)
        j = q.j + done.astype(q.j.dtype)
        return y, q._replace(j=j, pending=pending), j >= st.n_sub

    return PassRig(y0, begin, step, observe)


def clamped_passes(
    y0: PlantState, Tc: jnp.ndarray, p: Params, st: Settings, law: FlowLaw | None = None
) -> PassRig:
    """:func:`clamped_rig` one pass at a time (:func:`hybrid_passes`), for
    :func:`pneuleg_jax.loop.run_lanes`."""
    law = flow_law(p, st.flow, st.pr_lam) if law is None else law
    return hybrid_passes(y0, Tc, p, st, _clamped, law, observe)
