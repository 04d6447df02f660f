"""Tune a hop: ``pneuleg tune --hop HOP.json [--target-apex M] [--hop-free LIST] [--robust N]
[--hold-apex] [--spread X] [--seed S] [--fresh N]``.

:func:`tune.hop.tune_hop` chooses ``T_T`` and the ``--hop-free`` tunables (``a_T p1f`` by
default) of the hop file for the target apex height with the least air per hop and
:data:`MARGIN` of stroke left in stance, by gradient through the hybrid rollout with the
continuous thrust (:func:`tune.hop.cycle_measure`: the first hop after a release from the target
height, whose fixed point is the cycle at that height). Nominal, or robust over ``N`` plants
with ``Fc Fs Bv ps`` within ``+-X`` (:func:`tune.hop.plant_samples`, the mean apex on target).

The result is re-measured as the DSP runs it (whole periods, from the hop file's release at
``h0``): hops :data:`FIRST_HOP`..:data:`LAST_HOP`, tuned and untuned (the start with only ``T_T``
brought onto the target, :attr:`tune.hop.HopTuning.on_target_start`), and, when robust, the
apex of hop :data:`LAST_HOP` on ``--fresh`` new plants drawn as the Monte Carlo draws them
(:func:`pneuleg_jax.montecarlo.sample_values`, seed ``S + 1``).

``--hold-apex``: the tuned hop then holds its own flight time (:func:`hold_flight_time`:
``t_air`` from its cycle's flight count nearest the target; the thrust length follows each
hop's flight on another plant), is re-measured so (the fixed-thrust hop reported beside it) and
checked on the fresh plants. A fixed thrust cannot hold the apex over +-20 % of the supply (it
moves by about +-40 %); a robust tuning (``--robust``) only centres the samples' mean.

Verdict: nominally every re-measured hop within :data:`NOMINAL_TOL` of the target with no
bottoming; robustly every fresh plant's apex within :data:`ROBUST_REL` of it (the issue's 2 mm
and 5 %); with ``--hold-apex`` both. A tuning that misses writes ``hop_tuning.json`` and the
figure but no ``hop.json``, exit 3. Writes ``hop.json`` (the tuned hop), ``hop_tuning.json``,
``hop_tuning.png``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax
import numpy as np

from data import io
from pneuleg.commands import montecarlo_hop
from pneuleg.commands.common import flag_names, load_model, prepare_out
from pneuleg.commands.hop import load_hop
from pneuleg.runtime import CommandError
from pneuleg_jax import montecarlo
from pneuleg_jax.hop_params import Body, Hop, HopShape
from pneuleg_jax.hopping import hop_rollout
from pneuleg_jax.hopping_measures import flight_counts, hop_table
from pneuleg_jax.params import Gains, Params, as_dict
from pneuleg_jax.settings import Settings
from tune import hop as th

TARGET = 0.20
"""[m] The default target apex height of the foot."""
FREE = ("a_T", "p1f")
"""The tunables freed beside ``T_T`` by default."""
MARGIN = 0.005
"""[m] Stroke left in stance (no bottoming)."""
FIRST_HOP, LAST_HOP = 3, 7
"""The re-measured hops (1-based) from the drop: the first two climb from ``h0`` to the cycle."""
NOMINAL_TOL = 0.002
"""[m] A nominal tuning's re-measured hops must be this close to the target."""
ROBUST_REL = 0.05
"""A robust tuning's fresh plants must hop this close to the target (relative)."""
FRESH = 1000
"""Fresh plants of the robust check by default."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The hop tuning's options (``pneuleg tune``'s hook)."""
    parser.add_argument("--hop", metavar="F", help="tune this hop.json instead of the gains")
    parser.add_argument("--target-apex", type=float, metavar="M",
                        help=f"--hop: target foot apex [m] ({TARGET:g})")  # fmt: skip
    parser.add_argument("--hop-free", metavar="LIST",
                        help=f"--hop: tunables beside T_T ({','.join(FREE)}; of"
                             f" {','.join(th.SCALES)})")  # fmt: skip
    parser.add_argument("--fresh", type=int, metavar="N",
                        help=f"--hop --robust or --hold-apex: fresh plants of the check"
                             f" ({FRESH})")  # fmt: skip
    parser.add_argument("--hold-apex", action="store_true",
                        help="--hop: the tuned hop holds its flight time (t_air: the thrust"
                             " follows each hop's flight), checked on --fresh plants")  # fmt: skip


