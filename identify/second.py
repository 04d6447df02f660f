"""The same objective by ``scipy.optimize.least_squares``: the second opinion, its two runs, the
adoption of a lower optimum it finds, and its summary in ``identification.json``."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from pneuleg_jax import Params

from .coords import values_of
from .curvature import _one
from .jacobian import jacobian_b, residuals_b
from .lm import FitResult, continue_at_limit, levenberg_marquardt
from .model import N_PRIOR, _arrays
from .segments import N_LOCAL, Config, Segments

LOWER_COST_TOL = 1e-3
"""A second-solver cost below the first fit's by more than this (relative) is reported."""
AGREE_TOL = 0.01  # the second solver must agree within 1 % on every parameter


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


def runs(fr: FitResult, w_base, segs: Segments, base: Params, cfg: Config, max_nfev: int):
    """``scipy.optimize.least_squares`` from two starts: the fit's optimum, locals included
    (does another solver find a descent from it? Its result is the one compared), and the
    given parameters with the locals at the measurements (independent of the fit's path)."""
    out: list[dict] = []
    for label, w0, d0 in (
        ("first fit's optimum", fr.w, fr.deltas),
        ("given parameters", w_base, None),
    ):
        w2, d2, c2, res2 = second_opinion(w0, segs, base, cfg, deltas0=d0, max_nfev=max_nfev)
        out.append(
            {
                "start": label,
                "values": values_of(w2, cfg.free),
                "cost": c2,
                "nfev": int(res2.nfev),
                "status": int(res2.status),
                "message": str(res2.message),
                "w": w2,
                "deltas": d2,
            }
        )
    return out


def consult(fr: FitResult, w_base, segs: Segments, base: Params, cfg: Config, max_nfev: int,
            iters: int) -> tuple[FitResult, list[dict], dict | None]:  # fmt: skip
    """The second opinion's :func:`runs` on the fit ``fr``. Where one ends at a lower cost (by
    ``LOWER_COST_TOL``), Levenberg-Marquardt (``iters``, continued where it stops on its limit:
    :func:`identify.lm.continue_at_limit`) goes on from there and, if it gets lower, its result
    replaces ``fr`` and the runs are repeated. Returns ``(fit, runs,
    adopted)``, ``adopted`` None or the lower optimum's start and costs."""
    runs_ = runs(fr, w_base, segs, base, cfg, max_nfev)
    adopted = None
    low = min(runs_, key=lambda q: q["cost"])
    if low["cost"] < fr.cost * (1.0 - LOWER_COST_TOL):
        # The second solver found a lower optimum (the stick-slip cost has many close
        # ones): Levenberg-Marquardt goes on from there, and the check is repeated.
        new = levenberg_marquardt(
            low["w"][None], low["deltas"][None], np.asarray(fr.rest)[None], segs, base,
            cfg, max_iter=iters,
        )[0]  # fmt: skip
        new = continue_at_limit(new, segs, base, cfg, iters)
        if new.cost < fr.cost:
            adopted = {"from": low["start"], "cost_before": fr.cost, "cost": new.cost}
            fr = new._replace(iterations=fr.iterations + new.iterations, cost0=fr.cost0)
            runs_ = runs(fr, w_base, segs, base, cfg, max_nfev)
    return fr, runs_, adopted


def summary(runs_: list[dict], values: dict[str, float], free: tuple[str, ...],
            adopted: dict | None, cost: float) -> tuple[dict, list[str]]:  # fmt: skip
    """``identification.json``'s "second_opinion" from :func:`consult`'s runs against the
    fit's ``values`` and ``cost``, and the fit's problems it shows (a disagreement, a lower
    cost)."""
    problems = []
    runs_ = [{k: v for k, v in q.items() if k not in ("w", "deltas")} for q in runs_]
    pick = runs_[0]
    v2, c2 = pick["values"], pick["cost"]
    c_low = min(run["cost"] for run in runs_)
    rel = {n: abs(v2[n] - values[n]) / abs(values[n]) for n in free}
    agree = max(rel.values()) <= AGREE_TOL
    second = {
        "solver": "scipy.optimize.least_squares (trf, LSMR trust-region solves; the same"
        " residuals, finite-difference Jacobian and friction modes), from two starts; the"
        " values compared are those from the first fit's optimum",
        "values": v2,
        "cost": c2,
        "runs": runs_,
        "lowest_cost": c_low,
        "relative_difference": rel,
        "max_relative_difference": max(rel.values()),
        "agree_within_1pct": agree,
        "adopted_lower_optimum": adopted,
    }
    if not agree:
        worst = max(rel, key=rel.get)
        problems.append(
            f"the second solver disagrees: {worst} = {v2[worst]:.6g} against"
            f" {values[worst]:.6g} ({rel[worst]:.2%} > {AGREE_TOL:.0%})"
        )
    if c_low < cost * (1.0 - LOWER_COST_TOL):
        problems.append(
            f"the second solver found a lower cost ({c_low:.6g} against {cost:.6g}):"
            " the first fit did not reach the best optimum"
        )
    return second, problems
