"""The whole identification: search, fit, curvature, second opinion, fit quality.

``identify(logs, base, ...)`` returns an :class:`Identification`: the identified
``Params``, a JSON-ready report (``identification.json``) and the simulated traces for the
figures. Nothing here writes files; ``pneuleg.commands.identify`` does, atomically, after
everything is computed.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from typing import Any, TextIO

import jax
import jax.numpy as jnp
import numpy as np

from data.logs import RigLog
from pneuleg_jax import Params, Settings
from pneuleg_jax.params import as_dict, check_params

from . import core, freerun, initial, noise
from .progress import STAGES as STAGES
from .progress import Progress
from .record import IdentificationReport
from .table import (  # noqa: F401 (the table's thresholds, as before)
    CORRELATION_FLAG,
    POOR_NULL_V,
    POOR_REL_STD,
    REL_STD_FLAG,
    Z95,
    parameter_table,
)
from .traces import _fit_quality, _segment_traces
from .traces import free_run as free_run
from .verdict import adequacy, excitation, residual_stats, status_of

SEGMENT = 50
"""Default segment length [periods] of the multiple shooting: with twice as long segments the
stick-slip segments' locals have several basins and fits from the search's best start ended in
poorer optima on the bundled logs."""
LOWER_COST_TOL = 1e-3
"""A second-solver cost below the first fit's by more than this (relative) is reported."""
AGREE_TOL = 0.01  # the second solver must agree within 1 % on every parameter
INTERVAL_SCOPE = (
    "the noise at this optimum only. The stick-slip events give the cost several local optima"
    " close in cost, and which one a fit reaches is not in the intervals: on the bundled logs,"
    " ten random starts ended within 1.5 % of each other's cost with parameters up to 0.5 %"
    " apart (Bv's spread four times its interval's half-width; python -m"
    " bench.identify_starts)"
)
"""What the 95 % intervals describe (``identification.json``, the demo report)."""
SEGMENT_PAD = 8
"""The segment count is padded to a multiple of this (empty segments), and the free runs' length
to a multiple of ``FREE_RUN_PAD`` rows, so that log sets of similar length share compilations."""
FREE_RUN_PAD = 1000
_DEFAULT_PARAMS = Params()
_DEFAULT_SETTINGS = Settings()


@dataclass
class Identification:
    """What ``identify`` found."""

    params: Params  # the plant with the identified values
    report: IdentificationReport  # identification.json (``report.to_json()``)
    traces: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)  # per log, SI
    ok: bool = True  # converged, inside the bounds, cost reduced, second opinion agrees
    problems: list[str] = field(default_factory=list)


def parse_free(text: str | None) -> tuple[str, ...]:
    """The list of free parameters (comma or space separated); refuses unknown or unfittable
    names (``ValueError`` naming ``free``)."""
    if text is None:
        return core.DEFAULT_FREE
    names = [n for n in text.replace(",", " ").split() if n]
    if not names:
        raise ValueError("free: empty list")
    for n in names:
        if n in ("Kv", "Kva"):
            raise ValueError(
                f"free = {n}: Cd, Kv and Kva enter the model only as the product Cd Kv Kva;"
                " free Cd (the flow gain) instead"
            )
        if n == "u0":
            raise ValueError("free = u0: the valves' nulls are fitted per valve, as u0_1 u0_2")
        if n not in core.BOUNDS:
            raise ValueError(f"free = {n}: not a fittable parameter; choose from {_fittable()}")
    if len(set(names)) != len(names):
        raise ValueError(f"free = {text!r}: a parameter is named twice")
    return tuple(names)


def _second_runs(fr, w_base, segs, base, cfg, max_nfev: int) -> list[dict]:
    """``scipy.optimize.least_squares`` from two starts: the fit's optimum, locals included
    (does another solver find a descent from it? Its result is the one compared), and the
    given parameters with the locals at the measurements (independent of the fit's path)."""
    runs = []
    for label, w0, d0 in (
        ("first fit's optimum", fr.w, fr.deltas),
        ("given parameters", w_base, None),
    ):
        w2, d2, c2, res2 = core.second_opinion(w0, segs, base, cfg, deltas0=d0, max_nfev=max_nfev)
        runs.append(
            {
                "start": label,
                "values": core.values_of(w2, cfg.free),
                "cost": c2,
                "nfev": int(res2.nfev),
                "status": int(res2.status),
                "message": str(res2.message),
                "w": w2,
                "deltas": d2,
            }
        )
    return runs


