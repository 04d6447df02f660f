"""Piston mechanics: forces, stick-slip friction and the end stops (paper eq. 1, 2).

The piston is in one of two modes (MODEL.md):
- stuck: ``v = 0``, ``z`` fixed, friction balances the applied force; it breaks away when
  ``|F_app|`` exceeds the break-away force. At a stop only a force pulling it off the stop counts.
- sliding in a direction ``d = +-1``: ``F_f = F_c d + B_v v``.
Reaching ``v = 0`` while sliding sticks or reverses; reaching a stop is inelastic (``v -> 0``,
stuck at the stop). The integrator (:mod:`pneuleg_jax.plant`) locates these events inside a step
with the predictions below.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax.numpy as jnp

from .params import Params

_INF = jnp.inf


def applied_force(p1: jnp.ndarray, p2: jnp.ndarray, p: Params) -> jnp.ndarray:
    """``F_app = (p2 - p1) A - m g`` [N]: pressure force (upward positive) and gravity. The
    atmospheric parts cancel on the double-rod cylinder, so gauge or absolute both work
    (arithmetic only: any array backend, :mod:`pneuleg_jax.xp`)."""
    return (p2 - p1) * p.A - p.m * p.g


def break_force(p: Params) -> jnp.ndarray:
    """Force [N] the applied force must exceed to start a piston at rest sliding.

    ``max(F_s, F_c)``: with ``F_s < F_c`` (possible when the two are sampled independently in a
    Monte Carlo study) a force between them cannot accelerate the piston against Coulomb friction,
    so it stays stuck rather than chattering.
    """
    return jnp.maximum(p.Fs, p.Fc)


def sliding_acceleration(
    F_app: jnp.ndarray, v: jnp.ndarray, d: jnp.ndarray, p: Params, m_eff: Any = None
) -> jnp.ndarray:
    """``dv/dt`` [m/s^2] while sliding in direction ``d``: ``(F_app - F_c d - B_v v) / m_eff``
    with the phase's effective mass (default ``m``: the clamped cylinder; HOPPING.md's table)."""
    return (F_app - p.Fc * d - p.Bv * v) / (p.m if m_eff is None else m_eff)


def at_rest_mode(
    F_app: jnp.ndarray, z: jnp.ndarray, d: jnp.ndarray, p: Params
) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Mode ``(stuck, d)`` of a piston at rest at ``z`` under ``F_app``.

    It slides up if ``F_app`` exceeds the break-away force and it is not at the top stop, down
    symmetrically, and stays stuck otherwise (``d`` is then kept, unused)."""
    f_b = break_force(p)
    up = (F_app > f_b) & (z < p.s)
    down = (F_app < -f_b) & (z > 0.0)
    return ~(up | down), jnp.where(up, 1.0, jnp.where(down, -1.0, d))


def _safe_div(num: jnp.ndarray, den: jnp.ndarray, ok: jnp.ndarray) -> jnp.ndarray:
    """``num / den`` where ``ok``, ``inf`` elsewhere; gradients stay finite in both branches."""
    return jnp.where(ok, num / jnp.where(ok, den, 1.0), _INF)


def time_to_break(
    F_app: jnp.ndarray, dF_app: jnp.ndarray, ddF_app: jnp.ndarray, z: jnp.ndarray, p: Params
) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Predicted time [s] until a stuck piston breaks away, and the direction it then slides.

    ``F_app`` is extrapolated to second order with its rate ``dF_app`` [N/s] and its curvature
    ``ddF_app`` [N/s^2]; 0 if it already exceeds the break-away force, ``inf`` if it does not
    get there. Second order, not linear: after a voltage step the spool is still opening (the
    valve lag), so the chamber pressures and ``F_app`` bend, and a linear extrapolation put the
    break-away up to a substep early or late. Measured (one substep of 1 ms): the paper
    scenario's largest position error against the SciPy reference 12 um with the linear
    extrapolation, 0.12 um with this one; on a random rig's PRBS (``bench.random_rig``, seed 5,
    20 s, one substep against six) 406 um against 18 um: near the threshold, one substep's
    piston broke away where six substeps' stayed stuck."""
    f_b = break_force(p)
    t_up = jnp.where(F_app > f_b, 0.0, time_to_reach(f_b - F_app, dF_app, ddF_app, 1.0))
    t_down = jnp.where(F_app < -f_b, 0.0, time_to_reach(-f_b - F_app, dF_app, ddF_app, -1.0))
    t_up = jnp.where(z < p.s, t_up, _INF)
    t_down = jnp.where(z > 0.0, t_down, _INF)
    return jnp.minimum(t_up, t_down), jnp.where(t_up <= t_down, 1.0, -1.0)


