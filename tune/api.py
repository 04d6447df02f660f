"""Tuning as a library call: ``tune_gains(params, scenario, ...) -> Tuning``.

The nominal search (two starts), the robust one (a tail mean over sampled plants, checked on
fresh ones and against the worst-case bound) and the CasADi cross-check, with the JSON-ready
record ``pneuleg tune`` writes as ``tuning.json``. Nothing here reads or writes files or knows
the command line: errors speak of this module's arguments (``rounds = 0: must be >= 1``), and a
search that ends infeasible or unconverged raises :class:`TuningError`.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pneuleg_jax import PAPER_GAINS, Gains, Params, Scenario, Settings, closed_loop, summarize
from pneuleg_jax.params import check_scenario

from . import bound, optimize, tuner
from .objective import MARGIN_MM, Weights

T_FINAL = 0.4
"""Default tuning horizon [s]: the paper's move settles in ~0.12 s; 0.4 s covers its end."""

N_FRESH = 1000
"""Fresh samples the robust gains are checked on (never seen by the tuner)."""

SPREAD = 0.2
"""Default spread of the robust samples (+-20 %, the paper's fluctuations)."""

ALPHA = 0.9
"""Default tail level of the robust objective: the mean of the worst 10 %."""

DISTINCT_REL = 0.01
"""Two optima whose gains differ by more than 1 % (relative, any gain) are distinct."""

Log = Callable[[str], None]


def _quiet(msg: str) -> None:
    pass


@dataclass(frozen=True)
class Robust:
    """The robust mode: ``samples`` plants with ``Fc Fs Bv ps`` within ``+-spread`` of the
    nominal (the box's 16 corners among them with ``corners``), the tail mean of their
    objectives at level ``alpha``, sampled with ``seed``."""

    samples: int
    spread: float = SPREAD
    alpha: float = ALPHA
    seed: int = 0
    corners: bool = True

    def __post_init__(self) -> None:
        if self.samples < 2:
            raise ValueError(f"samples = {self.samples}: must be >= 2")
        if not 0.0 <= self.spread < 1.0:
            raise ValueError(f"spread = {self.spread:g}: must be in [0, 1)")
        if not 0.0 <= self.alpha < 1.0:
            raise ValueError(f"alpha = {self.alpha:g}: must be in [0, 1)")


class Tuning(NamedTuple):
    """What :func:`tune_gains` found."""

    gains: Gains  # the tuned gains (feasible on the exact model)
    report: dict[str, Any]  # JSON-ready: tuning.json
    result: optimize.Result  # the kept search's raw result
    periods: int  # the horizon [controller periods]
    wall_s: float  # the search itself (the cross-check and evaluations not included)


class TuningError(RuntimeError):
    """The search ended without gains to recommend (infeasible, or stopped by its evaluation
    cap before it converged); ``report`` holds what was computed."""

    def __init__(self, message: str, report: dict[str, Any], result: optimize.Result):
        super().__init__(message)
        self.report = report
        self.result = result


class NotConverged(TuningError):
    """The evaluation cap ``max_evals`` stopped the search."""

    def __init__(self, result: optimize.Result, max_evals: int, report: dict | None = None):
        super().__init__(
            f"tuning stopped at max_evals = {max_evals} ({result.evaluations} evaluations)"
            " before it converged",
            report or {},
            result,
        )
        self.max_evals = max_evals


def check_request(p: Params, sc: Scenario) -> None:
    """Refuse requests no gains can satisfy before any solve (``ValueError``)."""
    check_scenario(sc, p)
    for name in ("z0", "zd"):
        v = float(getattr(sc, name))
        if not 0.0 < v < p.s:
            raise ValueError(f"scenario {name} = {v:g} m: outside the stroke (0, {p.s:g}) m")
    for name in ("p10", "p20"):
        v = float(getattr(sc, name))
        if v > p.ps:
            raise ValueError(
                f"scenario {name} = {v * 1e-6:g} MPa: above the supply pressure ps = "
                f"{p.ps * 1e-6:g} MPa (gauge); no valve opening can reach it"
            )


def check_options(rounds: int, max_evals: int) -> None:
    """The solver's options (``ValueError`` naming the argument)."""
    if rounds < 1:
        raise ValueError(f"rounds = {rounds}: must be >= 1")
    if max_evals < 2:
        raise ValueError(f"max_evals = {max_evals}: must be >= 2")


