"""Tune the energy-PD gains (Kp, Kd, dE) for no overshoot and minimum error; CasADi cross-check.

``pneuleg tune [--params F] [--scenario F] [--gains F] [--shared] [--robust N --spread X]
[--seed S] [--no-casadi] --out DIR`` writes ``gains.json`` (CONTRACT.md), ``tuning.json`` and
``response.png`` (the paper's gains beside the tuned ones). Progress goes to stderr.
"""

from __future__ import annotations

import argparse
import sys
import time
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from data import io
from pneuleg import plots
from pneuleg.commands.common import (
    add_model,
    add_out,
    check_memory,
    gains_with_plant,
    load_model,
    n_periods,
    seed,
)
from pneuleg.runtime import add_cache_dir, use_compilation_cache
from pneuleg_jax import (
    PAPER_GAINS,
    Gains,
    Params,
    Scenario,
    Settings,
    closed_loop,
    summarize,
)
from pneuleg_jax.params import check_scenario
from tune import bound, optimize, tuner
from tune.objective import MARGIN_MM, Weights

T_FINAL = 0.4
"""Default tuning horizon [s]: the paper's move settles in ~0.12 s; 0.4 s covers its end."""

N_FRESH = 1000
"""Fresh samples the robust gains are checked on (never seen by the tuner)."""

SPREAD = 0.2
"""Default ``--spread`` of ``--robust`` (+-20 %, the paper's fluctuations)."""

ALPHA = 0.9
"""Default ``--alpha``: the mean of the worst 10 %."""

BYTES_PER_PERIOD = 4000
"""Memory per controller period and plant of a tuning run [bytes]: the reverse pass keeps one
small Jacobian per period (README: 8 MB for a 5 s log, 1.6 kB per period), doubled for the rest."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_model(parser)
    parser.add_argument("--shared", action="store_true", help="one Kp and one Kd (the paper's)")
    parser.add_argument("--robust", type=int, default=0, metavar="N", help="samples (0: nominal)")
    parser.add_argument(
        "--spread", type=float, metavar="X", help=f"robust: +-X of Fc Fs Bv ps ({SPREAD:g})"
    )
    parser.add_argument(
        "--alpha", type=float, help=f"robust tail level: CVaR of the worst 1-alpha ({ALPHA:g})"
    )
    parser.add_argument("--seed", type=seed, metavar="S", help="robust sampling seed (0)")
    parser.add_argument(
        "--no-corners",
        action="store_true",
        help="robust: all N samples random (default: the box's 16 corners among them)",
    )
    parser.add_argument("--no-casadi", action="store_true", help="skip the IPOPT cross-check")
    parser.add_argument(
        "--t-final", type=float, default=T_FINAL, metavar="S", help=f"horizon [s] ({T_FINAL})"
    )
    parser.add_argument("--rounds", type=int, default=6, help="augmented-Lagrangian rounds")
    parser.add_argument(
        "--max-evals", type=int, default=150, help="cap on value-and-gradient evaluations"
    )
    add_cache_dir(parser)
    add_out(parser, "out/tune")


def _log(msg: str) -> None:
    sys.stderr.write(msg + "\n")
    sys.stderr.flush()


def check_request(p: Params, sc: Scenario, args: argparse.Namespace | None = None) -> None:
    """Refuse requests no gains can satisfy, and options that would do nothing, before any solve
    (``ValueError``); fill in the robust options' defaults."""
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
    if args is None:
        return
    if args.robust < 0 or args.robust == 1:
        raise ValueError(f"--robust {args.robust}: must be 0 (nominal) or >= 2 samples")
    robust_only = {"--spread": args.spread, "--alpha": args.alpha, "--seed": args.seed}
    if not args.robust:
        robust_only["--no-corners"] = args.no_corners or None
        for flag, value in robust_only.items():
            if value is not None:
                raise ValueError(f"{flag}: has no effect without --robust N (nominal tuning)")
    args.spread_default = args.spread is None
    args.spread = SPREAD if args.spread is None else args.spread
    args.alpha = ALPHA if args.alpha is None else args.alpha
    args.seed = 0 if args.seed is None else args.seed
    if not 0.0 <= args.spread < 1.0:
        raise ValueError(f"--spread {args.spread:g}: must be in [0, 1)")
    if not 0.0 <= args.alpha < 1.0:
        raise ValueError(f"--alpha {args.alpha:g}: must be in [0, 1)")
    if args.rounds < 1:
        raise ValueError(f"--rounds {args.rounds}: must be >= 1")
    if args.max_evals < 2:
        raise ValueError(f"--max-evals {args.max_evals}: must be >= 2")


