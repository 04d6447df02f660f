"""The integrator of one substep: exponential RK4 (ETDRK4) with the chambers' stiff part exact.

:func:`etdrk4` is Cox and Matthews' fourth-order exponential Runge-Kutta step for ``dx/dt =
f(x)`` split into a diagonal linear part ``lam * x`` and the rest; :func:`stiff_part` gives
``f(x)`` and that linear part for the plant's state (the chamber pressures, :data:`STIFF`).
Written for any state NamedTuple, so the clamped cylinder and the hopping rig
(:mod:`pneuleg_jax.plant`, :mod:`pneuleg_jax.hopping_plant`) share it.
"""

from __future__ import annotations

import math
from typing import Any

import jax
import jax.numpy as jnp


def phi123(z: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray, jnp.ndarray]:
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


def etdrk4(x: Any, k1: Any, h: jnp.ndarray, f, lam: tuple) -> Any:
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
        p1, p2, p3 = phi123(z)
        ph1, _, _ = phi123(0.5 * z)
        E.append(jnp.exp(z))
        Eh.append(jnp.exp(0.5 * z))
        qh.append(0.5 * h * ph1)
        b1.append(h * (p1 - 3.0 * p2 + 4.0 * p3))
        b23.append(h * (2.0 * p2 - 4.0 * p3))
        b4.append(h * (4.0 * p3 - p2))

    def N(y, fy):
        return [fi if li is None else fi - li * yi for fi, li, yi in zip(fy, lam, y, strict=True)]

    S = type(x)
    n0 = N(x, k1)
    a = S(*(e * xi + q * ni for e, xi, q, ni in zip(Eh, x, qh, n0, strict=True)))
    na = N(a, f(a))
    b = S(*(e * xi + q * ni for e, xi, q, ni in zip(Eh, x, qh, na, strict=True)))
    nb = N(b, f(b))
    c = S(
        *(
            e * ai + q * (2.0 * nbi - n0i)
            for e, ai, q, nbi, n0i in zip(Eh, a, qh, nb, n0, strict=True)
        )
    )
    nc = N(c, f(c))
    return S(
        *(
            e * xi + c1 * u + c2 * (v + w) + c4 * y
            for e, xi, c1, c2, c4, u, v, w, y in zip(E, x, b1, b23, b4, n0, na, nb, nc, strict=True)
        )
    )


STIFF = ("p1", "p2")  # the state's fields with a stiff linear part (the chamber pressures)


def stiff_part(x: Any, f) -> tuple[Any, tuple]:
    """``f(x)`` and the diagonal stiff linear part for :func:`etdrk4`: each chamber's
    ``d(dp_i/dt)/dp_i`` (one forward-mode pass: ``dp_1/dt`` does not depend on ``p_2`` nor the
    reverse), clipped to <= 0; ``None`` (no linear part) for the others, which are not stiff
    at a step of ``Tc/2`` (the spool lag has ``h/tau_v`` of about 0.1). ``x`` is any state
    NamedTuple with fields ``p1 p2``."""
    tangent = type(x)(
        *(jnp.full_like(xi, 1.0 if f in STIFF else 0.0) for f, xi in zip(x._fields, x, strict=True))
    )
    fx, d = jax.jvp(f, (x,), (tangent,))
    return fx, tuple(
        jnp.minimum(getattr(d, name), 0.0) if name in STIFF else None for name in x._fields
    )
