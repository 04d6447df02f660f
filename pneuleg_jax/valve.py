"""The FESTO MPYE proportional valve: command saturation, spool lag, port area (paper eq. 6-8),
and which reservoir the port joins to the chamber. Written over an optional array namespace
``xp`` (:mod:`pneuleg_jax.xp`, default ``jax.numpy``).
"""

from __future__ import annotations

import jax.numpy as jnp

from .constants import P_ATM, U_MAX, U_MIN
from .flow import FlowLaw, orifice_mass_flow
from .params import Params
from .xp import JNP


def saturate(u: jnp.ndarray, xp=JNP) -> jnp.ndarray:
    """Valve command clipped to the rated 0..10 V input (paper eq. 7) [V]."""
    return xp.clip(u, U_MIN, U_MAX)


def spool_rate(x_v: jnp.ndarray, u: jnp.ndarray, p: Params) -> jnp.ndarray:
    """``dx_v/dt`` [m/s] of the spool lag ``tau_v dx_v/dt = K_v (u - u_0) - x_v`` (eq. 6) for a
    saturated command ``u`` [V] (arithmetic only: any backend)."""
    return (p.Kv * (u - p.u0) - x_v) / p.tau_v


def spool_rest(u: jnp.ndarray, p: Params, xp=JNP) -> jnp.ndarray:
    """Spool position at rest for the command ``u`` [V] (saturated here) [m]."""
    return p.Kv * (saturate(u, xp) - p.u0)


def spool_held(x_v: jnp.ndarray, u: jnp.ndarray, Tc: float, p: Params, xp=JNP) -> jnp.ndarray:
    """Spool position [m] after ``Tc`` [s] with the command ``u`` [V] held, from ``x_v``: the
    lag (eq. 6) under a held voltage is linear, so the period is solved exactly
    (``exp(-Tc / tau_v)``); ``p.tau_v`` may be an array of lags."""
    target = spool_rest(u, p, xp)
    return target + xp.exp(-Tc / p.tau_v) * (x_v - target)


def port_flows(
    x_v: jnp.ndarray,
    p_i: jnp.ndarray,
    sqrt_T_i: jnp.ndarray,
    p: Params,
    law: FlowLaw,
    form: str,
    xp=JNP,
) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Mass flows ``(q_in, q_out)`` [kg/s] of a chamber at absolute ``p_i`` through its valve port.

    ``A_e = K_va x_v`` (eq. 8). ``A_e > 0`` joins the chamber to the supply (``p_s`` gauge, at
    ``T_s``), ``A_e < 0`` to the atmosphere. Air flows from the higher pressure to the lower one,
    so it also runs back into the supply line when the piston compresses a chamber above the
    supply, and in from the atmosphere when it draws the chamber below it. Air entering the
    chamber is at ``T_s`` (supply and atmosphere alike); air leaving it is at the chamber's ``T_i``.
    """
    area = p.Kva * x_v
    p_res = xp.where(area >= 0.0, p.ps + P_ATM, P_ATM)
    inflow = p_res >= p_i
    p_u = xp.where(inflow, p_res, p_i)
    p_d = xp.where(inflow, p_i, p_res)
    sqrt_T_u = xp.where(inflow, xp.sqrt(p.Ts), sqrt_T_i)
    q = orifice_mass_flow(xp.abs(area), p_u, sqrt_T_u, p_d, p.Cd, law, form, xp)
    return xp.where(inflow, q, 0.0), xp.where(inflow, 0.0, q)
