"""The CasADi/IPOPT cross-check: the smoothed problem (:mod:`tune.smooth`) solved twice, by
optax (JAX, ``lax.scan``) and by IPOPT (CasADi, ``Function.mapaccum`` over the same period
function), from the same start, with the same objective, constraint rows and RK4 steps.

The period is one source, :func:`tune.smooth.period` (the closed loop's own body,
:func:`pneuleg_jax.loop.body`, on the smoothed rig), evaluated with ``jax.numpy`` in one solver
and with CasADi SX symbols in the other; IPOPT gets exact first and second derivatives
(CasADi's AD; :func:`build_casadi` says why not a limited-memory Hessian). optax runs with
:data:`tune.crosscheck_run.SMOOTH_OPTIONS`.
"""

from __future__ import annotations

import time
from typing import NamedTuple

import numpy as np

from pneuleg_jax import Gains, Params, Scenario
from pneuleg_jax.xp import casadi_namespace

from . import optimize, smooth
from .objective import Weights, period_weights


def casadi_rhs(p: Params, sm: smooth.Smoothing):
    """CasADi ``Function`` ``f(x[6], u[2]) -> xdot[6]`` of :func:`tune.smooth.rhs`."""
    import casadi as ca

    xs = ca.SX.sym("x", 6)
    us = ca.SX.sym("u", 2)
    out = smooth.rhs(tuple(xs[i] for i in range(6)), us[0], us[1], p, sm, casadi_namespace())
    return ca.Function("rhs", [xs, us], [ca.vertcat(*out)])


class CasadiProblem(NamedTuple):
    solver: object  # casadi nlpsol
    fg: object  # casadi Function x -> (J, c)
    n_c: int
    warm_solver: object  # the same NLP, IPOPT warm-started (a restart at a given point)


def build_casadi(
    p: Params,
    sc: Scenario,
    n: int,
    sm: smooth.Smoothing,
    w: Weights,
    shared: bool,
    Tc: float,
    x_ref: np.ndarray,
    w_reg: float = optimize.W_REG,
) -> CasadiProblem:
    """The smoothed problem as a CasADi NLP: ``min J(x) + w_reg |x - x_ref|^2 s.t. c_n(x) <= 0``,
    n = 1..N (the same as :func:`jax_problem` under :func:`tune.optimize.regularized`)."""
    import casadi as ca

    xp = casadi_namespace()
    nx = 4 if shared else 6
    xs = ca.SX.sym("x", nx)
    g = optimize.to_gains([xs[i] for i in range(nx)], shared, Tc, exp=ca.exp)
    carry = ca.SX.sym("carry", 8)
    wt = ca.SX.sym("w", 4)
    new, (cost, c, _) = smooth.period(
        [carry[i] for i in range(8)], [wt[i] for i in range(4)], p, g, sc, sm, w, xp
    )
    F = ca.Function("period", [carry, wt, xs], [ca.vertcat(*new), ca.vertcat(cost, c)])
    roll = F.mapaccum("roll", n)
    init = ca.Function("init", [xs], [ca.vertcat(*smooth.initial_carry(p, g, sc))])

    X = ca.MX.sym("X", nx)
    W = ca.DM(period_weights(n, Tc, w))
    _, out = roll(init(X), W, ca.repmat(X, 1, n))
    J = ca.sum2(out[0, :]) + w_reg * ca.sumsqr(X - ca.DM(np.asarray(x_ref, dtype=float)))
    cons = out[1, :].T
    fg = ca.Function("fg", [X], [J, cons])
    # The exact Hessian of the Lagrangian (CasADi's forward-over-adjoint AD through the
    # mapaccum: a few directions, the NLP has only 4 or 6 unknowns). With IPOPT's
    # limited-memory quasi-Newton approximation instead, at 400 periods: shared gains stopped
    # 11 % off in Kd after 241 iterations, separate gains ended in Infeasible_Problem_Detected
    # at a feasible point (its restoration phase failed on the poor curvature model of 400
    # nearly active rows); exact: Solve_Succeeded in 32 iterations (shared).
    opts = {
        "ipopt.hessian_approximation": "exact",
        "ipopt.tol": 1e-10,
        "ipopt.acceptable_tol": 1e-8,
        "ipopt.max_iter": 300,
        "ipopt.print_level": 0,
        "print_time": False,
    }
    nlp = {"x": X, "f": J, "g": cons}
    solver = ca.nlpsol("tune", "ipopt", nlp, opts)
    # A restart at another solver's optimum: a small initial barrier parameter and bound push,
    # so IPOPT starts at that point instead of first moving into the interior (with the cold
    # options it left a feasible, better point it was given and went back to its own optimum).
    warm = {
        "ipopt.warm_start_init_point": "yes",
        "ipopt.mu_init": 1e-8,
        "ipopt.warm_start_bound_push": 1e-9,
        "ipopt.warm_start_mult_bound_push": 1e-9,
    }
    warm_solver = ca.nlpsol("tune_warm", "ipopt", nlp, {**opts, **warm})
    return CasadiProblem(solver, fg, n, warm_solver)