def check_converged(res: optimize.Result, max_evals: int) -> None:
    """A search the evaluation cap stopped has not converged: :class:`NotConverged`."""
    if res.evaluations >= max_evals:
        raise NotConverged(res, max_evals)


def exact_options(rounds: int, max_evals: int = 150) -> dict:
    """Solver options for the exact (stick-slip) model: its objective is continuous but has
    kinks at the 1e-7 level (events), so the inner loops stop at a looser tolerance."""
    return {"n_outer": rounds, "n_inner": 15, "ftol": 1e-7, "xtol": 1e-5, "max_evals": max_evals}


def evaluate(p, g, sc, n, st, w) -> dict:
    """The exact model's verdict on ``g`` (JSON-ready): objective, its parts, the largest
    excursion past ``z_d``, feasibility and the trajectory summary."""
    ch = tuner.check_exact(p, g, sc, n, st, w)
    return {
        "objective": ch.J,
        "parts": dict(zip(("track", "final", "settle", "saturation"), ch.parts, strict=True)),
        "max_excursion_past_zd_mm": ch.c_max_mm,
        "feasible": ch.feasible,
        "summary": ch.summary,
    }


def result_record(res: optimize.Result) -> dict:
    """A solver result, JSON-ready."""
    return {
        "objective_regularized": res.J,
        "max_constraint_mm": res.c_max,
        "feasible": res.feasible,
        "iterations": res.iterations,
        "evaluations": res.evaluations,
        "rounds": res.outer,
        "wall_s": res.wall_s,
        "history": [{"J": h[0], "max_c_mm": h[1], "rho": h[2]} for h in res.history],
    }


def _batch_summary(pp, g, sc, n, st):
    s = summarize(closed_loop(pp, g, sc, n, st), sc)
    return s["overshoot_mm"], s["final_error_mm"], s["final_p1_error_MPa"], s["final_p2_error_MPa"]


@partial(jax.jit, static_argnames=("n", "st"))
def _batch_summaries(samples, g, sc, n, st):
    return jax.vmap(lambda pp: _batch_summary(pp, g, sc, n, st))(samples)


def robust_check(p, g, sc, n, st, params_samples) -> dict:
    """Overshoot and final errors of ``g`` over a batch of plants (exact model); compiled once
    per batch size and horizon, whatever the gains."""
    g = Gains(*(jnp.asarray(v, dtype=float) for v in g))
    sc = Scenario(*(jnp.asarray(v, dtype=float) for v in sc))
    over, ez, e1, e2 = (np.asarray(a) for a in _batch_summaries(params_samples, g, sc, n=n, st=st))
    return {
        "N": int(over.size),
        "n_overshoot": int(np.sum(over > 1e-3)),
        "n_any_excursion": int(np.sum(over > 0.0)),
        "max_overshoot_mm": float(over.max()),
        "worst_abs_final_error_mm": float(np.max(np.abs(ez))),
        "p99_abs_final_error_mm": float(np.percentile(np.abs(ez), 99)),
        "final_error_mm": {"min": float(ez.min()), "max": float(ez.max())},
        "worst_abs_final_p_error_MPa": float(max(np.max(np.abs(e1)), np.max(np.abs(e2)))),
    }


def tune_nominal(p, g0, sc, n, st, w, shared, rounds=6, log=_quiet, max_evals=150, ref=None):
    """Nominal tuning on the exact model from ``g0``, regularised towards ``ref`` (default
    ``g0``); returns ``(gains, result)``."""
    x_ref = optimize.from_gains(g0 if ref is None else ref, shared)
    fc = optimize.regularized(tuner.nominal_problem(p, sc, n, st, w, shared, float(g0.Tc)), x_ref)
    return tuner.tune(fc, g0, shared, log=log, **exact_options(rounds, max_evals))


