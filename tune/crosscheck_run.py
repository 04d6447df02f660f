"""The cross-check as the ``tune`` command runs it: both solvers on the smoothed problem, their
agreement, the smoothed optima re-checked on the exact model, and the smoothing's effect."""

from __future__ import annotations

import time

import numpy as np

from pneuleg_jax import Gains, Params, Scenario, Settings

from . import crosscheck, optimize, smooth, tuner
from .objective import Weights

OBJECTIVE_TOL = 0.01  # the acceptance: 1 % in objective
GAIN_TOL = 0.05  # and 5 % in every gain

SMOOTH_OPTIONS = {
    "n_outer": 20,
    "n_inner": 50,
    "ftol": 1e-12,
    "xtol": 1e-10,
    "c_tol": 1e-7,
    "max_evals": 1500,
}
"""optax's settings on the smoothed problem: every augmented-Lagrangian round solved to
convergence, feasibility to 1e-7 mm (IPOPT ends at 1e-8). The smoothed objective has no event
kinks, so the tight tolerances are reachable (the exact model's :func:`tune.api.exact_options`
are looser); with the exact model's looser ones the first round stopped early and its
multipliers sent the search to a worse feasible point than IPOPT's."""


def _ipopt_line(r) -> str:
    return f"  IPOPT: {r.status}, J = {r.J:.6g}, {r.iterations} iterations, {r.wall_s:.1f} s"


def _within(agree: dict) -> bool:
    return agree["objective"] <= OBJECTIVE_TOL and max(agree["gains"].values()) <= GAIN_TOL


def run(
    p: Params,
    g0: Gains,
    sc: Scenario,
    n: int,
    st: Settings,
    w: Weights,
    shared: bool,
    sm: smooth.Smoothing | None = None,
    log=None,
) -> dict:
    """Solve the smoothed problem with optax and with IPOPT from ``g0``; compare (JSON-ready).
    ``sm`` defaults to :func:`tune.smooth.for_settings` of ``st``: the smoothed plant runs the
    exact model's flow form and substeps, so both solvers' optima are re-checked on the plant
    they were tuned for."""
    sm = sm or smooth.for_settings(st)  # the exact model's flow form, pr_lam and n_sub
    Tc = float(g0.Tc)
    x0 = optimize.from_gains(g0, shared)
    if log:
        log("tune: cross-check, smoothed plant: IPOPT (CasADi)")
    t = time.perf_counter()
    prob = crosscheck.build_casadi(p, sc, n, sm, w, shared, Tc, x0)
    build_s = time.perf_counter() - t
    ip = crosscheck.solve_ipopt(prob, x0)
    if log:
        log(_ipopt_line(ip))
        log("tune: cross-check, smoothed plant: optax (JAX)")
    fc = optimize.regularized(crosscheck.jax_problem(p, sc, n, sm, w, shared, Tc), x0)
    jr = optimize.solve(fc, x0, log=log, **SMOOTH_OPTIONS)
    first = crosscheck.agreement(jr.x, jr.J, ip.x, ip.J, shared, Tc)
    ip_runs, jr_runs = [ip], [jr]
    if not _within(first):
        # The problem is not convex: from one start, the two local solvers can end in different
        # local minima (measured: 120 periods, separate gains, optax J 1.162, IPOPT 1.204).
        # Each is restarted (warm) from the other's optimum, and each solver's better end point
        # is compared: a point both solvers return is a local optimum of both. Where they still
        # differ in the gains, the optimum is a flat valley (the same 120-period case: after the
        # restart the objectives agree to 2e-4, the gains to 22 %), and the report says so.
        if log:
            log("tune: cross-check: optima differ; each solver restarted from the other's")
        ip_runs.append(crosscheck.solve_ipopt(prob, jr.x, warm=True))
        if log:
            log(_ipopt_line(ip_runs[-1]))
        jr_runs.append(optimize.solve(fc, ip.x, log=log, **SMOOTH_OPTIONS))
    ip = min((r for r in ip_runs if r.success), key=lambda r: r.J, default=ip_runs[0])
    jr = min((r for r in jr_runs if r.feasible), key=lambda r: r.J, default=jr_runs[0])
    agree = crosscheck.agreement(jr.x, jr.J, ip.x, ip.J, shared, Tc)
    g_ip = optimize.to_gains(ip.x, shared, Tc, exp=np.exp)
    g_jx = optimize.to_gains(jr.x, shared, Tc, exp=np.exp)
    ok = _within(agree)

    def exact(g):
        ch = tuner.check_exact(p, g, sc, n, st, w)
        return {"objective": ch.J, "feasible": ch.feasible, "summary": ch.summary}

    return {
        "smoothing": sm._asdict(),
        "ipopt": {
            "gains": tuner.gains_dict(g_ip),
            "objective_regularized": ip.J,
            "max_constraint_mm": ip.c_max,
            "iterations": ip.iterations,
            "wall_s": ip.wall_s,
            "build_s": build_s,
            "status": ip.status,
            "on_exact_model": exact(g_ip),
        },
        "optax": {
            "gains": tuner.gains_dict(g_jx),
            "objective_regularized": jr.J,
            "max_constraint_mm": jr.c_max,
            "feasible": jr.feasible,
            "iterations": jr.iterations,
            "evaluations": jr.evaluations,
            "wall_s": jr.wall_s,
            "on_exact_model": exact(g_jx),
        },
        "relative_difference": agree,
        "first_pass": {
            "ipopt_objective": ip_runs[0].J,
            "ipopt_status": ip_runs[0].status,
            "optax_objective": jr_runs[0].J,
            "relative_difference": first,
        },
        "cross_started": len(ip_runs) > 1,
        "ipopt_runs": [{"J": r.J, "status": r.status, "iterations": r.iterations} for r in ip_runs],
        "optax_runs": [{"J": r.J, "feasible": r.feasible, "wall_s": r.wall_s} for r in jr_runs],
        "agree_within_1pct_objective_5pct_gains": bool(ok),
        "smoothing_effect_at_optax_optimum": crosscheck.smoothing_effect(p, g_jx, sc, n, sm, st),
        "smoothing_effect_at_paper_gains": crosscheck.smoothing_effect(p, g0, sc, n, sm, st),
    }