def _summary(p, g, sc, n, st) -> dict:
    return {k: float(v) for k, v in summarize(closed_loop(p, g, sc, n, st), sc).items()}


def _evaluate(p, g, sc, n, st, w) -> dict:
    ch = tuner.check_exact(p, g, sc, n, st, w)
    return {
        "objective": ch.J,
        "parts": dict(zip(("track", "final", "settle", "saturation"), ch.parts, strict=True)),
        "max_excursion_past_zd_mm": ch.c_max_mm,
        "feasible": ch.feasible,
        "summary": ch.summary,
    }


def _result_dict(res: optimize.Result) -> dict:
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


def tune_nominal(p, g0, sc, n, st, w, shared, rounds=6, log=_log, max_evals=150, ref=None):
    """Nominal tuning on the exact model from ``g0``, regularised towards ``ref`` (default
    ``g0``); returns ``(gains, result)``."""
    x_ref = optimize.from_gains(g0 if ref is None else ref, shared)
    fc = optimize.regularized(tuner.nominal_problem(p, sc, n, st, w, shared, float(g0.Tc)), x_ref)
    return tuner.tune(fc, g0, shared, log=log, **exact_options(rounds, max_evals))


DISTINCT_REL = 0.01
"""Two optima whose gains differ by more than 1 % (relative, any gain) are distinct."""


def tune_nominal_starts(p, g0, sc, n, st, w, shared, rounds=6, log=_log, max_evals=150):
    """Nominal tuning from two starts, ``g0`` and ``g0`` with Kp and Kd doubled, keeping the
    feasible optimum of lowest (regularised) objective; both starts solve the same problem
    (regularised towards ``g0``), and neither depends on the plant.

    Why: the stick-slip objective has many local optima, and one start lands in either of two
    from plants 7e-7 apart. Measured on two identifications of the bundled logs (the logs in
    opposite orders; ``tests/test_tune.py``), from the paper's gains: Kp 0.09586 and 0.09476
    (objective 1.017 and 1.083); from the doubled gains: Kp 0.109595 and 0.109599 (0.86924 on
    both), the better optimum on both plants. A continuation start (the paper's plant's
    optimum) gave 0.09777 and 0.09514 (0.986, 1.025) and was dropped: it cost a solve and
    helped neither. Returns ``(gains, result, starts)``, ``starts`` a JSON-ready record of every
    start (its gains, optimum, objective, feasibility), which was kept, and whether the feasible
    optima are distinct (:data:`DISTINCT_REL`)."""
    doubled = g0._replace(Kp1=2 * g0.Kp1, Kp2=2 * g0.Kp2, Kd1=2 * g0.Kd1, Kd2=2 * g0.Kd2)
    starts = [("given gains", g0), ("given gains, Kp and Kd doubled", doubled)]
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
    max_evals=150, log=_log,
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


def exact_options(rounds: int, max_evals: int = 150) -> dict:
    """Solver options for the exact (stick-slip) model: its objective is continuous but has
    kinks at the 1e-7 level (events), so the inner loops stop at a looser tolerance."""
    return {"n_outer": rounds, "n_inner": 15, "ftol": 1e-7, "xtol": 1e-5, "max_evals": max_evals}