def _fittable() -> str:
    return " ".join(core.BOUNDS)


def _check_logs(logs: list[RigLog], base: Params) -> float:
    if not logs:
        raise ValueError("no log to identify from")
    tcs = [log.Tc for log in logs]
    Tc = tcs[0]
    for log, tc in zip(logs, tcs, strict=True):
        if abs(tc - Tc) > 1e-6 * Tc:
            raise ValueError(
                f"{log.source}: sample period {tc:g} s differs from {logs[0].source}'s {Tc:g} s"
            )
        if np.any(log.z > base.s + 1e-3):
            raise ValueError(f"{log.source}: positions beyond the stroke s = {base.s:g} m")
    return Tc


def identify(
    logs: list[RigLog],
    base: Params = _DEFAULT_PARAMS,
    *,
    free: tuple[str, ...] = core.DEFAULT_FREE,
    starts: int = 4,
    search_iters: int = 8,
    iters: int = 60,
    segment: int = SEGMENT,
    segment_pad: int = SEGMENT_PAD,
    seed: int = 0,
    heldout: list[RigLog] | None = None,
    second_opinion: bool = True,
    second_nfev: int = 200,
    refine_starts: int = 2,
    st: Settings = _DEFAULT_SETTINGS,
    stream: TextIO | None = sys.stderr,
    names: list[str] | None = None,
    heldout_names: list[str] | None = None,
) -> Identification:
    """Fit the ``free`` parameters of ``base`` to ``logs`` (see ``identify.core``).

    Args:
        logs: rig logs (SI), all with the same sample period.
        base: the plant; its values of the free parameters are the first start, the others
            stay fixed.
        free: parameters to fit (``core.BOUNDS``).
        starts: starting guesses searched together (vmapped); the first is ``base``, the
            second the equation-error estimate from the logs (:mod:`identify.initial`), the
            others drawn uniformly across the middle 70 % of each bound (seeded by ``seed``).
        search_iters: optax (Adam) iterations of the search (0: the starts as given, locals
            by Gauss-Newton only).
        iters: iteration limit of the final Levenberg-Marquardt fit.
        segment: segment length [periods] of the multiple shooting.
        segment_pad: the segment count is padded to a multiple of this (a benchmark of many
            log sets passes one count for all, so that they share their compilations).
        heldout: logs for validation only (not fitted).
        second_opinion: also solve with ``scipy.optimize.least_squares`` from ``base``.
        refine_starts: how many starts Levenberg-Marquardt finishes: the equation-error one
            and the search's best others (two: four cost three times the fit's time for the
            same optimum on the bundled logs).
        stream: where the progress (one line per stage, :class:`Progress`) goes; None for
            silence.

    Returns an :class:`Identification`; ``ok`` False (with ``problems``) if the fit hit its
    iteration limit, ended at a bound, did not reduce the loss, or the second solver disagrees
    (status "failed"), if the residuals are not the noise the logs show or a log's free run
    leaves it (status "inadequate", :func:`identify.verdict.adequacy`,
    :mod:`identify.freerun`), or if a free parameter is not determined by the logs (status
    "not_determined", :func:`identify.verdict.excitation` and the curvature).
    """
    if starts < 1:
        raise ValueError(f"starts = {starts}: must be >= 1")
    if search_iters < 0:
        raise ValueError(f"search_iters = {search_iters}: must be >= 0")
    if iters < 1:
        raise ValueError(f"iters = {iters}: must be >= 1")
    Tc = _check_logs(logs + list(heldout or []), base)
    check_params(base)
    start = core.initial_values(base, free)
    for n in free:
        b = core.BOUNDS[n]
        v = start[n]
        if not b.lo < v < b.hi:
            raise ValueError(f"{n} = {v:g}: the start must lie inside its bounds ({b.lo}, {b.hi})")
    if "Fs" in free and "Fc" in free:
        r = start["Fs"] / start["Fc"]
        if not core.FS_RATIO.lo < r < core.FS_RATIO.hi:
            raise ValueError(
                f"Fs / Fc = {r:g} at the start: must lie in ({core.FS_RATIO.lo:g},"
                f" {core.FS_RATIO.hi:g}); static friction is at least the Coulomb friction"
            )
    names = names or [log.source for log in logs]
    heldout = list(heldout or [])
    heldout_names = heldout_names or [log.source for log in heldout]
    cfg = core.Config(free=free, st=st, Tc=Tc)
    timing: dict[str, float] = {}
    t0 = time.perf_counter()

    assumed = {"z": core.SIGMA_Z, "p1": core.SIGMA_P, "p2": core.SIGMA_P}
    noise_est = [noise.estimate(log, assumed) for log in logs]
    sigmas = np.array([[q[c]["sigma"] for c in noise.CHANNELS] for q in noise_est])
    segs = core.make_segments(logs, segment, sigmas, pad_to=segment_pad)
    # Starts: the given values, the equation-error estimate (from the logs alone, so the result
    # does not hang on the guess), then random ones across the bounds.
    given = core.initial_values(base, free)
    w_base = core.w_of(given, free)
    progress = Progress(stream, () if second_opinion else ("second opinion",))
    progress.start("equation-error start")
    t = time.perf_counter()
    ee = initial.estimate(logs, base, st)
    timing["equation_error"] = time.perf_counter() - t
    progress.finish("equation-error start")
    w_ee = core.w_of({n: ee.values.get(n, v) for n, v in given.items()}, free)
    rng = np.random.default_rng(seed)
    w_random = core.random_w(rng, (max(starts - 2, 0), len(free)))
    w_starts = np.concatenate([w_base[None], w_ee[None], w_random])[:starts]
    xi_starts = np.asarray(core.w_to_xi(jnp.asarray(w_starts), free))

    # The search (optax) runs on the given and the random starts; the equation-error start is
    # refined as it is: a few Adam steps on the globals move it out of its basin (measured on
    # the bundled logs, tau_v 5.51 -> 5.0 ms, and the fit from there ended at 5 times the cost).
    searched = [i for i in range(len(w_starts)) if i != 1]
    progress.start("search")
    t = time.perf_counter()
    w_s, d_s, c_s, c_start = core.search(w_starts[searched], segs, base, cfg, iters=search_iters)
    timing["search"] = time.perf_counter() - t
    progress.finish("search")
    progress.start("Levenberg-Marquardt")
    t = time.perf_counter()
    # The search ranks its starts; the equation-error start and the best of the others
    # (``refine_starts`` in all) are refined together (vmapped) and the lowest final cost is
    # kept: the stick-slip segments give the fit local optima that a few Adam steps do not
    # tell apart.
    order = [searched[i] for i in np.argsort(np.where(np.isfinite(c_s), c_s, np.inf))]
    ranked = np.array(([1] if len(w_starts) > 1 else []) + order)[: max(1, refine_starts)]
    w_all = np.array(w_starts)
    w_all[searched] = w_s
    fits = core.refine(w_all[ranked], segs, base, cfg, max_iter=iters)
    timing["fit"] = time.perf_counter() - t
    progress.finish("Levenberg-Marquardt")
    final = np.array([x.cost for x in fits])
    best_fit = int(np.argmin(np.where(np.isfinite(final), final, np.inf)))
    best = int(ranked[best_fit])
    fr = fits[best_fit]
    progress.start("scans")
    t = time.perf_counter()
    fr, scans = core.polish(fr, segs, base, cfg, max_iter=iters)
    timing["scans"] = time.perf_counter() - t
    progress.finish("scans")
    encoder_rest = np.asarray(segs.rest, bool)
    # From here on, each segment starts in the friction mode the fit chose.
    segs = segs._replace(rest=jnp.asarray(fr.rest))
    runs: list[dict] = []
    adopted = None
    if second_opinion:
        progress.start("second opinion")
        t = time.perf_counter()
        runs = _second_runs(fr, w_base, segs, base, cfg, second_nfev)
        low = min(runs, key=lambda q: q["cost"])
        if low["cost"] < fr.cost * (1.0 - LOWER_COST_TOL):
            # The second solver found a lower optimum (the stick-slip cost has many close
            # ones): Levenberg-Marquardt goes on from there, and the check is repeated.
            new = core.levenberg_marquardt(
                low["w"][None], low["deltas"][None], np.asarray(fr.rest)[None], segs, base,
                cfg, max_iter=iters,
            )[0]  # fmt: skip
            if new.cost < fr.cost:
                adopted = {"from": low["start"], "cost_before": fr.cost, "cost": new.cost}
                fr = new._replace(iterations=fr.iterations + new.iterations, cost0=fr.cost0)
                runs = _second_runs(fr, w_base, segs, base, cfg, second_nfev)
        timing["second_opinion"] = time.perf_counter() - t
        progress.finish("second opinion")
    progress.start("curvature and fit quality")
    start_finals = [core.values_of(x.w, free) for x in fits]
    p_fit, du1, du2 = core.model_of(jnp.asarray(fr.w), base, free)
    p_fit = Params(*(float(x) for x in p_fit))
    values = core.values_of(fr.w, free)

    t = time.perf_counter()
    cv = core.curvature(fr.w, fr.deltas, segs, base, cfg)
    timing["curvature"] = time.perf_counter() - t

    problems: list[str] = []
    if not fr.converged:
        if fr.at_limit:
            problems.append(f"the fit stopped on its iteration limit ({iters}) before converging")
        else:
            problems.append("the fit could not reduce the loss further but has not converged")
    if not fr.cost < float(c_start[0]):
        problems.append(
            f"the loss was not reduced ({float(c_start[0]):.6g} at the given parameters,"
            f" {fr.cost:.6g} at the end)"
        )
    sig = np.asarray(jax.nn.sigmoid(jnp.asarray(fr.w)))
    at_bound = [
        n for n, s in zip(free, sig, strict=True) if s < core.AT_BOUND or s > 1 - core.AT_BOUND
    ]
    for n in at_bound:
        b = core.coordinate_bound(n, free)
        if b is core.FS_RATIO:
            problems.append(
                f"Fs / Fc = {values['Fs'] / values['Fc']:.6g} ended at a bound ({b.lo:g}..{b.hi:g})"
                + (
                    ": no static friction above the Coulomb friction is seen"
                    if values["Fs"] / values["Fc"] < 1.01
                    else ""
                )
            )
        else:
            problems.append(f"{n} = {values[n]:.6g} {b.unit} ended at a bound ({b.lo:g}..{b.hi:g})")

    # Parameters the logs cannot determine: by what they contain, then by the curvature.
    not_determined = excitation(logs, base, free, {n: values[n] - base.u0 for n in free
                                                   if n.startswith("u0_")})  # fmt: skip

    pt = parameter_table(cv, values, free, base, p_fit, at_bound, not_determined)
    table, corr, pairs, poorly, poor_list = pt.table, pt.corr, pt.pairs, pt.poorly, pt.poor_list
    verdict_lines, flow_gain, not_determined = pt.verdict_lines, pt.flow_gain, pt.not_determined

    # Fit quality, the figures' traces.
    t = time.perf_counter()
    lengths = [len(log) for log in logs]
    seg_tr, r_final = _segment_traces(fr.w, fr.deltas, segs, base, cfg, len(logs), lengths)
    stats = residual_stats(r_final, segs, names, cv.dof)
    n_max = -(-max(len(log) for log in logs + heldout) // FREE_RUN_PAD) * FREE_RUN_PAD
    first = [int(np.flatnonzero(segs.log_index == i)[0]) for i in range(len(logs))]
    spool_eq = [np.asarray(fr.deltas)[k, 4:6] * core.LOCAL_SCALE[4:6] for k in first]
    free_tr = [
        free_run(log, p_fit, float(du1), float(du2), st, n_max, e)
        for log, e in zip(logs, spool_eq, strict=True)
    ]
    quality = _fit_quality(names, logs, seg_tr, free_tr)
    traces = {
        n: {"t": np.asarray(log.t), "seg": s, "free": f, "log": log}
        for n, log, s, f in zip(names, logs, seg_tr, free_tr, strict=True)
    }
    # The free-run test (identify.freerun), on every log; a held-out log's free run is its
    # validation (its initial spools are not fitted: of at rest for the first voltages and at
    # null, the one whose free run is closer to the log, chosen per log and reported).
    h_noise = [noise.estimate(log, assumed) for log in heldout]
    runs_ = freerun.check_logs(
        dict(zip(names + heldout_names, logs + heldout, strict=True)), p_fit, float(du1),
        float(du2), st, n_max,
        {n: {c: q[c]["sigma"] for c in noise.CHANNELS}
         for n, q in zip(names + heldout_names, noise_est + h_noise, strict=True)},
    )  # fmt: skip
    heldout_quality = {}
    if heldout:
        h_free = [runs_[n]["free"] for n in heldout_names]
        heldout_quality = _fit_quality(heldout_names, heldout, [None] * len(heldout), h_free)
        for n in heldout_names:
            heldout_quality[n]["initial_spools"] = runs_[n]["initial_spools"]
        for n, log, f_ in zip(heldout_names, heldout, h_free, strict=True):
            traces[n] = {
                "t": np.asarray(log.t),
                "seg": None,
                "free": f_,
                "log": log,
                "heldout": True,
            }
    adequate = adequacy(stats, cv.s2, runs_)
    verdicts: list[str] = []  # the data's verdicts, apart from the fit's own problems
    if not adequate["adequate"]:
        verdicts.append(
            "the model does not explain these logs (worst: "
            + ", ".join(adequate["worst_channels"] or adequate["worst_logs"])
            + f"; chi^2/dof {cv.s2:.3g})"
        )
        verdicts += adequate["free_run_reasons"]
    if not_determined:
        verdicts.append(
            "not determined by these logs: "
            + "; ".join(f"{n} ({why})" for n, why in not_determined.items())
        )
    timing["fit_quality"] = time.perf_counter() - t

    # Second opinion.
    second: dict[str, Any] = {"solver": "none (disabled)"}
    progress.finish("curvature and fit quality")
    if second_opinion:
        runs = [{k: v for k, v in q.items() if k not in ("w", "deltas")} for q in runs]
        pick = runs[0]
        v2, c2 = pick["values"], pick["cost"]
        c_low = min(run["cost"] for run in runs)
        rel = {n: abs(v2[n] - values[n]) / abs(values[n]) for n in free}
        agree = max(rel.values()) <= AGREE_TOL
        second = {
            "solver": "scipy.optimize.least_squares (trf, LSMR trust-region solves; the same"
            " residuals, finite-difference Jacobian and friction modes), from two starts; the"
            " values compared are those from the first fit's optimum",
            "values": v2,
            "cost": c2,
            "runs": runs,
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
        if c_low < fr.cost * (1.0 - LOWER_COST_TOL):
            problems.append(
                f"the second solver found a lower cost ({c_low:.6g} against {fr.cost:.6g}):"
                " the first fit did not reach the best optimum"
            )
    timing["total"] = time.perf_counter() - t0
    status = status_of(problems, adequate["adequate"], not not_determined)
    problems += verdicts
    report = IdentificationReport(**{
        "status": status,
        "problems": problems,
        "free": list(free),
        "logs": names,
        "heldout_logs": heldout_names,
        "parameters": table,
        "valve_nulls": {n: values[n] for n in free if n.startswith("u0_")},
        "flow_gain": flow_gain,
        "correlation": {"names": list(free), "matrix": corr},
        "identifiability": {
            "verdict": " ".join(verdict_lines),
            "pairs": pairs,
            "not_determined": poorly,
            "poorly_determined": poor_list,
        },
        "fit": quality,
        "heldout_fit": heldout_quality,
        "adequacy": adequate,
        "initial_spools": {
            n: {
                "method": "fitted: two locals of the log's first segment (voltage equivalents"
                " u_eq, spool = Kv (u_eq - u0)), started from the better of rest for the first"
                " voltages and null",
                "u_eq_V": [
                    float(u[0] - d + e)
                    for u, d, e in zip((log.u1, log.u2), (du1, du2), spool_eq[i], strict=True)
                ],
                "at_rest_for_first_voltage_V": [float(log.u1[0] - du1), float(log.u2[0] - du2)],
                "null_V": [float(base.u0 + du1), float(base.u0 + du2)],
            }
            for i, (n, log) in enumerate(zip(names, logs, strict=True))
        },  # fmt: skip
        "noise_model": {
            "assumed": {"sigma_z_m": core.SIGMA_Z, "sigma_p_Pa": core.SIGMA_P},
            "estimated": {
                n: {c: q[c] for c in noise.CHANNELS} for n, q in zip(names, noise_est, strict=True)
            },
            "estimate_method": "from each log alone (identify.noise): the encoder's smallest"
            " count step / sqrt(12); the pressures' robust second differences / sqrt(6), floored"
            " at the converter's step / sqrt(12). The weights are one over these; the intervals"
            " rest on them (and on the residuals, cluster-robust)",
            "residuals": stats,
            "sigma_z_m": float(np.median(sigmas[:, 0])),
            "sigma_p_Pa": float(np.median(sigmas[:, 1:])),
            "residual_variance": cv.s2,
            "dof": cv.dof,
            "n_data": cv.n_data,
            "interval_method": (
                "curvature at the optimum: the Gauss-Newton J^T J of the weighted residuals with"
                " the segment locals eliminated (Schur complement S); covariance S^-1 M S^-1"
                " with M the sum over segments of the score outer products (cluster-robust:"
                " residuals within a segment may be correlated); 95 % = +-1.96 sigma, in log"
                " space for positive parameters. std_relative_gauss_newton: s^2 S^-1 with"
                " s^2 = chi^2/dof, for comparison"
            ),
            "interval_scope": INTERVAL_SCOPE,
        },
        "optimizer": {
            "segment_periods": segment,
            "segments": int(segs.z.shape[0]),
            "friction_modes": {
                "method": "each segment starts at rest or sliding; the encoder's guess (at rest"
                " where it shows no count change over +-5 samples), then per segment the mode"
                " of lower cost at the fitted globals (core.reseat_locals)",
                "at_rest": int(np.sum(fr.rest)),
                "sliding": int(np.sum(~fr.rest)),
                "changed_from_encoder_guess": int(np.sum(fr.rest != encoder_rest)),
            },
            "search": {
                "method": "optax.adam on the globals + Gauss-Newton on the segment locals, vmapped",
                "starts": starts,
                "equation_error": {
                    "method": "identify.initial: the equation of motion and the chamber"
                    " equation with the measured states put in (the second start)",
                    "values": ee.values,
                    "counts": ee.counts,
                    "not_estimated": ee.notes,
                },
                "iterations": search_iters,
                "seed": seed,
                "start_values": [
                    dict(zip(free, [float(v) for v in core.xi_to_values(x, free)], strict=True))
                    for x in xi_starts
                ],
                "costs_after_search": {
                    int(i): float(c) for i, c in zip(searched, c_s, strict=True)
                },  # by start (1, the equation-error one, is not searched)
                "refined": [int(i) for i in ranked],
                "final_costs": final,
                "final_values": start_finals,
                "best": best,
            },
            "fit": {
                "method": "Levenberg-Marquardt (More's scaling, block normal equations with the"
                " locals eliminated by the Schur complement) from the equation-error start"
                f" and the search's best, {len(ranked)} starts together, vmapped; the lowest"
                " final cost kept",
                # Summed over the runs that led to the result (the refine rounds and the
                # scans' runs); the limit holds for each run.
                "iterations": fr.iterations,
                "iteration_limit_per_run": iters,
                "converged": fr.converged,
                "cost_start": fr.cost0,
                "cost": fr.cost,
                "history": fr.history,
                "scans": scans,
                "scan_method": "each free parameter in turn moved by each of core.SCAN with"
                " the locals refitted; Levenberg-Marquardt from a lower cost (stick-slip"
                " events make the cost step where no derivative sees it); repeated while a"
                " sweep helps",
            },
        },
        "second_opinion": second,
        "timing_s": timing,
        "params": as_dict(p_fit),
    })  # fmt: skip
    if any(n.startswith("u0_") for n in free):
        report.params_note = (
            "params.json has one valve null u0; it holds the mean of the fitted u0_1 and u0_2"
        )
        p_fit = p_fit._replace(
            u0=float(np.mean([values.get("u0_1", base.u0), values.get("u0_2", base.u0)]))
        )
        report.params = as_dict(p_fit)
    return Identification(p_fit, report, traces, ok=not problems, problems=problems)