def tune_nominal_starts(
    p, g0, sc, n, st, w, shared, rounds=6, log=_quiet, max_evals=150, multistart=True
):
    """Nominal tuning from two starts, ``g0`` and ``g0`` with Kp and Kd doubled (only ``g0``
    without ``multistart``), keeping the
    feasible optimum of lowest (regularised) objective; both starts solve the same problem
    (regularised towards ``g0``), and neither depends on the plant.

    Why: the stick-slip objective has many local optima, and from one start two plants 7e-7
    apart landed in different ones (``tests/test_tune.py::test_tuning_is_continuous_in_the_plant``
    and ``bench/tune_results.json``). Returns ``(gains, result, starts)``, ``starts`` a
    JSON-ready record of every start (its gains, optimum, objective, feasibility), which was
    kept, and whether the feasible optima are distinct (:data:`DISTINCT_REL`)."""
    doubled = g0._replace(Kp1=2 * g0.Kp1, Kp2=2 * g0.Kp2, Kd1=2 * g0.Kd1, Kd2=2 * g0.Kd2)
    starts = [("given gains", g0), ("given gains, Kp and Kd doubled", doubled)]
    starts = starts if multistart else starts[:1]
    runs = []
    for name, start in starts:
        log(f"tune: start '{name}'")
        g, res = tune_nominal(p, start, sc, n, st, w, shared, rounds, log, max_evals, ref=g0)
        runs.append((name, start, g, res))
    feasible = [r for r in runs if r[3].feasible]
    best = min(feasible or runs, key=lambda r: r[3].J)
    opt = [np.array(list(tuner.gains_dict(r[2]).values())) for r in feasible]
    distinct = any(
        np.max(np.abs(a - b) / np.maximum(np.abs(b), 1e-12)) > DISTINCT_REL
        for i, a in enumerate(opt)
        for b in opt[:i]
    )
    record = {
        "starts": [
            {"start": name, "start_gains": tuner.gains_dict(start), "gains": tuner.gains_dict(g),
             "objective_regularized": res.J, "feasible": res.feasible}
            for name, start, g, res in runs
        ],
        "kept": best[0],
        "distinct_optima": distinct,
        "distinct_rel": DISTINCT_REL,
    }  # fmt: skip
    if distinct:
        log(f"tune: the starts found distinct optima; kept the best ('{best[0]}')")
    return best[2], best[3], record


def tune_robust(
    p, g0, sc, n, st, w, shared, N, spread, seed=0, alpha=0.9, corners=True, rounds=6,
    max_evals=150, log=_quiet,
):  # fmt: skip
    """Robust tuning on ``N`` plants with ``Fc Fs Bv ps`` within ``+-spread`` (the box's corners
    among them with ``corners``): minimises the tail mean of their objectives under no overshoot
    in any. Returns ``(gains, result, samples, key for fresh samples)``."""
    k_tune, k_fresh = jax.random.split(jax.random.PRNGKey(seed))
    samples = tuner.sample_params(p, N, spread, k_tune, corners=corners)
    x_ref = optimize.from_gains(g0, shared)
    fc = optimize.regularized(
        tuner.robust_problem(samples, sc, n, st, w, shared, float(g0.Tc), alpha), x_ref
    )
    g, res = tuner.tune(fc, g0, shared, log=log, **exact_options(rounds, max_evals))
    return g, res, samples, k_fresh


def _robust_part(p, g, res, samples, k_fresh, sc, n, st, rb: Robust, log: Log, report) -> dict:
    seen = robust_check(p, g, sc, n, st, samples)
    if not res.feasible or seen["n_any_excursion"] > 0:
        raise TuningError(
            f"robust tuning ended infeasible: {seen['n_any_excursion']} of {rb.samples} "
            f"samples pass z_d (max {seen['max_overshoot_mm']:.4g} mm)",
            report,
            res,
        )
    fresh = tuner.sample_params(p, N_FRESH, rb.spread, k_fresh)
    log(f"tune: checking on {N_FRESH} fresh samples")
    on_fresh = robust_check(p, g, sc, n, st, fresh)
    limits = bound.worst_case_error_bound(p, sc, rb.spread)
    return {
        "N": rb.samples,
        "spread": rb.spread,
        "seed": rb.seed,
        "alpha": rb.alpha,
        "corners_in_samples": rb.corners,
        "varied": list(tuner.ROBUST_FIELDS),
        "tuned_on_samples": seen,
        "paper_on_samples": robust_check(p, PAPER_GAINS, sc, n, st, samples),
        "tuned_on_fresh": on_fresh,
        "paper_on_fresh": robust_check(p, PAPER_GAINS, sc, n, st, fresh),
        "bound": limits,
        "versus_bound": bound.compare(limits, seen, on_fresh),
    }