def run(args: argparse.Namespace) -> int:
    from pneuleg.runtime import CommandError

    p, g0, sc, st = load_model(args)
    check_request(p, sc, args)
    use_compilation_cache(args.cache_dir)
    n = n_periods(args.t_final, g0.Tc)
    plants = max(1, args.robust)
    check_memory(
        f"--t-final {args.t_final:g} ({n} periods) x {plants} plant(s)",
        n * plants * BYTES_PER_PERIOD,
    )
    out = io.prepare_out(args.out)
    w = Weights()
    shared = bool(args.shared)
    report: dict = {
        "scenario": dict(zip(Scenario._fields, map(float, sc), strict=True)),
        "horizon_s": n * g0.Tc,
        "periods": n,
        "mode": "robust" if args.robust else "nominal",
        "shared": shared,
        "weights": w._asdict(),
        "margin_mm": MARGIN_MM,
        "regularization": {"w_reg": optimize.W_REG, "towards": tuner.gains_dict(g0)},
        "start_gains": tuner.gains_dict(g0),
    }
    report["paper_gains"] = {
        "gains": tuner.gains_dict(PAPER_GAINS._replace(Tc=g0.Tc)),
        **_evaluate(p, PAPER_GAINS._replace(Tc=g0.Tc), sc, n, st, w),
    }
    t0 = time.perf_counter()
    if args.robust:
        corners = not args.no_corners
        _log(
            f"tune: robust, {args.robust} samples of Fc Fs Bv ps +-{args.spread:g}"
            f"{' (the default; --spread X to choose)' if args.spread_default else ''}"
            f"{' (16 corners among them)' if corners else ''}, {n} periods"
        )
        g, res, samples, k_fresh = tune_robust(
            p, g0, sc, n, st, w, shared, args.robust, args.spread, args.seed, args.alpha,
            corners, args.rounds, args.max_evals,
        )  # fmt: skip
        check_converged(res, args.max_evals)
        seen = robust_check(p, g, sc, n, st, samples)
        if not res.feasible or seen["n_any_excursion"] > 0:
            raise CommandError(
                f"robust tuning ended infeasible: {seen['n_any_excursion']} of {args.robust} "
                f"samples pass z_d (max {seen['max_overshoot_mm']:.4g} mm); no gains written"
            )
        fresh = tuner.sample_params(p, N_FRESH, args.spread, k_fresh)
        _log(f"tune: checking on {N_FRESH} fresh samples")
        on_fresh = robust_check(p, g, sc, n, st, fresh)
        limits = bound.worst_case_error_bound(p, sc, args.spread)
        report["robust"] = {
            "N": args.robust,
            "spread": args.spread,
            "seed": args.seed,
            "alpha": args.alpha,
            "corners_in_samples": corners,
            "varied": list(tuner.ROBUST_FIELDS),
            "tuned_on_samples": seen,
            "paper_on_samples": robust_check(p, PAPER_GAINS, sc, n, st, samples),
            "tuned_on_fresh": on_fresh,
            "paper_on_fresh": robust_check(p, PAPER_GAINS, sc, n, st, fresh),
            "bound": limits,
            "versus_bound": bound.compare(limits, seen, on_fresh),
        }
    else:
        _log(f"tune: nominal, {'shared' if shared else 'separate'} gains, {n} periods")
        g, res, report["multistart"] = tune_nominal_starts(
            p, g0, sc, n, st, w, shared, args.rounds, max_evals=args.max_evals
        )
        check_converged(res, args.max_evals)
    wall = time.perf_counter() - t0
    tuned = _evaluate(p, g, sc, n, st, w)
    if not res.feasible or not tuned["feasible"]:
        raise CommandError(
            "tuning ended infeasible: the piston passes z_d by "
            f"{tuned['max_excursion_past_zd_mm']:.4g} mm on the exact model; no gains written"
        )
    report["tuned"] = {"gains": tuner.gains_dict(g), **tuned, "solver": _result_dict(res)}
    report["tuning_wall_s"] = wall
    if not args.no_casadi:
        from tune import crosscheck_run

        xc = crosscheck_run.run(p, g0, sc, n, st, w, shared, log=_log)
        # Robust mode too cross-checks the nominal problem: IPOPT over N vmapped plants is not
        # what the check is for (the solvers' agreement on one problem); the robust search
        # differs from the nominal one only in its objective (a tail mean over the samples).
        report["crosscheck"] = {"problem": "nominal, smoothed plant", **xc}
    io.write_json(out / "gains.json", gains_with_plant(g, p, args.params))
    figure(
        out / "response.png",
        p,
        {"paper gains": PAPER_GAINS._replace(Tc=g0.Tc), "tuned": g},
        sc,
        st,
        max(n, round(1.0 / g0.Tc)),
    )
    io.write_json(out / "tuning.json", report)
    _log(f"tune: wrote {out / 'gains.json'}, {out / 'tuning.json'}, {out / 'response.png'}")
    return 0