def time_to_rest(v: jnp.ndarray, a: jnp.ndarray, d: jnp.ndarray) -> jnp.ndarray:
    """Predicted time [s] until a piston sliding in direction ``d`` at ``v`` with acceleration
    ``a`` comes to rest (constant ``a``); 0 if it already moves against ``d``. Constant, not
    second order as the break-away's force: with the jerk added the hard open-loop case of
    ``tests/test_accuracy.py`` was integrated less well at one substep (4.6 um RMS against
    3.0 um) and the paper scenario no better."""
    t = _safe_div(-v, a, d * a < 0.0)
    return jnp.where(d * v < 0.0, 0.0, t)


def time_to_stop(
    z: jnp.ndarray, v: jnp.ndarray, a: jnp.ndarray, d: jnp.ndarray, p: Params
) -> jnp.ndarray:
    """Predicted time [s] until a piston sliding in direction ``d`` reaches the stop ahead of it,
    from ``z + v t + a t^2 / 2`` (the root taken in its cancellation-free form)."""
    gap = jnp.where(d > 0.0, p.s - z, -z)  # signed distance to the stop, sign d
    return time_to_reach(gap, v, a, d)


def time_to_reach(gap: jnp.ndarray, v: jnp.ndarray, a: jnp.ndarray, d) -> jnp.ndarray:
    """Predicted time [s] until a point moving at ``v`` with acceleration ``a`` (constant) has
    covered the signed distance ``gap`` (sign ``d``, the direction it must cross in), from
    ``v t + a t^2 / 2 = gap``; 0 if it is already past, ``inf`` if it does not get there."""
    disc = v * v + 2.0 * a * gap
    reaches = disc > 0.0
    den = v + d * jnp.sqrt(jnp.where(reaches, disc, 1.0))
    t = _safe_div(2.0 * gap, den, reaches & (d * den > 0.0))
    return jnp.maximum(t, 0.0)


# The piston's stick-slip rule, shared by every set of mechanics: each gives it the phase's
# effective mass (through the acceleration ``k1.v``) and applied force (HOPPING.md's table).


class PistonEvents(NamedTuple):
    """The piston's predicted events (:func:`piston_events`)."""

    t: jnp.ndarray  # time to the first of them [s]
    d_break: jnp.ndarray  # direction a stuck piston breaks away in
    t_rest: jnp.ndarray  # time until a sliding piston comes to rest [s]
    t_stop: jnp.ndarray  # time until a sliding piston reaches the stop ahead [s]


def piston_events(
    x: Any, k1: Any, stuck: jnp.ndarray, d: jnp.ndarray, F_app, dF_app, ddF_app, p: Params
) -> PistonEvents:
    """Break-away (stuck, under ``F_app`` [N] changing at ``dF_app`` [N/s], bending at
    ``ddF_app`` [N/s^2]), rest or stop (sliding in direction ``d`` with acceleration ``k1.v``)
    predicted from ``x``."""
    t_break, d_break = time_to_break(F_app, dF_app, ddF_app, x.z, p)
    t_rest = time_to_rest(x.v, k1.v, d)
    t_stop = time_to_stop(x.z, x.v, k1.v, d, p)
    t = jnp.where(stuck, t_break, jnp.minimum(t_rest, t_stop))
    return PistonEvents(t, d_break, t_rest, t_stop)