def tune_gains(
    params: Params,
    scenario: Scenario | None = None,
    start: Gains = PAPER_GAINS,
    *,
    settings: Settings | None = None,
    periods: int | None = None,
    shared: bool = False,
    robust: Robust | None = None,
    crosscheck: bool = True,
    rounds: int = 6,
    max_evals: int = 150,
    multistart: bool = True,
    weights: Weights | None = None,
    progress: Log | None = None,
) -> Tuning:
    """Tune the energy-PD gains of ``params`` for ``scenario`` (the paper's by default) on the
    exact model: minimum objective (:mod:`tune.objective`) with no overshoot as a hard
    constraint, from ``start`` (whose ``Tc`` is kept), over ``periods`` controller periods
    (default :data:`T_FINAL`).

    ``robust`` (a :class:`Robust`): tune over sampled plants instead of the nominal one;
    ``multistart``: the nominal search also starts from ``start`` with Kp and Kd doubled
    (:func:`tune_nominal_starts`; one start without it);
    ``crosscheck``: also solve the nominal problem on the smoothed plant with optax and IPOPT
    and compare (:mod:`tune.crosscheck_run`); ``progress``: called with one line per stage.

    Raises ``ValueError`` for a request no gains can satisfy or bad options, and
    :class:`TuningError` when the search ends infeasible or its evaluation cap stopped it."""
    sc = Scenario() if scenario is None else scenario
    st = Settings() if settings is None else settings
    w = Weights() if weights is None else weights
    log = progress or _quiet
    check_request(params, sc)
    check_options(rounds, max_evals)
    n = round(T_FINAL / float(start.Tc)) if periods is None else int(periods)
    if n < 1:
        raise ValueError(f"periods = {n}: must be >= 1")
    p, g0 = params, start
    paper = PAPER_GAINS._replace(Tc=g0.Tc)
    report: dict[str, Any] = {
        "scenario": dict(zip(Scenario._fields, map(float, sc), strict=True)),
        "horizon_s": n * g0.Tc,
        "periods": n,
        "mode": "robust" if robust else "nominal",
        "shared": shared,
        "weights": w._asdict(),
        "margin_mm": MARGIN_MM,
        "regularization": {"w_reg": optimize.W_REG, "towards": tuner.gains_dict(g0)},
        "start_gains": tuner.gains_dict(g0),
        "paper_gains": {"gains": tuner.gains_dict(paper), **evaluate(p, paper, sc, n, st, w)},
    }
    t0 = time.perf_counter()
    if robust:
        g, res, samples, k_fresh = tune_robust(
            p, g0, sc, n, st, w, shared, robust.samples, robust.spread, robust.seed,
            robust.alpha, robust.corners, rounds, max_evals, log,
        )  # fmt: skip
        check_converged(res, max_evals)
        report["robust"] = _robust_part(p, g, res, samples, k_fresh, sc, n, st, robust, log,
                                        report)  # fmt: skip
    else:
        log(f"tune: nominal, {'shared' if shared else 'separate'} gains, {n} periods")
        g, res, report["multistart"] = tune_nominal_starts(
            p, g0, sc, n, st, w, shared, rounds, log, max_evals, multistart
        )
        check_converged(res, max_evals)
    wall = time.perf_counter() - t0
    tuned = evaluate(p, g, sc, n, st, w)
    if not res.feasible or not tuned["feasible"]:
        raise TuningError(
            "tuning ended infeasible: the piston passes z_d by "
            f"{tuned['max_excursion_past_zd_mm']:.4g} mm on the exact model",
            report,
            res,
        )
    report["tuned"] = {"gains": tuner.gains_dict(g), **tuned, "solver": result_record(res)}
    report["tuning_wall_s"] = wall
    if crosscheck:
        from . import crosscheck_run

        xc = crosscheck_run.run(p, g0, sc, n, st, w, shared, log=log)
        # Robust mode too cross-checks the nominal problem: IPOPT over N vmapped plants is not
        # what the check is for (the solvers' agreement on one problem); the robust search
        # differs from the nominal one only in its objective (a tail mean over the samples).
        report["crosscheck"] = {"problem": "nominal, smoothed plant", **xc}
    return Tuning(g, report, res, n, wall)


__all__ = [
    "ALPHA",
    "N_FRESH",
    "SPREAD",
    "T_FINAL",
    "NotConverged",
    "Robust",
    "Tuning",
    "TuningError",
    "check_request",
    "evaluate",
    "robust_check",
    "tune_gains",
    "tune_nominal",
    "tune_nominal_starts",
    "tune_robust",
]