def check_converged(res: optimize.Result, max_evals: int) -> None:
    """A search the evaluation cap stopped has not converged: ``CommandError`` (exit 3)."""
    from pneuleg.runtime import CommandError

    if res.evaluations >= max_evals:
        raise CommandError(
            f"tuning stopped at --max-evals {max_evals} ({res.evaluations} evaluations) before"
            " it converged; no gains written"
        )


def figure(path: Path, p: Params, runs: dict, sc: Scenario, st: Settings, n: int) -> None:
    trajs = {name: closed_loop(p, g, sc, n, st) for name, g in runs.items()}
    plots.response_figure(
        path,
        trajs,
        targets={"zd": sc.zd, "p1d": sc.p1d, "p2d": sc.p2d},
        title="paper gains vs tuned gains (exact stick-slip model)",
    )


DEMO_ROBUST_N = 32
"""Plants the demo's robust tuning runs on (the box's 16 corners and 16 random ones).
Measured on the 2-core machine, default plant, ``tune --robust 32 --spread 0.2 --shared``:
65 s for the whole command with a cold compile cache (the tuning 52 s), 0 of 1000 fresh
samples past z_d at 0.4 s and 0 of 1024 in ``montecarlo`` at 1 s; N = 64 (the README's) takes
about twice as long for the same verdict."""

DEMO_SPREAD = 0.2


def demo_section(out: Path, context: dict) -> str:
    """Tune the identified plant (``context["params"]``, set by the identification section;
    MODEL.md's defaults when absent) twice, shared gains: nominally, and robustly over
    ``+-DEMO_SPREAD`` of ``Fc Fs Bv ps`` (``DEMO_ROBUST_N`` plants). The robust gains are the
    recommended ones (``context["gains"]``, ``gains.json``), the nominal ones stay beside them
    (``context["nominal_gains"]``, ``nominal_gains.json``); both files record the plant."""
    identified = context.get("params") is not None
    p = context["params"] if identified else Params()
    source = "the identified plant" if identified else "MODEL.md's default plant (not identified)"
    found = Path(out) / "identify" / "params.json"
    params_file = found if identified and found.exists() else None
    sc = Scenario()
    st = Settings()
    check_request(p, sc)
    w = Weights()
    n = round(T_FINAL / PAPER_GAINS.Tc)
    t0 = time.perf_counter()
    g_nom, res_nom, starts = tune_nominal_starts(p, PAPER_GAINS, sc, n, st, w, True, 6, _log)
    wall_nom = time.perf_counter() - t0
    _log(
        f"tune: robust, {DEMO_ROBUST_N} plants, +-{DEMO_SPREAD:g} of"
        f" {' '.join(tuner.ROBUST_FIELDS)}"
    )
    t0 = time.perf_counter()
    g_rob, res_rob, samples, _ = tune_robust(
        p, PAPER_GAINS, sc, n, st, w, True, DEMO_ROBUST_N, DEMO_SPREAD
    )
    wall_rob = time.perf_counter() - t0
    evals = {name: _evaluate(p, g, sc, n, st, w) for name, g in
             (("paper", PAPER_GAINS), ("nominal", g_nom), ("robust", g_rob))}  # fmt: skip
    on_samples = {name: robust_check(p, g, sc, n, st, samples) for name, g in
                  (("paper", PAPER_GAINS), ("nominal", g_nom), ("robust", g_rob))}  # fmt: skip
    nominal_ok = res_nom.feasible and evals["nominal"]["feasible"]
    robust_ok = res_rob.feasible and on_samples["robust"]["n_any_excursion"] == 0
    if not (nominal_ok or robust_ok):
        return "## Tuning\n\nNeither tuning reached a feasible point; the paper's gains stay.\n"
    recommended = "robust" if robust_ok else "nominal"
    gains = {"paper": PAPER_GAINS, "nominal": g_nom, "robust": g_rob}
    context["gains"] = gains[recommended]
    context["nominal_gains"] = g_nom
    context["recommended"] = recommended
    out = Path(out)
    # Named relative to the gains files: the demo's folder is a staging one until it is done.
    name = "identify/params.json"
    io.write_json(out / "gains.json", gains_with_plant(gains[recommended], p, params_file, name))
    io.write_json(out / "nominal_gains.json", gains_with_plant(g_nom, p, params_file, name))
    report = {
        "plant": source,
        "recommended": recommended,
        "robust": {"N": DEMO_ROBUST_N, "spread": DEMO_SPREAD, "fields": list(tuner.ROBUST_FIELDS),
                   "corners_in_samples": True, "wall_s": wall_rob, "feasible": robust_ok},
        "nominal": {"wall_s": wall_nom, "feasible": nominal_ok, **starts},
        "gains": {k: tuner.gains_dict(g) for k, g in gains.items()},
        "evaluation": evals,
        "on_tuning_samples": on_samples,
    }  # fmt: skip
    io.write_json(out / "demo_tuning.json", report)
    figure(out / "tune_response.png", p, {"paper gains": PAPER_GAINS, "nominal": g_nom,
                                          "robust (recommended)": g_rob}, sc, st, 1000)  # fmt: skip
    return demo_markdown(report, n * PAPER_GAINS.Tc)


