"""Mass flow through a valve port (paper eq. 4, in MODEL.md's two continuous forms).

    q = C_d |A_e| p_u / sqrt(T_u) * Phi(p_d / p_u)

Both forms have ``Phi ~ sqrt(1 - p_d/p_u)`` near ``p_d/p_u -> 1``: an infinite slope, which makes
the chamber ODE non-Lipschitz (explicit steps chatter around the supply pressure) and its
gradients infinite. The project follows ISO 6358-1:2013 in giving the last sliver of pressure
ratio, ``p_d/p_u > pr_lam``, a laminar law: ``sqrt(w)`` is replaced below ``w0 = w(pr_lam)`` by
the C1 polynomial ``w (3 - w/w0) / (2 sqrt(w0))``, linear in the pressure drop at ``w -> 0``.

Every function takes an optional array namespace ``xp`` (:mod:`pneuleg_jax.xp`, default
``jax.numpy``): the exact plant and the smoothed plant that CasADi evaluates share this code.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from .params import Params
from .xp import JNP


def _sqrt_laminar(w: jnp.ndarray, w0: float | jnp.ndarray, xp=JNP) -> jnp.ndarray:
    """``sqrt(w)`` for ``w >= w0``, its C1 laminar continuation (linear at 0) below."""
    # No clamp of w at 0: w >= 0 for pr <= 1 up to an ulp, and a max() would halve the gradient
    # at w = 0 (a chamber at exactly the reservoir's pressure).
    turbulent = xp.sqrt(xp.maximum(w, w0))  # the double-where keeps sqrt'(0) out of gradients
    laminar = w * (3.0 - w / w0) / (2.0 * xp.sqrt(w0))
    return xp.where(w >= w0, turbulent, laminar)


def phi_star(p: Params, xp=JNP) -> jnp.ndarray:
    """Sonic flow function ``Phi* = sqrt(k/R (2/(k+1))^((k+1)/(k-1)))`` [sqrt(K) s/m]."""
    k = p.k
    return xp.sqrt(k / p.R * (2.0 / (k + 1.0)) ** ((k + 1.0) / (k - 1.0)))


class FlowLaw(NamedTuple):
    """The constants of a flow form, computed once per rollout (outside its loop)."""

    phi_star: jnp.ndarray  # sonic flow function [sqrt(K) s/m]
    b: jnp.ndarray  # pressure ratio where the sonic branch ends [-]
    scale: jnp.ndarray  # factor in front of psi(w) on the subsonic branch [sqrt(K) s/m]
    w0: jnp.ndarray  # w at the laminar limit pr_lam [-]
    k: jnp.ndarray  # ratio of specific heats (the isentropic form's exponents) [-]


def flow_law(p: Params, form: str, pr_lam: float, xp=JNP) -> FlowLaw:
    """Constants of the ``form`` (``"iso6358"`` or ``"isentropic"``) for plant ``p``."""
    if form == "iso6358":
        law = FlowLaw(phi_star(p, xp), xp.asarray(p.b), phi_star(p, xp), xp.asarray(0.0), p.k)
    elif form == "isentropic":
        k = p.k
        b_star = (2.0 / (k + 1.0)) ** (k / (k - 1.0))
        law = FlowLaw(phi_star(p, xp), b_star, xp.sqrt(2.0 * k / (p.R * (k - 1.0))), 0.0, k)
    else:
        raise ValueError(f"flow form {form!r}: must be 'iso6358' or 'isentropic'")
    return law._replace(w0=_w(xp.asarray(pr_lam), law, form))


def _w(pr: jnp.ndarray, law: FlowLaw, form: str) -> jnp.ndarray:
    """The quantity under the subsonic branch's square root, 0 at ``pr = 1``."""
    if form == "iso6358":
        x = (pr - law.b) / (1.0 - law.b)
        return (1.0 - x) * (1.0 + x)  # 1 - x^2, accurate near x -> 1
    k = law.k
    return pr ** (2.0 / k) * (1.0 - pr ** ((k - 1.0) / k))


def phi(pr: jnp.ndarray, law: FlowLaw, form: str, xp=JNP) -> jnp.ndarray:
    """Flow function ``Phi(p_d/p_u)`` [sqrt(K) s/m] for a pressure ratio ``pr`` in (0, 1].

    ``iso6358``: ``Phi*`` up to ``b``, ``Phi* psi(1 - ((pr - b)/(1 - b))^2)`` above.
    ``isentropic``: ``Phi*`` up to ``b* = (2/(k+1))^(k/(k-1))``, above
    ``sqrt(2k/(R(k-1))) psi(pr^(2/k) - pr^((k+1)/k))`` (Saint-Venant-Wantzel)."""
    pr = xp.maximum(pr, 1e-12)  # pr <= 1 by construction: no upper clip (nor its gradient tie)
    subsonic = law.scale * _sqrt_laminar(_w(pr, law, form), law.w0, xp)
    return xp.where(pr <= law.b, law.phi_star, subsonic)


def orifice_mass_flow(
    area: jnp.ndarray,
    p_u: jnp.ndarray,
    sqrt_T_u: jnp.ndarray,
    p_d: jnp.ndarray,
    Cd: jnp.ndarray,
    law: FlowLaw,
    form: str,
    xp=JNP,
) -> jnp.ndarray:
    """Mass flow [kg/s] through an opening of area ``area`` >= 0 [m^2] from absolute ``p_u`` [Pa]
    at ``sqrt(T_u)`` [sqrt(K)] to ``p_d <= p_u`` [Pa] (paper eq. 4)."""
    return Cd * area * p_u / sqrt_T_u * phi(p_d / p_u, law, form, xp)