def piston_switch(x_a, ev: PistonEvents, stuck, d, event, F_app_a, p: Params):
    """The piston's mode after its predicted event (where ``event``): a break-away slides in
    ``d_break``; a stop puts it on the stop, stuck; a rest sticks or reverses under the applied
    force ``F_app_a`` at the event. Returns ``(z, v, stuck, d, hits_stop)``."""
    hits_stop = ~stuck & (ev.t_stop <= ev.t_rest)
    stop_z = jnp.where(d > 0.0, p.s, 0.0)
    z_a = jnp.where(event & hits_stop, stop_z, x_a.z)
    v_a = jnp.where(event & ~stuck, 0.0, x_a.v)
    rest_stuck, rest_d = at_rest_mode(F_app_a, z_a, d, p)
    stuck_a = jnp.where(event, jnp.where(stuck, False, hits_stop | rest_stuck), stuck)
    d_a = jnp.where(event, jnp.where(stuck, ev.d_break, jnp.where(hits_stop, d, rest_d)), d)
    return z_a, v_a, stuck_a, d_a, hits_stop


def piston_repair(x_b, stuck, d, F_app_of, p: Params):
    """A missed piston event at a substep's end: a sign change of ``v`` (the piston rests, then
    sticks or slides back under ``F_app_of(z)``), or a position past a stop (put back on it,
    stuck). Returns ``(z, v, stuck, d, reversed, past)``."""
    reversed_ = ~stuck & (d * x_b.v < 0.0)
    past = (x_b.z < 0.0) | (x_b.z > p.s)
    z_b = jnp.clip(x_b.z, 0.0, p.s)
    v_b = jnp.where(reversed_ | past, 0.0, x_b.v)
    miss_stuck, miss_d = at_rest_mode(F_app_of(z_b), z_b, d, p)
    stuck_b = jnp.where(past, True, jnp.where(reversed_, miss_stuck, stuck))
    d_b = jnp.where(reversed_ & ~past, miss_d, d)
    return z_b, v_b, stuck_b, d_b, reversed_, past


# The hopping rig's second body (HOPPING.md, "Equations of motion"): the cylinder, payload and
# carriage of mass ``M`` on the guide. ``F_p = (p2 - p1) A`` acts up on the leg and down on the
# body, the piston friction on the leg against ``v`` and on the body the opposite way.


def pressure_force(p1: jnp.ndarray, p2: jnp.ndarray, p: Params) -> jnp.ndarray:
    """``F_p = (p2 - p1) A`` [N], upward on the leg (gauge or absolute alike)."""
    return (p2 - p1) * p.A


def reduced_mass(p: Params, M: Any) -> jnp.ndarray:
    """``mu = m M / (m + M)`` [kg]: the effective mass of the relative motion in flight."""
    return p.m * M / (p.m + M)


def guide_friction(w: jnp.ndarray, F_gc: Any, B_g: Any) -> jnp.ndarray:
    """``F_g(w) = F_gc sign(w) + B_g w`` [N] on the body moving at ``w`` (0 at rest). Not
    located as an event: its sign change at the apex is smooth enough at the defaults (0)."""
    return F_gc * jnp.sign(w) + B_g * w


def flight_applied_force(F_p: jnp.ndarray, F_g: jnp.ndarray, p: Params, M: Any) -> jnp.ndarray:
    """Flight's ``F_app = F_p + (mu / M) F_g(w)`` [N] (gravity drops out of the relative
    motion)."""
    return F_p + p.m / (p.m + M) * F_g


def stance_applied_force(F_p: jnp.ndarray, F_g: jnp.ndarray, p: Params, M: Any) -> jnp.ndarray:
    """Stance's ``F_app = F_p + M g + F_g(-v)`` [N] (the foot at rest on the ground, ``w = -v``)."""
    return F_p + M * p.g + F_g


def ground_force(F_p: jnp.ndarray, F_f: jnp.ndarray, p: Params) -> jnp.ndarray:
    """``lambda = m g + F_f - F_p`` [N], the ground's force on the resting foot (stance)."""
    return p.m * p.g + F_f - F_p


def flight_stop_velocity(w: jnp.ndarray, v: jnp.ndarray, p: Params, M: Any) -> jnp.ndarray:
    """Body velocity after the piston hits a stop in flight, momentum kept:
    ``w+ = w- + m v- / (M + m)`` (and ``v+ = 0``)."""
    return w + p.m * v / (M + p.m)


def full_extension_velocity(w: jnp.ndarray, p: Params, M: Any) -> jnp.ndarray:
    """Velocity of the whole rig after a lift-off at full extension, momentum kept:
    ``w+ = M w- / (M + m)`` (and ``v+ = 0``); it loses ``mu w-^2 / 2``."""
    return M * w / (M + p.m)
