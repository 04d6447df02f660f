"""The plant's state, its right-hand side, and one controller period of integration.

Integration: ``Settings.n_sub`` fixed substeps per controller period of exponential RK4 (ETDRK4:
the chambers' stiff relaxation integrated exactly, the rest as explicit RK4). The spool lag and
the chambers are smooth inside a substep; the friction and the stops are not, so each substep
predicts, from the state and its rate at the substep's start, whether the piston comes to rest,
breaks away or reaches a stop within it. If so, the substep is split there: RK4 up to the event,
the mode switch (``v := 0``, stuck or sliding the other way, ``z :=`` the stop), RK4 for the rest.
Because the event time is a smooth function of the state, the rollout stays continuous in the
parameters and its gradients carry the events' sensitivities. A prediction that misses (the
event lands after a substep although it was not foreseen) is repaired at the substep's end:
the velocity is zeroed where it changed sign, a position past a stop is put back on it.
"""

from __future__ import annotations

import math
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from . import chamber, mechanics, valve
from .constants import P_ATM
from .flow import FlowLaw, flow_law
from .loop import Rig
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
    V1, V2 = chamber.volumes(x.z, p)
    v = jnp.where(stuck, 0.0, x.v)
    sT1 = chamber.sqrt_temperature(x.p1, p)
    sT2 = chamber.sqrt_temperature(x.p2, p)
    qi1, qo1 = valve.port_flows(x.xv1, x.p1, sT1, p, law, st.flow)
    qi2, qo2 = valve.port_flows(x.xv2, x.p2, sT2, p, law, st.flow)
    dp1 = chamber.pressure_rate(x.p1, V1, -p.A * v, qi1, qo1, sT1, p)
    dp2 = chamber.pressure_rate(x.p2, V2, p.A * v, qi2, qo2, sT2, p)
    acc = mechanics.sliding_acceleration(mechanics.applied_force(x.p1, x.p2, p), v, d, p)
    return Continuous(
        z=v,
        v=jnp.where(stuck, 0.0, acc),
        p1=dp1,
        p2=dp2,
        xv1=valve.spool_rate(x.xv1, u1, p),
        xv2=valve.spool_rate(x.xv2, u2, p),
    )


def _axpy(a: jnp.ndarray, dx: Continuous, x: Continuous) -> Continuous:
    return Continuous(*(xi + a * di for xi, di in zip(x, dx, strict=True)))


def _phi123(z: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray, jnp.ndarray]:
    """``phi_1, phi_2, phi_3`` of ``z <= 0``: ``phi_k(z) = sum_j z^j / (j + k)!``.

    Near 0, where the closed forms cancel, ``phi_3`` from its Taylor series and the others by
    the exact recurrence ``phi_(k-1) = z phi_k + 1/(k-1)!`` (stable for small ``z``); the closed
    forms elsewhere."""
    small = z > -0.5
    zs = jnp.where(small, -1.0, z)  # keeps the closed forms' 1/z out of the small branch
    ez = jnp.exp(zs)
    zt = jnp.where(small, z, 0.0)
    s3 = jnp.zeros_like(zt)
    for j in range(13, -1, -1):  # Horner: sum_j z^j / (j + 3)!, error < 0.5^14/17! near -0.5
        s3 = s3 * zt + 1.0 / math.factorial(j + 3)
    s2 = zt * s3 + 0.5
    s1 = zt * s2 + 1.0
    return (
        jnp.where(small, s1, (ez - 1.0) / zs),
        jnp.where(small, s2, (ez - 1.0 - zs) / zs**2),
        jnp.where(small, s3, (ez - 1.0 - zs - 0.5 * zs**2) / zs**3),
    )


