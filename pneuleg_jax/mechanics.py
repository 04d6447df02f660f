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
    F_app: jnp.ndarray, v: jnp.ndarray, d: jnp.ndarray, p: Params
) -> jnp.ndarray:
    """``dv/dt`` [m/s^2] while sliding in direction ``d``: ``(F_app - F_c d - B_v v) / m``."""
    return (F_app - p.Fc * d - p.Bv * v) / p.m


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
    F_app: jnp.ndarray, dF_app: jnp.ndarray, z: jnp.ndarray, p: Params
) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Predicted time [s] until a stuck piston breaks away, and the direction it then slides.

    ``F_app`` is extrapolated linearly with its rate ``dF_app`` [N/s]; 0 if it already exceeds
    the break-away force, ``inf`` if it is not heading there."""
    f_b = break_force(p)
    t_up = jnp.where(F_app > f_b, 0.0, _safe_div(f_b - F_app, dF_app, dF_app > 0.0))
    t_down = jnp.where(F_app < -f_b, 0.0, _safe_div(-f_b - F_app, dF_app, dF_app < 0.0))
    t_up = jnp.where(z < p.s, t_up, _INF)
    t_down = jnp.where(z > 0.0, t_down, _INF)
    return jnp.minimum(t_up, t_down), jnp.where(t_up <= t_down, 1.0, -1.0)


def time_to_rest(v: jnp.ndarray, a: jnp.ndarray, d: jnp.ndarray) -> jnp.ndarray:
    """Predicted time [s] until a piston sliding in direction ``d`` at ``v`` with acceleration
    ``a`` comes to rest (constant ``a``); 0 if it already moves against ``d``."""
    t = _safe_div(-v, a, d * a < 0.0)
    return jnp.where(d * v < 0.0, 0.0, t)


def time_to_stop(
    z: jnp.ndarray, v: jnp.ndarray, a: jnp.ndarray, d: jnp.ndarray, p: Params
) -> jnp.ndarray:
    """Predicted time [s] until a piston sliding in direction ``d`` reaches the stop ahead of it,
    from ``z + v t + a t^2 / 2`` (the root taken in its cancellation-free form)."""
    gap = jnp.where(d > 0.0, p.s - z, -z)  # signed distance to the stop, sign d
    disc = v * v + 2.0 * a * gap
    reaches = disc > 0.0
    den = v + d * jnp.sqrt(jnp.where(reaches, disc, 1.0))
    t = _safe_div(2.0 * gap, den, reaches & (d * den > 0.0))
    return jnp.maximum(t, 0.0)
