"""The hopping rig's mechanics (HOPPING.md) as a :class:`pneuleg_jax.plant.Mechanics`: the body
on the guide, the leg, the rigid unilateral ground, and their events, integrated by the same
substep as the clamped cylinder (:func:`pneuleg_jax.plant.hybrid_substep`).

Phases: flight (``contact`` false) and stance (foot at rest on the ground, ``w = -v``). The
piston's stick-slip rule is MODEL.md's with each phase's ``(m_eff, F_app)``:
flight ``(mu, F_p + (mu/M) F_g(w))``, stance ``(M, F_p + M g + F_g(-v))``. Events, each located
inside a substep (predicted from the state and its rate at the substep's start) and repaired at
the substep's end if missed:

| event | prediction | reset |
| --- | --- | --- |
| touchdown | ``h_f`` reaches 0 falling (quadratic) | ``v+ = -w-``; stance |
| lift-off by force | ``lambda`` reaches 0 (linear) | flight |
| lift-off at full extension | stance, ``z`` reaches 0 | ``w+ = M w-/(M+m)``, ``v+ = 0``; flight |
| stop in flight | ``z`` reaches 0 or ``s`` | ``w+ = w- + m v-/(M+m)``, ``v+ = 0`` |
| bottoming | stance, ``z`` reaches ``s`` | ``w+ = v+ = 0`` |
| rest / break-away | MODEL.md's, with the phase's force | MODEL.md |

Choices where HOPPING.md is silent (each at the code it governs): in stance the body height is
held on the constraint (``y := l_r - z``, ``w := -v``) at every substep's end, so the foot stays
exactly on the ground; a touchdown puts the foot exactly on the ground (its prediction is good to
the substep's order); the state carries the inflowing air mass and two clocks, the times since
the last touchdown and lift-off, so that the per-hop measures read event times and air between
samples exactly.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from . import mechanics as mech
from .flow import FlowLaw
from .hop_params import Body
from .params import Params
from .plant import Mechanics, pneumatic_rates
from .settings import Settings


class HopContinuous(NamedTuple):
    """The hopping rig's integrated state (absolute pressures, SI)."""

    z: jnp.ndarray  # piston position relative to the cylinder [m]
    v: jnp.ndarray  # piston velocity relative to the cylinder [m/s]
    p1: jnp.ndarray  # upper chamber, absolute [Pa]
    p2: jnp.ndarray  # lower chamber, absolute [Pa]
    xv1: jnp.ndarray  # spool 1 [m]
    xv2: jnp.ndarray  # spool 2 [m]
    y: jnp.ndarray  # body height [m]
    w: jnp.ndarray  # body velocity [m/s]
    air: jnp.ndarray  # air let in so far, integral of q_in,1 + q_in,2 [kg]
    t_td: jnp.ndarray  # time since the last touchdown (since release before the first) [s]
    t_lo: jnp.ndarray  # time since the last lift-off (since release before the first) [s]


class RigState(NamedTuple):
    """Continuous state plus the modes."""

    x: HopContinuous
    stuck: jnp.ndarray  # bool: piston at rest relative to the cylinder
    d: jnp.ndarray  # +-1.0: sliding direction
    contact: jnp.ndarray  # bool: stance (foot on the ground)
    bottoms: jnp.ndarray  # int: bottoming events so far


def foot_height(x: HopContinuous, body: Body) -> jnp.ndarray:
    """``h_f = y + z - l_r`` [m]."""
    return x.y + x.z - body.l_r