def _etdrk4(x: Continuous, k1: Continuous, h: jnp.ndarray, f, lam: tuple) -> Continuous:
    """One exponential RK4 step (Cox and Matthews' ETDRK4) of length ``h`` from ``x``, with
    ``k1 = f(x)`` known.

    ``f`` is split into a diagonal linear part ``lam * x`` (``lam <= 0``, frozen over the step;
    ``None`` for a component without one) and the rest ``N = f - lam x``; the linear part, and
    its effect on ``N``, is integrated exactly through the ``phi`` functions. Fourth order;
    without a linear part it is an explicit RK4. It stays stable for the chambers' stiff
    relaxation towards the supply or the atmosphere (time constants of tens of microseconds for
    a small chamber behind an open valve, which a classical RK4 step of Tc/2 amplifies instead
    of damping: nearly harmless in the state, which the flow law keeps bounded, but fatal to its
    derivatives)."""
    E, Eh, qh, b1, b23, b4 = [], [], [], [], [], []
    for li in lam:
        if li is None:  # no linear part: the explicit limit phi_k(0) = 1/k!
            E.append(1.0)
            Eh.append(1.0)
            qh.append(0.5 * h)
            b1.append(h / 6.0)
            b23.append(h / 3.0)
            b4.append(h / 6.0)
            continue
        z = h * li
        p1, p2, p3 = _phi123(z)
        ph1, _, _ = _phi123(0.5 * z)
        E.append(jnp.exp(z))
        Eh.append(jnp.exp(0.5 * z))
        qh.append(0.5 * h * ph1)
        b1.append(h * (p1 - 3.0 * p2 + 4.0 * p3))
        b23.append(h * (2.0 * p2 - 4.0 * p3))
        b4.append(h * (4.0 * p3 - p2))

    def N(y, fy):
        return [fi if li is None else fi - li * yi for fi, li, yi in zip(fy, lam, y, strict=True)]

    n0 = N(x, k1)
    a = Continuous(*(e * xi + q * ni for e, xi, q, ni in zip(Eh, x, qh, n0, strict=True)))
    na = N(a, f(a))
    b = Continuous(*(e * xi + q * ni for e, xi, q, ni in zip(Eh, x, qh, na, strict=True)))
    nb = N(b, f(b))
    c = Continuous(
        *(
            e * ai + q * (2.0 * nbi - n0i)
            for e, ai, q, nbi, n0i in zip(Eh, a, qh, nb, n0, strict=True)
        )
    )
    nc = N(c, f(c))
    return Continuous(
        *(
            e * xi + c1 * u + c2 * (v + w) + c4 * y
            for e, xi, c1, c2, c4, u, v, w, y in zip(E, x, b1, b23, b4, n0, na, nb, nc, strict=True)
        )
    )


_PRESSURES = Continuous(*(0.0, 0.0, 1.0, 1.0, 0.0, 0.0))