def refuse_hop_options(args: argparse.Namespace) -> None:
    """Without ``--hop``: refuse the hop tuning's options (they would do nothing)."""
    for flag, value in (("--target-apex", args.target_apex), ("--hop-free", args.hop_free),
                        ("--fresh", args.fresh),
                        ("--hold-apex", args.hold_apex or None)):  # fmt: skip
        if value is not None:
            raise ValueError(f"{flag}: has no effect without --hop F (a hop tuning)")


def _check_args(args: argparse.Namespace) -> None:
    from tune.api import T_FINAL

    servo = {"--shared": args.shared or None, "--alpha": args.alpha,
             "--no-corners": args.no_corners or None, "--scenario": args.scenario,
             "--no-casadi": args.no_casadi or None,
             "--t-final": None if args.t_final == T_FINAL else args.t_final,
             "--rounds": None if args.rounds == 6 else args.rounds}  # fmt: skip
    for flag, value in servo.items():
        if value is not None:
            raise ValueError(f"{flag}: has no effect with --hop (a hop tuning)")
    if args.robust < 0 or args.robust == 1:
        raise ValueError(f"--robust {args.robust}: must be 0 (nominal) or >= 2 samples")
    if not (args.robust or args.hold_apex):
        for flag, value in (("--spread", args.spread), ("--seed", args.seed),
                            ("--fresh", args.fresh)):  # fmt: skip
            if value is not None:
                raise ValueError(f"{flag}: has no effect without --robust N or --hold-apex"
                                 " (a nominal tuning, no fresh plants)")  # fmt: skip
    if args.robust and args.hold_apex:  # measured: t_air 366 periods, all 1000 fresh 10 % low
        raise ValueError("--hold-apex with --robust N: the held flight time is the tuned hop's"
                         " own on the nominal plant, on target only when tuned nominally; drop"
                         " --robust (holding the flight time is what makes it robust)")  # fmt: skip
    if args.fresh is not None and args.fresh < 1:
        raise ValueError(f"--fresh {args.fresh}: must be >= 1")
    if args.max_evals < 1:
        raise ValueError(f"--max-evals {args.max_evals}: must be >= 1")


def parse_free(text: str | None) -> tuple[str, ...]:
    if text is None:
        return FREE
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    bad = [n for n in names if n not in th.SCALES or n == "T_T"]
    if bad or len(set(names)) != len(names):
        raise ValueError(f"--hop-free {text}: give distinct names of {','.join(th.SCALES)}")
    return names


def _log(msg: str) -> None:
    sys.stderr.write(msg + "\n")
    sys.stderr.flush()


def remeasure(p: Params, body: Body, g: Gains, hop: Hop, shape: HopShape, st: Settings,
              counts: bool = False):  # fmt: skip
    """Hops 1..:data:`LAST_HOP` from the release with the DSP's whole periods (hop_table rows;
    with ``counts`` also the controller's flight count of each, ``flight_counts``)."""
    n = montecarlo_hop.horizon(hop, p, float(g.Tc), LAST_HOP)
    traj = hop_rollout(p, body, g, hop, shape, n, st, True)
    rows = hop_table(traj, hop, p.g)[:LAST_HOP]
    return (rows, flight_counts(np.asarray(traj.phase))[:LAST_HOP]) if counts else rows