def rates(
    x: HopContinuous,
    stuck: jnp.ndarray,
    d: jnp.ndarray,
    contact: jnp.ndarray,
    u1: jnp.ndarray,
    u2: jnp.ndarray,
    p: Params,
    body: Body,
    law: FlowLaw,
    st: Settings,
) -> HopContinuous:
    """Time derivative of ``x`` in the given mode, valves commanded to ``u1 u2`` [V]."""
    M = body.M
    v = jnp.where(stuck, 0.0, x.v)
    dp1, dp2, dxv1, dxv2, qi1, qi2 = pneumatic_rates(x, v, u1, u2, p, law, st)
    F_p = mech.pressure_force(x.p1, x.p2, p)
    F_f = p.Fc * d + p.Bv * v  # the piston's sliding friction (on the leg, against v)
    # Flight: the relative motion with mu; the body by its own equation; stuck, both fall as one.
    F_g = mech.guide_friction(x.w, body.F_gc, body.B_g)
    acc_f = mech.sliding_acceleration(
        mech.flight_applied_force(F_p, F_g, p, M), v, d, p, mech.reduced_mass(p, M)
    )
    dw_f = jnp.where(stuck, -p.g - F_g / (M + p.m), (-F_p + F_f - M * p.g - F_g) / M)
    # Stance: the body moves with w = -v; the guide friction F_g(-v) with sign(-v) = -d.
    F_gs = -body.F_gc * d - body.B_g * v
    acc_s = mech.sliding_acceleration(mech.stance_applied_force(F_p, F_gs, p, M), v, d, p, M)
    dv = jnp.where(stuck, 0.0, jnp.where(contact, acc_s, acc_f))
    one = jnp.ones_like(x.t_td)
    return HopContinuous(
        z=v,
        v=dv,
        p1=dp1,
        p2=dp2,
        xv1=dxv1,
        xv2=dxv2,
        y=x.w,
        w=jnp.where(contact, -dv, dw_f),
        air=qi1 + qi2,
        t_td=one,
        t_lo=one,
    )


def _rest_force(x: HopContinuous, contact, p: Params, body: Body) -> jnp.ndarray:
    """The applied force on a piston at rest relative to the cylinder (the guide friction of
    stance is 0 at rest; in flight the body may still move)."""
    F_p = mech.pressure_force(x.p1, x.p2, p)
    F_g = mech.guide_friction(x.w, body.F_gc, body.B_g)
    return jnp.where(
        contact,
        mech.stance_applied_force(F_p, 0.0, p, body.M),
        mech.flight_applied_force(F_p, F_g, p, body.M),
    )


def _lambda(x: HopContinuous, d, p: Params) -> jnp.ndarray:
    """The ground force of stance while the piston slides in direction ``d``."""
    return mech.ground_force(mech.pressure_force(x.p1, x.p2, p), p.Fc * d + p.Bv * x.v, p)


def _sign(v, d):
    return jnp.where(v > 0.0, 1.0, jnp.where(v < 0.0, -1.0, d))


def _touchdown(x: HopContinuous, stuck, d, body: Body, p: Params, where):
    """The plastic foot where ``where``: ``w+ = w-``, ``v+ = -w-`` (friction carries no
    impulse), the foot put on the ground, the touchdown clock restarted."""
    v_t = -x.w
    rest_stuck, rest_d = mech.at_rest_mode(_rest_force(x, True, p, body), x.z, d, p)
    stuck_t = jnp.where(v_t == 0.0, rest_stuck, False)
    d_t = jnp.where(v_t == 0.0, rest_d, _sign(v_t, d))
    x_t = x._replace(v=v_t, y=body.l_r - x.z, t_td=jnp.zeros_like(x.t_td))
    x = HopContinuous(*(jnp.where(where, a, b) for a, b in zip(x_t, x, strict=True)))
    return x, jnp.where(where, stuck_t, stuck), jnp.where(where, d_t, d)


def _stop_resets(x_minus: HopContinuous, x: HopContinuous, hit, top, contact, p, body: Body):
    """The body's reset where the piston hit a stop (``hit``; ``top``: the stop at ``s``),
    from the velocities ``x_minus`` before it. Returns ``(w, contact, bottomed, lifted)``."""
    M = body.M
    bottomed = hit & contact & top
    lifted = hit & contact & ~top  # lift-off at full extension
    w = jnp.where(hit & ~contact, mech.flight_stop_velocity(x_minus.w, x_minus.v, p, M), x.w)
    w = jnp.where(lifted, mech.full_extension_velocity(x_minus.w, p, M), w)
    w = jnp.where(bottomed, 0.0, w)
    return w, contact & ~lifted, bottomed, lifted


def _keep_centre(x_before: HopContinuous, x: HopContinuous, p: Params, body: Body) -> HopContinuous:
    """Where a stop puts the piston back on it (``z`` moved by a prediction's error), the body
    moves the opposite way so that the centre of mass does not jump (flight; stance's
    constraint overrides it)."""
    return x._replace(y=x.y - p.m / (p.m + body.M) * (x.z - x_before.z))


def _on_ground(x: HopContinuous, contact, body: Body) -> HopContinuous:
    """Stance's constraint held exactly: foot on the ground (``y = l_r - z``), ``w = -v``."""
    return x._replace(y=jnp.where(contact, body.l_r - x.z, x.y), w=jnp.where(contact, -x.v, x.w))