def demo_markdown(report: dict, horizon_s: float) -> str:
    """The tuning section's Markdown, every number from ``report`` (``demo_tuning.json``)."""
    cols = ("paper", "nominal", "robust")
    ev, gs, rs = report["evaluation"], report["gains"], report["on_tuning_samples"]
    rec = report["recommended"]
    names = {"paper": "paper", "nominal": "tuned, nominal", "robust": "tuned, robust"}
    head = " | ".join(names[c] + (" (**recommended**)" if c == rec else "") for c in cols)

    def row(label, fn):
        return f"| {label} | " + " | ".join(fn(c) for c in cols) + " |"

    def summ(key, scale=1.0, fmt="{:.4g}"):
        return lambda c: fmt.format(ev[c]["summary"][key] * scale)

    rob = report["robust"]
    N = rob["N"]
    return "\n".join(
        [
            "## Tuned gains (`pneuleg tune`, shared Kp/Kd)",
            "",
            f"Tuned on {report['plant']}, over {horizon_s:g} s of the paper's scenario, exact"
            " stick-slip model, no overshoot as a hard constraint: nominally (that plant only,"
            f" {report['nominal']['wall_s']:.0f} s) and robustly (`--robust {N} --spread"
            f" {rob['spread']:g}`: {N} plants with {' '.join(rob['fields'])} within"
            f" +-{rob['spread'] * 100:g} %, the box's 16 corners among them;"
            f" {rob['wall_s']:.0f} s). The recommended gains, `gains.json`, are the {rec} ones;"
            " the other set is `nominal_gains.json`. Both files record the plant they were"
            " tuned on.",
            "",
            f"| | {head} |",
            "| --- | --- | --- | --- |",
            row("Kp [V/J]", lambda c: f"{gs[c]['Kp1']:.4g}"),
            row("Kd [V s/J]", lambda c: f"{gs[c]['Kd1']:.4g}"),
            row("dE1, dE2 [J]", lambda c: f"{gs[c]['dE1']:.3g}, {gs[c]['dE2']:.3g}"),
            row("objective (nominal plant)", lambda c: f"{ev[c]['objective']:.4g}"),
            row("overshoot [mm] (nominal plant)", summ("overshoot_mm")),
            row("final error [mm] (nominal plant)", summ("final_error_mm")),
            row("final p1 error [kPa] (nominal plant)", summ("final_p1_error_MPa", 1e3)),
            row("final p2 error [kPa] (nominal plant)", summ("final_p2_error_MPa", 1e3)),
            row("settling time [s] (nominal plant)", summ("settling_time_s")),
            row(f"tuning plants past z_d (of {N})", lambda c: f"{rs[c]['n_any_excursion']}"),
            row(f"worst overshoot on the {N} [mm]", lambda c: f"{rs[c]['max_overshoot_mm']:.4g}"),
            row(f"worst abs final error on the {N} [mm]",
                lambda c: f"{rs[c]['worst_abs_final_error_mm']:.4g}"),
            "",
            "![tuned response](tune_response.png)",
            "",
            "Numbers: [demo_tuning.json](demo_tuning.json). How each set fares over fresh"
            " +-20 % plants: the Monte Carlo section below.",
        ]
    )  # fmt: skip