def hold_flight_time(hop: Hop, rows: list, counts: list, Tc: float,
                     target: float) -> tuple[Hop, dict]:  # fmt: skip
    """``hop`` with ``t_air`` set from its own fixed-thrust cycle (``rows`` and ``counts`` of
    :func:`remeasure` with ``counts``, period ``Tc`` [s]): the flight count of the hop of
    :data:`FIRST_HOP`..:data:`LAST_HOP` whose apex is nearest ``target`` [m] (the counts jitter
    by +-1 period, about 1 mm of apex: the median would leave the held hop up to 2 mm off), so
    that the thrust length follows each hop's flight on other plants
    (:mod:`pneuleg_jax.hop_controller`); ``k_air`` and ``T_T_max`` as the hop file gives them.
    Raises ``ValueError`` when the fixed thrust did not complete those hops."""
    used = range(FIRST_HOP - 1, LAST_HOP)
    if len(counts) < LAST_HOP or len(rows) < LAST_HOP:
        raise ValueError(f"--hold-apex: the tuned hop completed {len(rows)} hops of {LAST_HOP}")
    nearest = min(used, key=lambda i: abs(rows[i]["apex_foot_m"] - target))
    n_air = int(counts[nearest])
    held = hop._replace(t_air=n_air * Tc, T_T_max=max(hop.T_T_max, hop.T_T))
    return held, {
        "t_air_s": held.t_air,
        "n_air": n_air,
        "flight_counts": counts,
        "k_air": float(held.k_air),
        "T_T_max_s": float(held.T_T_max),
        "from": f"the flight count of hop {nearest + 1}, the fixed-thrust hop of"
        f" {FIRST_HOP}..{LAST_HOP} nearest the target",
    }


def _hops_summary(rows: list, target: float) -> dict:
    used = rows[FIRST_HOP - 1 : LAST_HOP]
    apex = [r["apex_foot_m"] for r in rows]
    return {
        "apex_foot_m": apex,
        "air_g": [r["air_g"] for r in rows],
        "n_hops": len(rows),
        "mean_apex_m": float(np.mean([r["apex_foot_m"] for r in used])) if used else None,
        "mean_air_g": float(np.mean([r["air_g"] for r in used])) if used else None,
        "max_abs_apex_error_m": (
            max(abs(r["apex_foot_m"] - target) for r in used)
            if len(used) == LAST_HOP - FIRST_HOP + 1
            else None
        ),  # fmt: skip
        "bottomed": any(r["bottomed"] for r in rows),
    }