class IpoptResult(NamedTuple):
    x: np.ndarray
    J: float
    c_max: float
    iterations: int
    wall_s: float
    status: str
    success: bool


def solve_ipopt(prob: CasadiProblem, x0: np.ndarray, warm: bool = False) -> IpoptResult:
    """Solve with IPOPT from ``x0`` (scaled variables); ``warm``: start at ``x0`` itself (see
    :func:`build_casadi`)."""
    start = time.perf_counter()
    solver = prob.warm_solver if warm else prob.solver
    # Bounds only keep IPOPT's trial steps out of exp() overflow; the optimum lies inside.
    lbx = np.where(np.arange(x0.size) < x0.size - 2, -4.0, -50.0)
    sol = solver(x0=x0, lbg=-np.inf, ubg=0.0, lbx=lbx, ubx=-lbx)
    wall = time.perf_counter() - start
    stats = solver.stats()
    x = np.asarray(sol["x"]).ravel()
    J, c = prob.fg(x)
    return IpoptResult(
        x,
        float(J),
        float(np.max(np.asarray(c))),
        int(stats.get("iter_count", -1)),
        wall,
        str(stats.get("return_status", "")),
        bool(stats.get("success", False)),
    )


def jax_problem(
    p: Params, sc: Scenario, n: int, sm: smooth.Smoothing, w: Weights, shared: bool, Tc: float
):
    """``fc(x) -> (J, c)`` of the same smoothed problem in JAX (unregularised)."""

    def fc(x):
        g = optimize.to_gains(x, shared, Tc)
        J, c, _ = smooth.rollout_jax(p, g, sc, n, sm, w)
        return J, c

    return fc


def agreement(x_a: np.ndarray, J_a: float, x_b: np.ndarray, J_b: float, shared: bool, Tc: float):
    """Relative differences of two optima: objective, and each gain (offsets relative to the
    larger magnitude, at least 0.1 J: an offset near 0 has no relative precision)."""
    ga = optimize.to_gains(x_a, shared, Tc, exp=np.exp)
    gb = optimize.to_gains(x_b, shared, Tc, exp=np.exp)
    rel = {}
    for f in Gains._fields[:-1]:
        a, b = float(getattr(ga, f)), float(getattr(gb, f))
        floor = 0.1 if f.startswith("dE") else 0.0
        rel[f] = abs(a - b) / max(abs(a), abs(b), floor)
    return {"objective": abs(J_a - J_b) / max(abs(J_a), abs(J_b)), "gains": rel}


def smoothing_effect(p: Params, g: Gains, sc: Scenario, n: int, sm: smooth.Smoothing, st) -> dict:
    """The smoothed plant against the exact one for the same gains: final position, largest
    position difference over the run, and the creep left at the end (|v| of the smoothed
    piston, which the exact model holds at 0 once stuck)."""
    from pneuleg_jax import closed_loop

    xs = smooth.smoothed_states(p, g, sc, n, sm)
    tr = closed_loop(p, g, sc, n, st)
    z_ex = np.asarray(tr.z)
    return {
        "final_z_exact_mm": float(z_ex[-1] * 1e3),
        "final_z_smoothed_mm": float(xs[-1, 0] * 1e3),
        "max_abs_dz_mm": float(np.max(np.abs(xs[:, 0] - z_ex)) * 1e3),
        "final_v_smoothed_mmps": float(xs[-1, 1] * 1e3),
        "final_v_exact_mmps": float(np.asarray(tr.v)[-1] * 1e3),
    }
