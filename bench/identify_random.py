"""Randomized identification benchmark: ``python -m bench.identify_random [--plants N]``.

Every plant is a random rig of :mod:`bench.random_rig` (its own integration, start conventions,
sensors; an unmodelled effect in every third plant) with a random experiment design, identified
from the MODEL.md defaults with ``Fs Fc Bv tau_v Cd u0_1 u0_2`` free. Per plant it records the
status, each parameter's error against the truth and whether its 95 % interval holds it, and the
held-out log's free-run position error with the fitted against the true parameters (the same
model; the fit's free run with the initial spools the identifier chose, the truth's with the
rig's own, at null, not the better of the two for the log, which would give the truth a choice
made after seeing the log). Written after every plant, so an
interrupted run keeps what finished.

A wrong answer reported ok: status ok while a parameter that the report neither flags as not
determined nor as poorly determined (``identify.table.poorly_determined``: its 95 % interval
wider than +-10 %, tau_v's and Cd's than +-5 %, a null's than +-0.02 V, re-derived here from the
interval) misses its
tolerance (10 % friction terms, 5 % tau_v and Cd, 0.02 V the nulls), or the held-out error ratio
exceeds 1.5 while the report calls that free run determined (``identify.prediction``: at most
10 % of the draws within the reported intervals replay it 1.5x closer than the fit). The strict
count (any miss in an ok plant, flagged or not) is reported beside it.
Beside each interval, the fit's joint 95 % region (:func:`joint`): whether the truth lies inside
it, counted over the ok and over the adequate plants (``joint_region_covers_truth``).
``--resummarize FILE`` recomputes the summary of a saved run. ``--from-truth`` also fits each
plant from the truth's values (the nulls at their mean; one start, no search) and records that
fit's status, cost and errors beside the plant's (``from_truth``): a lower optimum there is a
search failure, the same cost or a higher one is the cost's own preference (or its flatness).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
import traceback
from pathlib import Path

import numpy as np

from bench import identify_calibrate

TOL = {"Fs": 0.10, "Fc": 0.10, "Bv": 0.10, "tau_v": 0.05, "Cd": 0.05}
TOL_NULL_V = 0.02
TOL_LEAK = 0.25
"""A fitted leak (``G1 G2``, fitted where the sealed fit's leak test showed one) within this of
the rig's: the issue names no tolerance for it; this one is ours. A leak fitted on a rig
without one is an error of any size."""
RATIO_OK = 1.5
LOWER_FROM_TRUTH = 1e-3  # a fit from the truth this much lower in cost found another optimum
FREE = ("Fs", "Fc", "Bv", "tau_v", "Cd", "u0_1", "u0_2")
OUT = Path(__file__).with_name("identify_random.json")
VERDICT_OUT = Path(__file__).with_name("identify_random_verdict.json")


def judge(rig, res, held, st) -> dict:
    """One plant's record: status, errors, interval coverage, held-out error ratio."""
    from bench import random_rig
    from identify import fit
    from identify.fit import FREE_RUN_PAD

    rep = res.report
    truth = rig.truth()
    params = {}
    for n in FREE + tuple(k for k in ("G1", "G2") if k in rep["free"]):
        r = rep["parameters"][n]
        if n.startswith("u0_"):
            err, tol = r["value"] - truth[n], TOL_NULL_V
        elif n in ("G1", "G2"):
            err = r["value"] / truth[n] - 1 if truth[n] > 0 else float("inf")
            tol = TOL_LEAK
        else:
            err, tol = r["value"] / truth[n] - 1, TOL[n]
        ci = r.get("ci95")
        params[n] = {
            "truth": truth[n],
            "value": r["value"],
            "error": err,
            "within_tolerance": abs(err) <= tol,
            "determined": r.get("determined", True),
            "reason": r.get("reason"),
            "ci95": ci,
            "covered": None if not ci else bool(ci[0] <= truth[n] <= ci[1]),
            "std": {k: r.get(k) for k in ("std_relative", "std_relative_gauss_newton")},
        }
    joint_q = joint(rep, truth)
    # Held-out: the fitted free run's z error against the true parameters' (same model).
    name = "heldout"
    fitted = res.traces[name]["free"]
    n_max = -(-len(held) // FREE_RUN_PAD) * FREE_RUN_PAD
    du1, du2 = rig.u0_1 - rig.p.u0, rig.u0_2 - rig.p.u0

    def rms(f):
        return float(np.sqrt(np.mean((f["z"] - held.z) ** 2)))

    # The truth's free run starts as the rig did: spools at null (random_rig starts every run
    # there; the held-out log's first row is its pre-trigger's). The better of rest and null
    # for the truth, a choice made after seeing the log, is recorded beside it.
    true_runs = {
        k: rms(fit.free_run(held, rig.p, du1, du2, st, n_max, k)) for k in ("rest", "null")
    }
    e_true = true_runs[random_rig.INITIAL_SPOOLS]
    e_fit = rms(fitted)
    ratio = e_fit / max(e_true, 1e-9)
    wrong = [n for n, q in params.items() if q["determined"] and not q["within_tolerance"]] + (
        ["heldout"] if ratio > RATIO_OK else []
    )
    return {
        "status": rep["status"],
        "problems": rep["problems"],
        "adequate": rep["adequacy"]["adequate"],
        "chi2_per_dof": rep["adequacy"]["chi2_per_dof"],
        "cost": rep["optimizer"]["fit"]["cost"],
        "lag1_pressure_max": max(
            q[c]["lag1_autocorrelation"]
            for q in rep["noise_model"]["residuals"].values()
            for c in ("p1", "p2")
        ),
        "params": params,
        "joint": joint_q,
        "free_run": rep["adequacy"]["free_run"],
        "pressure_lag": rep["adequacy"]["pressure_lag"],
        "leak": rep["adequacy"].get("leak"),
        "status_without_free_run": _without_free_run(rep),
        "adequate_without_free_run": rep["adequacy"]["adequate_without_free_run"],
        "heldout_rms_z_m": {
            "fitted": e_fit,
            "true": e_true,
            "ratio": ratio,
            "true_best_spools": min(true_runs.values()),
        },
        # the report's own verdict: is the held-out free run determined well enough to test
        # the fit (identify.prediction)? A ratio miss where it says not is a flagged miss.
        "heldout_free_run_determined": rep["heldout_fit"][name]["free_run_determined"],
        "misses": wrong,
    }


def joint(rep: dict, truth: dict[str, float]) -> dict | None:
    """Whether the truth lies inside the fit's joint 95 % region, not only inside each interval:
    its squared Mahalanobis distance from the fitted values over the determined parameters
    (a fitted leak only where the rig has one), in the fit's coordinates
    (:mod:`identify.coords`: logs of the positive parameters), with the covariance the report
    gives (``correlation`` and each ``std_relative``, widened where the profile widened an
    interval: ``identify.prediction.reported_covariance``, the held-out verdict's draws), beside
    the chi-square quantile of its dimension. Each interval can hold the truth while a
    combination the logs pin far tighter (a correlation of -0.985) misses it. None where no
    parameter is determined or the region is degenerate (a covariance not positive definite):
    such a plant is left out of the counts (:func:`_joint_coverage`)."""
    from scipy import stats

    from identify import coords, prediction

    free = tuple(rep["correlation"]["names"])
    table = rep["parameters"]
    values = {n: table[n]["value"] for n in free}
    std = np.array([
        table[n]["std_relative"] * (1.0 if coords.BOUNDS[n].log else abs(values[n]))
        for n in free
    ])  # fmt: skip
    with np.errstate(invalid="ignore"):
        cov = np.asarray(rep["correlation"]["matrix"], dtype=float) * np.outer(std, std)
    cov = prediction.reported_covariance(cov, table, free)
    use = [
        i for i, n in enumerate(free)
        if table[n].get("determined", True) and np.isfinite(cov[i, i]) and truth.get(n, 0.0) > 0.0
    ]  # fmt: skip
    if not use:
        return None
    names = tuple(free[i] for i in use)
    dx = coords.values_to_xi(truth, names) - coords.values_to_xi(values, names)
    c = cov[np.ix_(use, use)]
    ev, V = np.linalg.eigh(0.5 * (c + c.T))
    if not ev.min() > 0.0:
        return None
    m2 = float(np.sum((V.T @ dx) ** 2 / ev))
    k = len(use)
    return {
        "names": list(names),
        "mahalanobis2": m2,
        "chi2_95": float(stats.chi2.ppf(0.95, k)),
        "covered": bool(m2 <= stats.chi2.ppf(0.95, k)),
        "p_value": float(stats.chi2.sf(m2, k)),
    }


def from_truth(rec: dict, other: dict) -> dict:
    """The fit from the truth's values (``--from-truth``) beside the plant's own ``rec``: its
    status, cost and errors, and whether it reached a lower optimum (the search missed it) or
    not (the cost itself prefers the plant's own optimum, or is flat between them)."""
    return {
        "status": other["status"],
        "cost": other["cost"],
        "errors": {n: q["error"] for n, q in other["params"].items()},
        "lower_optimum": other["cost"] < rec["cost"] * (1.0 - LOWER_FROM_TRUTH),
    }


def _without_free_run(rep) -> str:
    """The status the report would have without the free-run test (``identify.freerun``)."""
    a = rep["adequacy"]
    if rep["status"] != "inadequate" or not a.get("adequate_without_free_run", False):
        return rep["status"]
    determined = all(q.get("determined", True) for q in rep["parameters"].values())
    return "ok" if determined else "not_determined"


def status_at(r: dict, t_max: float) -> str:
    """A record's status with the free-run test at threshold ``t_max`` (from its recorded T)."""
    s = r.get("status_without_free_run", r["status"])
    if s in ("failed", "inadequate", "crashed"):
        return s
    return "inadequate" if _fails(r, t_max) else s


def _fails(r: dict, t_max: float) -> bool:
    return any(
        q.get("tested") and max(q["T"].values()) > t_max for q in r.get("free_run", {}).values()
    )


def _flag(records: list[dict]) -> None:
    """Per parameter: ``poorly`` (the identifier's rule, from the 95 % interval) and ``flagged``
    (not determined or poorly determined); per plant: the misses the report did not flag."""
    from identify.table import Z95, poorly_determined

    for r in records:
        for n, q in r["params"].items():
            ci = q["ci95"]
            if not ci:
                q["poorly"] = False
            else:  # every free parameter but the nulls has a log coordinate
                rel = 0.0 if n.startswith("u0_") else math.log(ci[1] / ci[0]) / (2 * Z95)
                q["poorly"] = bool(poorly_determined(n, rel, (ci[1] - ci[0]) / 2))
            q["flagged"] = (not q["determined"]) or q["poorly"]
        unflagged = [
            n for n, q in r["params"].items() if not q["flagged"] and not q["within_tolerance"]
        ]
        ratio = r["heldout_rms_z_m"].get("ratio", 0.0)
        unflagged += ["heldout"] if ratio > RATIO_OK and _heldout_determined(r) else []
        r["unflagged_misses"] = unflagged
        r["wrong_answer_reported_ok"] = r["status"] == "ok" and bool(r["unflagged_misses"])


def _heldout_determined(r: dict) -> bool:
    """The report's verdict on the plant's held-out free run (runs before it: determined)."""
    return r.get("heldout_free_run_determined", {"determined": True})["determined"]


def summarize(records: list[dict]) -> dict:
    _flag(records)
    ok = [r for r in records if r["status"] == "ok"]
    eff = [r for r in records if r["effect"]]
    pairs = [q for r in ok for q in r["params"].values() if q["determined"] and q["ci95"]]
    return {
        "plants": len(records),
        "status_counts": {
            s: sum(r["status"] == s for r in records)
            for s in sorted({r["status"] for r in records})
        },
        "adequate": sum(r["adequate"] for r in records),
        "inadequate": sum(not r["adequate"] for r in records),
        "with_effect": len(eff),
        "with_effect_flagged_inadequate": sum(not r["adequate"] for r in eff),
        "without_effect_flagged_inadequate": sum(
            not r["adequate"] for r in records if not r["effect"]
        ),
        "ok_params_within_tolerance": sum(
            q["within_tolerance"] for r in ok for q in r["params"].values() if q["determined"]
        ),
        "ok_params_determined": sum(q["determined"] for r in ok for q in r["params"].values()),
        "ok_params_within_10pct": sum(
            abs(q["error"]) <= 0.10
            for r in ok
            for n, q in r["params"].items()
            if q["determined"] and not n.startswith("u0_")
        ),
        "ok_params_within_5pct": sum(
            abs(q["error"]) <= 0.05
            for r in ok
            for n, q in r["params"].items()
            if q["determined"] and not n.startswith("u0_")
        ),
        "interval_coverage_ok_plants": (
            sum(q["covered"] for q in pairs) / len(pairs) if pairs else None
        ),
        "interval_pairs": len(pairs),
        "joint_region_covers_truth": _joint_coverage(records),
        "heldout_ratio_ok_plants": sorted(r["heldout_rms_z_m"]["ratio"] for r in ok),
        "wrong_answers_reported_ok": sum(r["wrong_answer_reported_ok"] for r in records),
        "ok_plants_with_any_miss_flagged_or_not": sum(bool(r["misses"]) for r in ok),
        "ok_plants_heldout_free_run_not_determined": sum(not _heldout_determined(r) for r in ok),
        "ok_params_flagged_poorly_determined": sum(
            q["poorly"] for r in ok for q in r["params"].values()
        ),
        "seconds_per_plant_median": float(np.median([r["seconds"] for r in records])),
        "pressure_lag_shown": {
            "with_sensor_lag": _shown(records, "pressure_lag", "sensor_lag", True),
            "without_sensor_lag": _shown(records, "pressure_lag", "sensor_lag", False),
        },
        "leak_shown": {
            "with_leak": _shown(records, "leak", "leak", True),
            "without_leak": _shown(records, "leak", "leak", False),
        },
        "free_run_test": {f"T_MAX={t:g}": _at(records, t) for t in (3.0, 5.0, 12.0)},
    }


def _joint_coverage(records: list[dict]) -> dict:
    """``"k of n"`` (:func:`joint`): of the ok plants and of every adequate one (its determined
    parameters), those whose joint 95 % region holds the truth (runs before the check: none)."""
    out = {}
    for key, mine in (
        ("ok_plants", [r for r in records if r["status"] == "ok"]),
        ("adequate_plants", [r for r in records if r["adequate"]]),
    ):
        q = [r["joint"] for r in mine if r.get("joint")]
        out[key] = f"{sum(j['covered'] for j in q)} of {len(q)}"
    return out


def _shown(records: list[dict], test: str, effect: str, has: bool) -> str:
    """``"k of n"``: of the plants with (``has``) or without the ``effect``, those whose report's
    adequacy ``test`` (``pressure_lag``: ``identify.lag``; ``leak``: ``identify.leak``) shows
    it (runs before the test: none); a leak that was fitted (``leak_fit``) was shown by the
    sealed fit's test, one the sealed fit done again from the leaky fit's optimum did not
    confirm (``identify.fit._resealed``: nothing fitted) was not."""
    mine = [r for r in records if (r["effect"] == effect) == has and r["status"] != "crashed"]
    fitted = [test == "leak" and bool((r.get("leak_fit") or {}).get("fitted")) for r in mine]
    shown = sum(
        bool((r.get(test) or {}).get("shown") or f) for r, f in zip(mine, fitted, strict=True)
    )
    return f"{shown} of {len(mine)}"


def _at(records: list[dict], t_max: float) -> dict:
    """The verdict with the free-run test at ``t_max``: status counts, wrong answers reported
    ok, and against the status without the test: refused plants that were ok and right (false
    alarms) and ok and wrong (detections). The identifier adds the fit's intervals' spread to a
    free run's allowance only where it failed at ``identify.freerun.T_MAX`` (its ``T``
    includes it there, ``T_start_only`` beside it), so below ``T_MAX`` a log between ``t_max``
    and ``T_MAX`` counts with the start's spread alone: the counts there are an upper bound on
    the alarms."""
    runs = [r for r in records if r["status"] != "crashed"]
    st = {r["plant"]: status_at(r, t_max) for r in runs}
    before = [r for r in runs if r.get("status_without_free_run") == "ok"]
    right = [r for r in before if not r["unflagged_misses"]]
    wrong = [r for r in before if r["unflagged_misses"]]
    return {
        "status_counts": {s: sum(v == s for v in st.values()) for s in sorted(set(st.values()))},
        "wrong_answers_reported_ok": [
            r["plant"] for r in runs if st[r["plant"]] == "ok" and r["unflagged_misses"]
        ],
        "ok_and_right_without_test": [r["plant"] for r in right],
        "of_which_refused_false_alarm": [r["plant"] for r in right if st[r["plant"]] != "ok"],
        "ok_and_wrong_without_test": [r["plant"] for r in wrong],
        "of_which_refused_detected": [r["plant"] for r in wrong if st[r["plant"]] != "ok"],
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.identify_random", description=__doc__)
    ap.add_argument("--plants", type=int, default=30)
    ap.add_argument("--seed", type=int, default=13)
    ap.add_argument("--max-logs", type=int, default=2)
    ap.add_argument("--min-s", type=float, default=0.5, help="shortest log [s]")
    ap.add_argument("--max-s", type=float, default=1.2, help="longest log [s]")
    ap.add_argument("--starts", type=int, default=2)
    ap.add_argument("--search-iters", type=int, default=3)
    ap.add_argument("--iters", type=int, default=60)
    ap.add_argument(
        "--retry-starts",
        type=int,
        default=None,
        help="random starts a refused fit's second attempt adds (default: the identifier's"
        " own, identify.fit.RETRY_STARTS; 0: no second attempt)",
    )
    ap.add_argument(
        "--segment",
        type=int,
        default=None,
        help="the multiple shooting's segment length [periods] (default: the identifier's own,"
        " identify.fit.SEGMENT)",
    )
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--only", metavar="LIST", help="plant indices to run (comma separated)")
    ap.add_argument(
        "--n-sub", type=int, default=None, help="the identifier's substeps (default: its own)"
    )
    ap.add_argument(
        "--count-z", type=float, metavar="M", help="every rig's encoder count [m] (default: drawn)"
    )
    ap.add_argument(
        "--lsb-p", type=float, metavar="PA", help="every rig's pressure step [Pa] (default: drawn)"
    )
    ap.add_argument(
        "--calibrate", action="store_true", help="the free-run test's calibration (true model)"
    )
    ap.add_argument(
        "--from-truth",
        action="store_true",
        help="also fit each plant from the truth's values (one start, no search): a search"
        " failure or the cost's own optimum",
    )
    ap.add_argument("--resummarize", type=Path, metavar="FILE", help="recompute a run's summary")
    args = ap.parse_args(argv)
    for flag, v in (("--count-z", args.count_z), ("--lsb-p", args.lsb_p)):
        if v is not None and not (v > 0.0 and math.isfinite(v)):
            ap.error(f"{flag} {v!r}: a sensor's step must be a positive number")
        if v is not None and args.calibrate:
            ap.error(f"{flag} has no effect with --calibrate (its rigs keep their drawn sensors)")
    if args.segment is not None and args.segment < 2:
        ap.error(f"--segment {args.segment}: a segment needs at least two periods")
    if args.resummarize:
        from identify import freerun

        doc = json.loads(args.resummarize.read_text())
        for r in doc.get("plants", []):  # the status at today's threshold, from the recorded T
            if "status_without_free_run" in r:
                r["status"] = status_at(r, freerun.T_MAX)
                before = r.get(
                    "adequate_without_free_run",
                    r["adequate"] or r["status_without_free_run"] in ("ok", "not_determined"),
                )
                r["adequate"] = before and not _fails(r, freerun.T_MAX)
        if "plants" in doc:
            doc["summary"] = summarize(doc["plants"])
        if "calibration" in doc:
            doc["calibration"].update(identify_calibrate.alarms(doc["calibration"], freerun.T_MAX))
        args.resummarize.write_text(json.dumps(doc, indent=1, default=float))
        print(json.dumps(doc.get("summary"), indent=1, default=float))
        return 0
    os.environ.setdefault("JAX_NUM_CPU_DEVICES", "1")
    import jax

    jax.config.update("jax_enable_x64", True)
    from bench import random_rig
    from identify import core, fit
    from pneuleg_jax import Params, Settings

    if args.retry_starts is None:
        args.retry_starts = fit.RETRY_STARTS

    st = Settings() if args.n_sub is None else Settings(n_sub=args.n_sub)
    if args.calibrate:
        cal = identify_calibrate.calibrate(args, st)
        old = json.loads(args.out.read_text()) if args.out.exists() else {}
        old["calibration"] = cal
        args.out.write_text(json.dumps(old, indent=1, default=float))
        return 0
    only = None if args.only is None else {int(k) for k in args.only.split(",")}
    # One segment count for every plant: one compilation for all.
    rows = math.ceil(args.max_s / random_rig.TC) + 100
    if args.segment is None:
        args.segment = fit.SEGMENT
    pad = args.max_logs * math.ceil(rows / args.segment) + 1
    records: list[dict] = []
    t_all = time.perf_counter()
    for i in range(args.plants):
        if only is not None and i not in only:
            continue
        rng = np.random.default_rng([args.seed, i])
        effect = random_rig.EFFECTS[(i // 3) % 3] if i % 3 == 2 else None
        n_logs = int(rng.integers(1, args.max_logs + 1))
        durations = rng.uniform(args.min_s, args.max_s, n_logs)
        rig, runs, held_run = random_rig.draw_case(rng, effect, n_logs, durations)
        # other sensors on the same rig and design: the draws after this one are unchanged
        rig = rig._replace(
            count_z=rig.count_z if args.count_z is None else args.count_z,
            lsb_p=rig.lsb_p if args.lsb_p is None else args.lsb_p,
        )
        logs = [random_rig.simulate(rig, r, rng) for r in runs]
        held = random_rig.simulate(rig, held_run, rng)
        t = time.perf_counter()
        kw = {
            "free": FREE,
            "iters": args.iters,
            "segment": args.segment,
            "segment_pad": pad,
            "seed": i,
            "heldout": [held],
            "second_opinion": False,
            "stream": None,
            "names": [f"log{k}_{r.kind}" for k, r in enumerate(runs)],
            "st": st,
            "heldout_names": ["heldout"],
        }
        try:
            res = fit.identify(
                logs,
                Params(),
                starts=args.starts,
                search_iters=args.search_iters,
                retry_starts=args.retry_starts,
                **kw,
            )
            rec = judge(rig, res, held, st)
            rec["retry"] = res.report.optimizer.get("retry")
            rec["leak_fit"] = res.report.optimizer.get("leak_fit")
            if args.from_truth:
                truth = rig.truth()
                base = rig.p._replace(u0=0.5 * (truth["u0_1"] + truth["u0_2"]))
                res = fit.identify(logs, base, starts=1, search_iters=0, retry_starts=0, **kw)
                rec["from_truth"] = from_truth(rec, judge(rig, res, held, st))
        except Exception as exc:  # a crash is a result too: recorded, not hidden
            rec = {
                "status": "crashed",
                "problems": [repr(exc), traceback.format_exc()],
                "adequate": False,
                "params": {},
                "misses": [],
                "heldout_rms_z_m": {},
            }
        rec.update(
            plant=i,
            effect=effect,
            effect_size={"leak": rig.leak, "dead_band_V": rig.dead_band, "lag_s": rig.lag},
            design=[{"kind": r.kind, "rows": len(g)} for r, g in zip(runs, logs, strict=True)],
            sensors={"sigma_p_Pa": rig.sigma_p, "lsb_p_Pa": rig.lsb_p, "count_z_m": rig.count_z},
            seconds=time.perf_counter() - t,
        )
        records.append(rec)
        print(
            f"plant {i}: {rec['status']} effect={effect} misses={rec['misses']}"
            f" lag={(rec.get('pressure_lag') or {}).get('lag_s', float('nan')) * 1e3:.3g} ms"
            f" t={(rec.get('pressure_lag') or {}).get('t', float('nan')):.3g}"
            f" ratio={rec['heldout_rms_z_m'].get('ratio', float('nan')):.3g}"
            f" {rec['seconds']:.0f} s"
            + (
                f" from the truth: {rec['from_truth']['status']}, cost"
                f" {rec['from_truth']['cost']:.6g} against {rec['cost']:.6g}"
                if "from_truth" in rec
                else ""
            ),
            file=sys.stderr,
            flush=True,
        )
        doc = {
            "command": "python -m bench.identify_random " + " ".join(argv or sys.argv[1:]),
            "settings": vars(args) | {"out": str(args.out), "segments_padded_to": pad},
            "free": FREE,
            "tolerances": TOL | {"u0_V": TOL_NULL_V, "heldout_ratio": RATIO_OK},
            "device": f"{jax.devices()[0].platform} x{len(jax.devices())}",
            "wall_s": time.perf_counter() - t_all,
            "summary": summarize(records),
            "plants": records,
            "n_segment_locals": core.N_LOCAL,
        }
        args.out.write_text(json.dumps(doc, indent=1, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