def tune_for_target(p: Params, body: Body, g: Gains, hop0: Hop, shape: HopShape, target: float,
                    st: Settings, free=FREE, samples: Params | None = None, max_evals: int = 80,
                    log=_log, hold_apex: bool = False) -> tuple[Hop, dict]:  # fmt: skip
    """Tune, re-measure tuned and untuned with whole periods; ``(tuned hop, report)``. With
    ``hold_apex`` the tuned hop holds its own flight time (:func:`hold_flight_time`) and is
    re-measured so; the fixed-thrust one is reported beside it."""
    t0 = time.perf_counter()
    measure = th.cycle_measure(body, g, shape, target, st)
    res = th.tune_hop(measure, hop0, p, target, free=free, samples=samples, margin=MARGIN,
                      max_evals=max_evals, log=log)  # fmt: skip
    tuned = Hop(**res.hop._asdict())
    start_T = res.on_target_start.T if res.on_target_start is not None else float(hop0.T_T)
    untuned = hop0._replace(T_T=float(start_T))
    untuned_rows = remeasure(p, body, g, untuned, shape, st)
    held = None
    if hold_apex and res.feasible:
        fixed = tuned._replace(t_air=0.0)
        fixed_rows, counts = remeasure(p, body, g, fixed, shape, st, counts=True)
        tuned, held = hold_flight_time(fixed, fixed_rows, counts, float(g.Tc), target)
        held["fixed_thrust"] = _hops_summary(fixed_rows, target)
        log(f"tune --hop: holding the flight time at {held['n_air']} periods")
    tuned_rows = remeasure(p, body, g, tuned, shape, st)
    t_hops = _hops_summary(tuned_rows, target)
    nominal_ok = bool(
        res.feasible and t_hops["max_abs_apex_error_m"] is not None
        and t_hops["max_abs_apex_error_m"] <= NOMINAL_TOL and not t_hops["bottomed"]
    )  # fmt: skip
    report = {
        "target_apex_m": target,
        "h0_m": float(hop0.h0),
        "free": ["T_T", *free],
        "robust_samples": 0 if samples is None else int(np.asarray(samples.ps).size),
        "feasible": bool(res.feasible),
        "evaluations": res.evaluations,
        "tuning_wall_s": res.wall_s,
        "tuned": {k: float(getattr(tuned, k)) for k in ("a_T", "T_T", *free)},
        "start": {k: float(getattr(hop0, k)) for k in ("a_T", "T_T", *free)},
        "untuned_T_T_on_target": float(start_T),
        "on_tuning_samples": {
            "mean_apex_m": float(np.mean(res.tuned.apex)),
            "mean_air_g": float(np.mean(res.tuned.air)) * 1e3,
            "max_z_max_m": float(np.max(res.tuned.z_max)),
        },
        "remeasured": {
            "hops": f"{FIRST_HOP}..{LAST_HOP} from the release at h0 = {hop0.h0:g} m,"
            " whole periods",
            "tuned": t_hops,
            "untuned": _hops_summary(untuned_rows, target),
        },
        "hold_apex": held,
        "nominal_within_m": NOMINAL_TOL,
        "nominal_ok": nominal_ok,
        "history": res.history,
        "wall_s": time.perf_counter() - t0,
    }
    return tuned, report


def robust_check(p: Params, body: Body, g: Gains, hop: Hop, shape: HopShape, target: float,
                 st: Settings, n: int, spread: float, seed: int) -> dict:  # fmt: skip
    """The tuned hop's apex at hop :data:`LAST_HOP` on ``n`` fresh plants (module docstring)."""
    values = montecarlo.sample_values(jax.random.key(seed + 1), p, n, spread, th.VARY)
    study = montecarlo_hop.run_hop_values(p, body, g, hop, shape, values, LAST_HOP, st)
    apex = study.measures["apex_foot_m"][:, -1]
    rel = np.abs(apex / target - 1.0)
    rel = np.where(np.isfinite(rel), rel, np.inf)
    return {
        "N": n, "spread": spread, "fields": list(th.VARY), "sampler": "montecarlo.sample_values",
        "seed": seed + 1, "hop": LAST_HOP, "within_rel": ROBUST_REL,
        "n_within": int(np.sum(rel <= ROBUST_REL)),
        "n_incomplete": int(np.sum(~np.all(study.measures["complete"], axis=1))),
        "worst_rel_error": float(np.max(rel)),
        "apex_foot_m": montecarlo.metric_stats(apex),
        "mean_air_g": float(np.nanmean(study.measures["air_g"][:, -1])),
        "samples_per_s": n / study.run_s,
        "ok": bool(np.all(rel <= ROBUST_REL)),
    }  # fmt: skip