def _stiff_part(x: Continuous, f) -> tuple[Continuous, tuple]:
    """``f(x)`` and the diagonal stiff linear part for :func:`_etdrk4`: each chamber's
    ``d(dp_i/dt)/dp_i`` (one forward-mode pass: ``dp_1/dt`` does not depend on ``p_2`` nor the
    reverse), clipped to <= 0; ``None`` (no linear part) for the others, which are not stiff
    at a step of ``Tc/2`` (the spool lag has ``h/tau_v`` of about 0.1)."""
    tangent = Continuous(*(jnp.full_like(xi, ti) for xi, ti in zip(x, _PRESSURES, strict=True)))
    fx, d = jax.jvp(f, (x,), (tangent,))
    return fx, (None, None, jnp.minimum(d.p1, 0.0), jnp.minimum(d.p2, 0.0), None, None)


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
    stop event if one is predicted inside the substep."""
    x = y.x

    def f_in(stuck, d):
        return lambda xx: rhs(xx, stuck, d, u1, u2, p, law, st)

    k1, lam = _stiff_part(x, f_in(y.stuck, y.d))
    F0 = mechanics.applied_force(x.p1, x.p2, p)
    t_break, d_break = mechanics.time_to_break(F0, (k1.p2 - k1.p1) * p.A, x.z, p)
    t_rest = mechanics.time_to_rest(x.v, k1.v, y.d)
    t_stop = mechanics.time_to_stop(x.z, x.v, k1.v, y.d, p)
    t_event = jnp.where(y.stuck, t_break, jnp.minimum(t_rest, t_stop))
    event = t_event <= h
    h_a = jnp.where(event, t_event, h)

    # First segment, up to the event (or the whole substep).
    xa = _etdrk4(x, k1, h_a, f_in(y.stuck, y.d), lam)

    # The mode switch at the event.
    hits_stop = ~y.stuck & (t_stop <= t_rest)
    stop_z = jnp.where(y.d > 0.0, p.s, 0.0)
    z_a = jnp.where(event & hits_stop, stop_z, xa.z)
    v_a = jnp.where(event & ~y.stuck, 0.0, xa.v)
    rest_stuck, rest_d = mechanics.at_rest_mode(
        mechanics.applied_force(xa.p1, xa.p2, p), z_a, y.d, p
    )
    stuck_a = jnp.where(event, jnp.where(y.stuck, False, hits_stop | rest_stuck), y.stuck)
    d_a = jnp.where(event, jnp.where(y.stuck, d_break, jnp.where(hits_stop, y.d, rest_d)), y.d)
    xa = xa._replace(z=z_a, v=v_a)

    # Second segment, the rest of the substep in the new mode (zero length without an event).
    # Skipped when there is no event (unbatched); under vmap both branches run, as a select.
    def second_segment(xa):
        f_b = f_in(stuck_a, d_a)
        return _etdrk4(xa, f_b(xa), h - h_a, f_b, lam)

    xb = jax.lax.cond(event, second_segment, lambda xa: xa, xa)

    # Repair a missed event: a sign change of v, or a position past a stop.
    reversed_ = ~stuck_a & (d_a * xb.v < 0.0)
    past = (xb.z < 0.0) | (xb.z > p.s)
    z_b = jnp.clip(xb.z, 0.0, p.s)
    v_b = jnp.where(reversed_ | past, 0.0, xb.v)
    miss_stuck, miss_d = mechanics.at_rest_mode(
        mechanics.applied_force(xb.p1, xb.p2, p), z_b, d_a, p
    )
    stuck_b = jnp.where(past, True, jnp.where(reversed_, miss_stuck, stuck_a))
    d_b = jnp.where(reversed_ & ~past, miss_d, d_a)
    return PlantState(xb._replace(z=z_b, v=v_b), stuck_b, d_b)


_MAX_UNROLL = 16  # substeps per period written out inline; more run as a loop (compile time)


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
    if st.ad == "jacobian":
        return _period_jacobian(y, u1, u2, Tc, p, law, st)
    return _period(y, u1, u2, Tc, p, law, st)


def _period(y, u1, u2, Tc, p, law, st) -> PlantState:
    u1 = valve.saturate(u1)
    u2 = valve.saturate(u2)
    h = Tc / st.n_sub
    if st.n_sub <= _MAX_UNROLL:
        for _ in range(st.n_sub):
            y = substep(y, u1, u2, h, p, law, st)
        return y
    return jax.lax.fori_loop(0, st.n_sub, lambda _, y: substep(y, u1, u2, h, p, law, st), y)


@partial(jax.custom_jvp, nondiff_argnums=(6,))
def _period_jacobian(y, u1, u2, Tc, p, law, st) -> PlantState:
    return _period(y, u1, u2, Tc, p, law, st)


@_period_jacobian.defjvp
def _period_jacobian_jvp(st, primals, tangents):
    y, u1, u2, Tc, p, law = primals
    ty, tu1, tu2, tTc, tp, tlaw = tangents
    flat, unravel = ravel_pytree((y.x, u1, u2, Tc, p, law))
    t_flat, _ = ravel_pytree((ty.x, tu1, tu2, tTc, tp, tlaw))

    def flat_period(v):
        x, u1_, u2_, Tc_, p_, law_ = unravel(v)
        out = _period(PlantState(x, y.stuck, y.d), u1_, u2_, Tc_, p_, law_, st)
        return ravel_pytree(out.x)[0], out

    jac, out = jax.jacfwd(flat_period, has_aux=True)(flat)
    _, unravel_x = ravel_pytree(out.x)
    t_out = PlantState(
        unravel_x(jac @ t_flat),
        np.zeros(np.shape(out.stuck), dtype=jax.dtypes.float0),
        jnp.zeros_like(out.d),
    )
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
