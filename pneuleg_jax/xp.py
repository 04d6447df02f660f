"""The array namespace the physics is written over (the ``xp`` idea of the Python array API).

Every physical equation (:mod:`~pneuleg_jax.flow`, :mod:`~pneuleg_jax.valve`,
:mod:`~pneuleg_jax.chamber`, :func:`~pneuleg_jax.mechanics.applied_force`, the controller's
energies and PD law) takes an optional ``xp`` and calls only these names on it:

    asarray where sqrt exp log tanh maximum minimum abs clip sum

``xp`` defaults to ``jax.numpy`` itself (the exact plant: nothing in between, so its path is the
plain ``jnp`` code). :func:`casadi_namespace` maps the same names to CasADi's primitives, so the
smoothed plant that IPOPT solves (:mod:`tune.smooth`) evaluates the very same equations on SX/MX
symbols. Anything an equation needs beyond this list is added here, for both backends, and tested
on both (``tests/test_xp.py``).
"""

from __future__ import annotations

from types import SimpleNamespace

import jax.numpy as jnp

JNP = jnp
"""The default namespace: ``jax.numpy``."""

NAMES = (
    "asarray",
    "where",
    "sqrt",
    "exp",
    "log",
    "tanh",
    "maximum",
    "minimum",
    "abs",
    "clip",
    "sum",
)
"""What the physics may call on ``xp``."""


def casadi_namespace() -> SimpleNamespace:
    """The names of :data:`NAMES` over CasADi (imported here, lazily: only the cross-check and
    its benchmark need it). ``where`` is ``if_else``, which selects rather than blends, so a
    NaN in the branch not taken does not leak into the value."""
    import casadi as ca

    return SimpleNamespace(
        asarray=lambda x: x,
        where=lambda c, a, b: ca.if_else(c, a, b),
        sqrt=ca.sqrt,
        exp=ca.exp,
        log=ca.log,
        tanh=ca.tanh,
        maximum=ca.fmax,
        minimum=ca.fmin,
        abs=ca.fabs,
        clip=lambda x, lo, hi: ca.fmin(ca.fmax(x, lo), hi),
        sum=lambda x: ca.sum1(ca.sum2(x)),
    )