def run(args: argparse.Namespace) -> int:
    """``pneuleg tune --hop F``."""
    _check_args(args)
    free = parse_free(args.hop_free)
    target = TARGET if args.target_apex is None else args.target_apex
    if not (np.isfinite(target) and 0.0 < target <= 1.0):
        raise ValueError(f"--target-apex {target:g}: must be a height in (0, 1] m")
    p, g, _, st = load_model(args, scenario=False)
    body, hop0, shape = load_hop(args, p)
    samples, spread, seed, fresh = None, th.SPREAD, 0, FRESH
    checked = bool(args.robust or args.hold_apex)  # the fresh plants' check runs
    if checked:
        spread = th.SPREAD if args.spread is None else args.spread
        seed = 0 if args.seed is None else args.seed
        fresh = FRESH if args.fresh is None else args.fresh
        with flag_names({"spread": "--spread"}):
            montecarlo.validate(p, max(args.robust, 2), spread, th.VARY)
    if args.robust:
        samples = th.plant_samples(p, args.robust, seed, spread)
    out = prepare_out(args.out)
    kind = f"robust, {args.robust} plants +-{spread:g}" if args.robust else "nominal"
    _log(f"tune --hop: {kind}, target apex {target * 1e3:g} mm, T_T and {', '.join(free)}")
    tuned, report = tune_for_target(p, body, g, hop0, shape, target, st, free, samples,
                                    args.max_evals, hold_apex=args.hold_apex)  # fmt: skip
    ok = report["nominal_ok"]
    if checked:
        _log(f"tune --hop: checking on {fresh} fresh plants")
        report["robust_check"] = robust_check(p, body, g, tuned, shape, target, st, fresh,
                                              spread, seed)  # fmt: skip
        ok = report["feasible"] and report["robust_check"]["ok"]
        if args.hold_apex:  # the plant it was tuned on must hop on target too
            ok = ok and report["nominal_ok"]
    report.update(ok=ok, params=as_dict(p), body=dict(body._asdict()), gains=as_dict(g),
                  hop_file=args.hop)  # fmt: skip
    io.write_json(out / "hop_tuning.json", report)
    figure(out / "hop_tuning.png", report)
    t = report["remeasured"]["tuned"]
    if not ok:
        reasons = []
        nominal_counts = args.hold_apex or not args.robust
        if not report["feasible"] or (nominal_counts and not report["nominal_ok"]):
            reasons.append(f"largest re-measured apex error {_mm(t['max_abs_apex_error_m'])}"
                           f" mm (limit {NOMINAL_TOL * 1e3:g}), feasible"
                           f" {report['feasible']}")  # fmt: skip
        if checked and not report["robust_check"]["ok"]:
            rc = report["robust_check"]
            reasons.append(f"{rc['N'] - rc['n_within']} of {rc['N']} fresh plants outside"
                           f" {ROBUST_REL:.0%}")  # fmt: skip
        why = "; ".join(reasons)
        raise CommandError(f"the hop tuning missed its target apex {target * 1e3:g} mm: {why};"
                           " hop_tuning.json written, no hop.json")  # fmt: skip
    io.write_json(out / "hop.json", {**tuned._asdict(), **shape._asdict()})
    u = report["remeasured"]["untuned"]
    print(
        f"tuned hop: a_T {tuned.a_T:.4g}, T_T {tuned.T_T * 1e3:.3f} ms; apex"
        f" {t['mean_apex_m'] * 1e3:.2f} mm (target {target * 1e3:g}), air {t['mean_air_g']:.3f} g"
        f" a hop (untuned at the same height {u['mean_air_g']:.3f} g) -> {out}"
    )  # fmt: skip
    return 0


def _mm(v) -> str:
    return "n/a" if v is None else f"{v * 1e3:.3f}"


def figure(path: Path, report: dict) -> None:
    """Apex and air per hop, tuned and untuned (whole periods from the release), the target."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4))
    for name, style in (("untuned", "s--"), ("tuned", "o-")):
        r = report["remeasured"][name]
        k = np.arange(1, r["n_hops"] + 1)
        a1.plot(k, np.array(r["apex_foot_m"]) * 1e3, style, label=name)
        a2.plot(k, r["air_g"], style, label=name)
    a1.axhline(report["target_apex_m"] * 1e3, color="k", lw=0.8, ls=":", label="target")
    a1.set_ylabel("foot apex [mm]")
    a2.set_ylabel("air per hop [g]")
    for ax in (a1, a2):
        ax.set_xlabel("hop")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f"hop tuned for {report['target_apex_m'] * 1e3:g} mm vs untuned (T_T only)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
