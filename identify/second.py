"""The same objective by ``scipy.optimize.least_squares``: the second opinion."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from pneuleg_jax import Params

from .curvature import _one
from .jacobian import jacobian_b, residuals_b
from .model import N_PRIOR, _arrays
from .segments import N_LOCAL, Config, Segments


def second_opinion(
    w0: np.ndarray,
    segs: Segments,
    base: Params,
    cfg: Config,
    *,
    deltas0: np.ndarray | None = None,
    max_nfev: int = 200,
):
    """The same objective by ``scipy.optimize.least_squares`` (trust-region reflective with LSMR
    on the same Jacobian, sparse), started from ``w0`` with the locals ``deltas0`` (default:
    at their measurements, ``delta = 0``) and the friction modes of ``segs`` (the primary
    fit's).

    Returns ``(w, deltas, cost, scipy_result)``."""
    import scipy.optimize

    arrs = _arrays(segs)
    n = len(cfg.free)
    S, R = segs.z.shape[0], 3 * segs.z.shape[1] + N_PRIOR

    def split(x):
        return jnp.asarray(x[:n]), jnp.asarray(x[n:].reshape(S, N_LOCAL))

    def fun(x):
        return np.asarray(residuals_b(*_one(*split(x), segs), arrs, base, cfg)).ravel()

    import scipy.sparse

    # Sparsity: every residual depends on the globals and on its own segment's locals.
    rows_g = np.repeat(np.arange(S * R), n)
    cols_g = np.tile(np.arange(n), S * R)
    rows_l = np.repeat(np.arange(S * R), N_LOCAL)
    cols_l = (n + np.repeat(np.arange(S), R)[:, None] * N_LOCAL + np.arange(N_LOCAL)).ravel()
    rows = np.concatenate([rows_g, rows_l])
    cols = np.concatenate([cols_g, cols_l])

    def jac(x):
        _, Jg, Jl = jacobian_b(*_one(*split(x), segs), arrs, base, cfg)
        vals = np.concatenate([np.asarray(Jg).ravel(), np.asarray(Jl).ravel()])
        return scipy.sparse.csr_matrix((vals, (rows, cols)), shape=(S * R, n + S * N_LOCAL))

    d0 = np.zeros((S, N_LOCAL)) if deltas0 is None else np.asarray(deltas0)
    x0 = np.concatenate([np.asarray(w0), d0.ravel()])
    res = scipy.optimize.least_squares(
        fun,
        x0,
        jac=jac,
        method="trf",
        x_scale="jac",
        tr_solver="lsmr",
        ftol=1e-12,
        xtol=1e-10,
        gtol=1e-10,
        max_nfev=max_nfev,
    )
    w, d = split(res.x)
    return np.asarray(w), np.asarray(d), float(res.cost), res