def hop_mechanics(args: tuple[Params, Body], law: FlowLaw, st: Settings) -> Mechanics:
    """The hopping rig's :class:`~pneuleg_jax.plant.Mechanics` over :class:`RigState`, for
    ``args = (Params, Body)``."""
    p, body = args

    def field(y: RigState, u1, u2):
        return lambda xx: rates(xx, y.stuck, y.d, y.contact, u1, u2, p, body, law, st)

    def predict(y: RigState, k1: HopContinuous, k2: HopContinuous):
        x = y.x
        dF_p = (k1.p2 - k1.p1) * p.A
        flight = jnp.where(y.contact, 0.0, p.m / (p.m + body.M) * body.B_g)  # d F_app / d w
        dF_app = dF_p + flight * k1.w
        ddF_app = (k2.p2 - k2.p1) * p.A + flight * k2.w
        F_app = _rest_force(x, y.contact, p, body)
        ev = mech.piston_events(x, k1, y.stuck, y.d, F_app, dF_app, ddF_app, p)
        t_touch = mech.time_to_reach(-foot_height(x, body), x.w + x.v, k1.w + k1.v, -1.0)
        lam0 = _lambda(x, y.d, p)
        dlam = p.Bv * k1.v - dF_p
        t_lift = jnp.where(lam0 <= 0.0, 0.0, mech._safe_div(lam0, -dlam, dlam < 0.0))
        t_ground = jnp.where(y.contact, jnp.where(y.stuck, jnp.inf, t_lift), t_touch)
        return jnp.minimum(ev.t, t_ground), (ev, t_ground < ev.t)

    def switch(y: RigState, xa: HopContinuous, info, event) -> RigState:
        ev, ground_first = info
        pe = event & ~ground_first
        ge = event & ground_first
        z_a, v_a, stuck_a, d_a, hits_stop = mech.piston_switch(
            xa, ev, y.stuck, y.d, pe, _rest_force(xa, y.contact, p, body), p
        )
        hit = pe & ~y.stuck & hits_stop
        xs = _keep_centre(xa, xa._replace(z=z_a, v=v_a), p, body)
        w_a, contact_a, bottomed, lifted = _stop_resets(xa, xs, hit, y.d > 0.0, y.contact, p, body)
        lift = ge & y.contact  # lift-off by force: nothing jumps
        xs = xs._replace(w=w_a, t_lo=jnp.where(lifted | lift, 0.0, xa.t_lo))
        contact_a = contact_a & ~lift
        xs, stuck_a, d_a = _touchdown(xs, stuck_a, d_a, body, p, ge & ~y.contact)
        contact_a = contact_a | (ge & ~y.contact)
        xs = _on_ground(xs, contact_a, body)
        return RigState(xs, stuck_a, d_a, contact_a, y.bottoms + bottomed.astype(y.bottoms.dtype))

    def repair(y: RigState) -> RigState:
        xb = y.x
        z_b, v_b, stuck_b, d_b, reversed_, past = mech.piston_repair(
            xb, y.stuck, y.d, lambda z: _rest_force(xb._replace(z=z), y.contact, p, body), p
        )
        xr = _keep_centre(xb, xb._replace(z=z_b, v=v_b), p, body)
        w_b, contact_b, bottomed, lifted = _stop_resets(
            xb, xr, past, xb.z > p.s, y.contact, p, body
        )
        xr = xr._replace(w=w_b, t_lo=jnp.where(lifted, 0.0, xb.t_lo))
        xr = _on_ground(xr, contact_b, body)  # a reversal in stance rests the body too
        # A missed lift-off: the ground pulls the foot down.
        lift = contact_b & ~stuck_b & (_lambda(xr, d_b, p) < 0.0)
        xr = xr._replace(t_lo=jnp.where(lift, 0.0, xr.t_lo))
        contact_b = contact_b & ~lift
        # A missed touchdown: the foot below the ground, falling.
        touch = ~contact_b & (foot_height(xr, body) < 0.0) & (xr.w + xr.v < 0.0)
        touch = touch & ~lifted & ~lift
        xr, stuck_b, d_b = _touchdown(xr, stuck_b, d_b, body, p, touch)
        contact_b = contact_b | touch
        xr = _on_ground(xr, contact_b, body)
        return RigState(xr, stuck_b, d_b, contact_b, y.bottoms + bottomed.astype(y.bottoms.dtype))

    return Mechanics(field, predict, switch, repair)
