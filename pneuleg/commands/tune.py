"""Tune the energy-PD gains (Kp, Kd, dE) for no overshoot and minimum error; CasADi cross-check.

``pneuleg tune [--params F] [--scenario F] [--gains F] [--shared] [--robust N --spread X]
[--seed S] [--no-casadi] --out DIR`` writes ``gains.json`` (CONTRACT.md), ``tuning.json`` and
``response.png`` (the paper's gains beside the tuned ones). Progress goes to stderr.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from data import io
from pneuleg import plots
from pneuleg.commands import tune_hop
from pneuleg.commands.common import (
    add_model,
    add_out,
    check_memory,
    flag_names,
    gains_with_plant,
    load_model,
    n_periods,
    prepare_out,
    seed,
)
from pneuleg.runtime import CommandError, add_cache_dir, use_compilation_cache
from pneuleg_jax import PAPER_GAINS, Params, Scenario, Settings, closed_loop
from tune import api, tuner
from tune.api import ALPHA, SPREAD, T_FINAL
from tune.objective import Weights

BYTES_PER_PERIOD = 4000
"""Memory per controller period and plant of a tuning run [bytes]: the reverse pass keeps one
small Jacobian per period (README: 1.6 kB per period), doubled for the rest."""

FLAGS = {
    "spread": "--spread",
    "alpha": "--alpha",
    "rounds": "--rounds",
    "max_evals": "--max-evals",
}
"""The library's argument names (``tune.api``) as this command's flags."""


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
    tune_hop.add_arguments(parser)  # --hop F: tune a hop instead (pneuleg/commands/tune_hop.py)


def _log(msg: str) -> None:
    sys.stderr.write(msg + "\n")
    sys.stderr.flush()


def robust_spec(args: argparse.Namespace) -> api.Robust | None:
    """The robust options as the library's :class:`tune.api.Robust` (None: nominal); refuses
    options that would do nothing and values out of range, in the flags' terms."""
    if args.robust < 0 or args.robust == 1:
        raise ValueError(f"--robust {args.robust}: must be 0 (nominal) or >= 2 samples")
    robust_only = {"--spread": args.spread, "--alpha": args.alpha, "--seed": args.seed}
    if not args.robust:
        robust_only["--no-corners"] = args.no_corners or None
        for flag, value in robust_only.items():
            if value is not None:
                raise ValueError(f"{flag}: has no effect without --robust N (nominal tuning)")
        return None
    with flag_names(FLAGS):
        return api.Robust(
            samples=args.robust,
            spread=SPREAD if args.spread is None else args.spread,
            alpha=ALPHA if args.alpha is None else args.alpha,
            seed=0 if args.seed is None else args.seed,
            corners=not args.no_corners,
        )


def command_error(exc: api.TuningError) -> CommandError:
    """The library's verdict on a failed search as this command's one line (exit 3)."""
    if isinstance(exc, api.NotConverged):
        return CommandError(
            f"tuning stopped at --max-evals {exc.max_evals} ({exc.result.evaluations}"
            " evaluations) before it converged; no gains written"
        )
    return CommandError(f"{exc}; no gains written")


def run(args: argparse.Namespace) -> int:
    if args.hop is not None:
        return tune_hop.run(args)
    tune_hop.refuse_hop_options(args)
    p, g0, sc, st = load_model(args)
    api.check_request(p, sc)
    robust = robust_spec(args)
    with flag_names(FLAGS):
        api.check_options(args.rounds, args.max_evals)
    use_compilation_cache(args.cache_dir)
    n = n_periods(args.t_final, g0.Tc)
    plants = max(1, args.robust)
    check_memory(
        f"--t-final {args.t_final:g} ({n} periods) x {plants} plant(s)",
        n * plants * BYTES_PER_PERIOD,
    )
    out = prepare_out(args.out)
    if robust:
        _log(
            f"tune: robust, {robust.samples} samples of Fc Fs Bv ps +-{robust.spread:g}"
            f"{' (the default; --spread X to choose)' if args.spread is None else ''}"
            f"{' (16 corners among them)' if robust.corners else ''}, {n} periods"
        )
    try:
        t = api.tune_gains(
            p, sc, g0, settings=st, periods=n, shared=bool(args.shared), robust=robust,
            crosscheck=not args.no_casadi, rounds=args.rounds, max_evals=args.max_evals,
            progress=_log,
        )  # fmt: skip
    except api.TuningError as exc:
        raise command_error(exc) from None
    io.write_json(out / "gains.json", gains_with_plant(t.gains, p, args.params))
    figure(
        out / "response.png",
        p,
        {"paper gains": PAPER_GAINS._replace(Tc=g0.Tc), "tuned": t.gains},
        sc,
        st,
        max(n, round(1.0 / g0.Tc)),
    )
    io.write_json(out / "tuning.json", t.report)
    _log(f"tune: wrote {out / 'gains.json'}, {out / 'tuning.json'}, {out / 'response.png'}")
    return 0


def figure(path: Path, p: Params, runs: dict, sc: Scenario, st: Settings, n: int) -> None:
    trajs = {name: closed_loop(p, g, sc, n, st) for name, g in runs.items()}
    plots.response_figure(
        path,
        trajs,
        targets={"zd": sc.zd, "p1d": sc.p1d, "p2d": sc.p2d},
        title="paper gains vs tuned gains (exact stick-slip model)",
    )


DEMO_ROBUST_N = 32
"""Plants the demo's robust tuning runs on (the box's 16 corners and 16 random ones): the
same verdict on fresh plants as 64 (the README's) in about half the time."""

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
    api.check_request(p, sc)
    w = Weights()
    n = round(T_FINAL / PAPER_GAINS.Tc)
    t0 = time.perf_counter()
    g_nom, res_nom, starts = api.tune_nominal_starts(p, PAPER_GAINS, sc, n, st, w, True, 6, _log)
    wall_nom = time.perf_counter() - t0
    _log(
        f"tune: robust, {DEMO_ROBUST_N} plants, +-{DEMO_SPREAD:g} of"
        f" {' '.join(tuner.ROBUST_FIELDS)}"
    )
    t0 = time.perf_counter()
    g_rob, res_rob, samples, _ = api.tune_robust(
        p, PAPER_GAINS, sc, n, st, w, True, DEMO_ROBUST_N, DEMO_SPREAD, log=_log
    )
    wall_rob = time.perf_counter() - t0
    evals = {name: api.evaluate(p, g, sc, n, st, w) for name, g in
             (("paper", PAPER_GAINS), ("nominal", g_nom), ("robust", g_rob))}  # fmt: skip
    on_samples = {name: api.robust_check(p, g, sc, n, st, samples) for name, g in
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
