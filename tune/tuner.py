"""The tuning problems on the exact model (``pneuleg_jax.closed_loop``): nominal and robust."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pneuleg_jax import Gains, Params, Scenario, Settings, closed_loop, summarize

from . import optimize
from .objective import MARGIN_MM, Weights, evaluate_exact, evaluate_trajectory

ROBUST_FIELDS = ("Fc", "Fs", "Bv", "ps")
"""Parameters varied in the robust mode (the paper's friction and supply fluctuations)."""


def nominal_problem(p: Params, sc: Scenario, n: int, st: Settings, w: Weights, shared: bool, Tc):
    """``fc(x) -> (J, c)`` of the nominal problem on the exact model."""

    def fc(x):
        g = optimize.to_gains(x, shared, Tc)
        ev = evaluate_exact(p, g, sc, n, st, w)
        return ev.J, ev.c

    return fc


def sample_params(
    p: Params, n: int, spread: float, key: jax.Array, corners: bool = False
) -> Params:
    """``n`` plants with ``Fc Fs Bv ps`` drawn independently, uniform in ``(1 +- spread)`` times
    their nominal values (a pytree of ``(n,)`` arrays; other fields broadcast).

    ``corners``: the first ``min(n, 16)`` samples are the box's 16 corners instead (every
    combination of ``1 +- spread``), the rest random. The overshoot is worst in a corner (the
    low-friction one) and the rest error in another (the high-friction one); random samples
    only approach them, so a tuner that never saw the corners leaves fresh samples beyond its
    worst case (measured: tuned on 64 random samples, 14 of 1000 fresh ones overshot, up to
    0.12 mm)."""
    keys = jax.random.split(key, len(ROBUST_FIELDS))
    values = {f: jnp.full(n, float(v)) for f, v in zip(p._fields, p, strict=True)}
    n_corner = min(n, 2 ** len(ROBUST_FIELDS)) if corners else 0
    bits = (np.arange(n_corner)[:, None] >> np.arange(len(ROBUST_FIELDS))[None, :]) & 1
    for j, (f, k) in enumerate(zip(ROBUST_FIELDS, keys, strict=True)):
        u = jax.random.uniform(k, (n - n_corner,), minval=-spread, maxval=spread)
        u = jnp.concatenate([jnp.asarray(spread * (2.0 * bits[:, j] - 1.0)), u])
        values[f] = float(getattr(p, f)) * (1.0 + u)
    return Params(**values)


def tail_mean(values: jnp.ndarray, alpha: float) -> jnp.ndarray:
    """CVaR: mean of the worst ``ceil((1 - alpha) n)`` values (``alpha = 1``: the maximum)."""
    n = values.shape[0]
    k = max(1, int(np.ceil((1.0 - alpha) * n - 1e-9)))
    return jnp.mean(jax.lax.top_k(values, k)[0])


def batched_settings(st: Settings) -> Settings:
    """``st`` with the AD mode for a gradient of a *vmapped* rollout: ``ad="native"`` with each
    period checkpointed. The values are the same (only the derivative's code path differs).

    Why: the default ``ad="jacobian"`` (a period's forward-mode Jacobian over ~35 input
    directions, stored and transposed in reverse mode) is the cheaper one for a single rollout,
    but under ``vmap`` its reverse pass collapses: 8 vmapped samples took hundreds of times
    longer per call than 64 with ``ad="native"``; that, not the horizon, kept 64 robust samples
    from finishing."""
    return dataclasses.replace(st, ad="native", checkpoint=True)


def robust_problem(
    ps: Params, sc: Scenario, n: int, st: Settings, w: Weights, shared: bool, Tc, alpha: float
):
    """``fc(x) -> (J, c)``: the tail mean of the samples' objectives, every sample's rows.
    The rollouts run with :func:`batched_settings` of ``st`` (same values, a gradient that
    vectorises)."""
    st = batched_settings(st)

    def one(p, g):
        ev = evaluate_exact(p, g, sc, n, st, w)
        return ev.J, ev.c

    def fc(x):
        g = optimize.to_gains(x, shared, Tc)
        J, c = jax.vmap(one, in_axes=(0, None))(ps, g)
        return tail_mean(J, alpha), c

    return fc


class Check(NamedTuple):
    """The exact model's verdict on a set of gains."""

    J: float
    parts: list
    c_max_mm: float  # max d (z_n - z_d) [mm], margin not included
    feasible: bool  # no sample past z_d
    summary: dict


def check_exact(p: Params, g: Gains, sc: Scenario, n: int, st: Settings, w: Weights) -> Check:
    """Objective, constraint and summary of ``g`` on the exact model (nominal)."""
    traj = closed_loop(p, g, sc, n, st)
    ev = evaluate_trajectory(traj, p, g, sc, w, margin_mm=0.0)
    c_max = float(jnp.max(ev.c))
    s = {k: float(v) for k, v in summarize(traj, sc).items()}
    return Check(float(ev.J), [float(v) for v in ev.parts], c_max, c_max <= 0.0, s)


def gains_dict(g: Gains) -> dict:
    return {f: float(v) for f, v in zip(g._fields, g, strict=True)}


def tune(
    fc: Callable, g0: Gains, shared: bool, log: Callable[[str], None] | None = None, **kw
) -> tuple[Gains, optimize.Result]:
    """Run :func:`tune.optimize.solve` from ``g0``; returns the gains and the raw result."""
    kw.setdefault("c_tol", 0.2 * MARGIN_MM)
    res = optimize.solve(fc, optimize.from_gains(g0, shared), log=log, **kw)
    return optimize.to_gains(res.x, shared, float(g0.Tc), exp=np.exp), res


__all__ = ["MARGIN_MM", "check_exact", "nominal_problem", "robust_problem", "sample_params"]
