"""The two cylinder chambers: volumes, gas temperature and pressure dynamics (paper eq. 3, 5).

Assumptions (paper section 2): ideal gas, quasi-static, adiabatic chambers (no heat exchange),
no leakage (MODEL.md; a laminar leak to the atmosphere, :func:`leak_flow`, is there for the
identification's leak test and for rigs known to leak, off by default). Pressures here are
absolute [Pa]. Written over an optional array namespace ``xp``
(:mod:`pneuleg_jax.xp`, default ``jax.numpy``).
"""

from __future__ import annotations

import jax.numpy as jnp

from .constants import P_ATM
from .params import Params
from .xp import JNP


def volumes(z: jnp.ndarray, p: Params) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Chamber volumes [m^3]: upper ``V1 = A (s - z + z10)``, lower ``V2 = A (z + z20)``
    (arithmetic only: any backend)."""
    return p.A * (p.s - z + p.z10), p.A * (z + p.z20)


def sqrt_temperature(p_i: jnp.ndarray, p: Params, xp=JNP) -> jnp.ndarray:
    """``sqrt(T_i)`` [sqrt(K)] of a chamber at absolute ``p_i``: adiabatic
    ``T_i = T_s (p_i / p_s)^((k-1)/k)`` with absolute supply pressure (eq. 5)."""
    ratio = xp.maximum(p_i, 1.0) / (p.ps + P_ATM)
    # exp(a log r) rather than r**a: XLA:CPU vectorises exp and log but calls pow per element
    # (about 3x slower under vmap).
    return xp.sqrt(p.Ts) * xp.exp((p.k - 1.0) / (2.0 * p.k) * xp.log(ratio))


def leak_flow(p_i: jnp.ndarray, G_i: jnp.ndarray) -> jnp.ndarray:
    """Mass flow [kg/s] out of a chamber at absolute ``p_i`` through a laminar leak of
    conductance ``G_i`` [kg/(s Pa)] to the atmosphere: ``G_i (p_i - p_atm)`` (past the rod and
    piston seals and the fittings; negative below the atmosphere). Not in MODEL.md, whose
    chambers are sealed: ``Params.G1 = G2 = 0`` by default, and then the flow is exactly 0.
    Its gas leaves at the chamber's temperature, as the valve's outflow
    (:func:`pressure_rate`'s ``q_out``)."""
    return G_i * (p_i - P_ATM)


def pressure_rate(
    p_i: jnp.ndarray,
    V_i: jnp.ndarray,
    dV_i: jnp.ndarray,
    q_in: jnp.ndarray,
    q_out: jnp.ndarray,
    sqrt_T_i: jnp.ndarray,
    p: Params,
) -> jnp.ndarray:
    """``dp_i/dt`` [Pa/s] = ``k R (T_s q_in - T_i q_out) / V_i - k p_i (dV_i/dt) / V_i`` (eq. 3,
    with MODEL.md's volume in both terms; arithmetic only: any backend)."""
    enthalpy = p.Ts * q_in - sqrt_T_i**2 * q_out
    return p.k * (p.R * enthalpy - p_i * dV_i) / V_i
