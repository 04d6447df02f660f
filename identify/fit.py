"""The whole identification: search, fit, curvature, second opinion, fit quality.

``identify(logs, base, ...)`` returns an :class:`Identification`: the identified
``Params``, a JSON-ready report (``identification.json``) and the simulated traces for the
figures. Nothing here writes files; ``pneuleg.commands.identify`` does, atomically, after
everything is computed.

The stages live in their own modules: the starts, search and Levenberg-Marquardt fits in
:mod:`identify.starts`, the second opinion in :mod:`identify.second`, the fit's problems and
the data's verdicts in :mod:`identify.verdict`, the free runs in :mod:`identify.traces` and
:mod:`identify.freerun`, the report's sections in :mod:`identify.record`.
"""

from __future__ import annotations

import inspect
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from typing import Any, TextIO

import jax.numpy as jnp
import numpy as np

from data.logs import RigLog
from pneuleg_jax import Params, Settings
from pneuleg_jax.params import as_dict, check_params

from . import core, freerun, lag, leak, noise, prediction, profile, record, stretches, traces
from .progress import STAGES as STAGES
from .progress import Progress
from .record import INTERVAL_SCOPE as INTERVAL_SCOPE
from .record import IdentificationReport
from .second import AGREE_TOL as AGREE_TOL
from .second import LOWER_COST_TOL as LOWER_COST_TOL
from .second import consult
from .second import summary as second_summary
from .starts import multistart
from .table import (  # noqa: F401 (the table's thresholds, as before)
    CORRELATION_FLAG,
    POOR_NULL_V,
    POOR_REL_STD,
    REL_STD_FLAG,
    Z95,
    parameter_table,
)
from .traces import _fit_quality
from .traces import free_run as free_run
from .verdict import (
    adequacy,
    data_verdicts,
    excitation,
    fit_problems,
    not_determined_at_bound,
    residual_stats,
    status_of,
)

SEGMENT = 50
"""Default segment length [periods] of the multiple shooting: with twice as long segments the
stick-slip segments' locals have several basins and fits from the search's best start ended in
poorer optima on the bundled logs."""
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
    fit: core.FitResult | None = None  # the final fit: globals (w), locals, modes, cost


@dataclass
class _Fitted:
    """One attempt fitted, up to its scans, with the leak test at their optimum
    (:func:`_fitted`): enough for :func:`identify` to decide on a fit with the leaks before the
    rest of the attempt (second opinion, intervals, free runs, verdicts: ``judge``) is spent on
    a sealed fit that one replaces. On the bundled logs that rest took 16 s of the sealed
    fit's 46 (family-25 EPYC, 2026-12-24)."""

    params: Params  # the plant with the fitted values
    fit: core.FitResult | None  # (None: a test's stand-in)
    cost: float  # the fit's half chi-square
    leak: dict  # identify.leak.test at ``fit``
    seconds: float  # the attempt's time so far
    judge: Callable[[], Identification]  # the rest of the attempt (once)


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


def _check_start(base: Params, free: tuple[str, ...]) -> None:
    """The given values of the free parameters must lie inside their bounds."""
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


RETRY_STARTS = 4
"""Random starts a refused fit's second attempt adds (:func:`identify`), with a new seed and
one more start finished by Levenberg-Marquardt. A fit in a poorer local optimum fails every
adequacy test as a model that does not explain the logs would. Measured on seed 13's
``bench.identify_random`` (2 starts, 3 search iterations; 2026-12-24): of its 10 refused
plants the second attempt ended lower in 6, by more than 0.1 % in three (the dead band of
plant 23 from cost 649731 to 511194; plant 8's sensor lag from 2248.2 to 2245.2; the
effect-free plant 7 from 2177.4 to 2160.9, the optimum its fit from the truth reaches, at
Cd's bound: failed instead of inadequate), and made none adequate. The effect-free plant 21,
refused with a lag its logs do not have, ended at the same cost (1582.18) from 6 starts: a
search failure this does not find (its equation-error start's fit ends at 10740 whatever the
starts). The second attempt took 0.6 to 2 times the first's time."""
RETRY_MAX_S = 120.0
"""A refused fit is tried again only when its first attempt took at most this [s]: a long
log's minutes are not doubled (the report says it was not retried)."""
RETRY_STATUSES = ("inadequate", "failed")
LEAK_T_FIT = 2.0
"""After a leak test that finds a significant leak (:mod:`identify.leak`), a chamber's leak is
fitted where its estimate lies this many standard errors above zero (:func:`_with_leaks`)."""


def _with_leaks(first: _Fitted | Identification, base: Params, free: tuple[str, ...]):
    """``(base, free, added, warm)`` for a fit with the chambers' leaks (``Params.G1 G2``)
    where the first fit's leak test finds them jointly significant (:func:`leak.significant`),
    each chamber's whose estimate lies :data:`LEAK_T_FIT` standard errors above zero: ``base``
    with those leaks added (its other values the given ones, the second opinion's start), and
    ``warm``, the starts from the first fit's values and the test's estimates (:func:`_attempt`'s);
    None where the test finds none, or none positive.

    Whether the leak moves a parameter (the test's ``shown``, :data:`identify.leak.MOVE_MIN`)
    decides only whether a sealed fit (``fit_leaks`` False, ``--sealed``) is refused: as the
    rule for fitting it was knife-edge. On the bundled logs the sealed fit from the
    equation-error start ends at half chi-square 7299.32, where the leak (chi^2 161) moves
    ``Cd`` by 0.87 standard errors, and at 7190.94 (the second opinion's) by 1.23; 8 of the 10
    random guesses of ``bench.identify_starts`` (2026-12-24, 19:53) ended sealed at 7188 to
    7299, the 2 with the leak fitted at 7097 and 7107. With every significant leak fitted,
    all 10 end with it, at 7093 to 7126 (22:55, on a Zen 5 machine, where the rule of before
    left 7 of the 10 sealed)."""
    q = first.leak if isinstance(first, _Fitted) else first.report.adequacy.get("leak")
    if not q or not leak.significant(q):
        return None
    pairs = zip(core.LEAKS, q["G_kg_per_s_Pa"], q["t"], strict=True)
    # the test estimates the leak beyond the plant's own (0 unless a parameter file gave one)
    added = {k: float(getattr(first.params, k)) + g for k, g, t in pairs
             if k not in free and t > LEAK_T_FIT}  # fmt: skip
    if not added:
        return None
    leaky = base._replace(**added)
    more = free + tuple(added)
    try:
        _check_start(leaky, more)
    except ValueError:  # an estimate beyond its bound
        return None
    warm: tuple[core.FitResult, ...] = ()
    if first.fit is not None:
        # From the first fit's locals and modes, two starts: its globals (nulls too) with the
        # leaks' estimates, and the test's one step of them all. Neither is always the better:
        # on seed 13's plant 2 of bench.identify_random the first ended at cost 1293 (the sealed
        # fit's 1202), the second at 1171; on plant 29 at 1351 and 1387.
        xi = np.asarray(core.w_to_xi(jnp.asarray(first.fit.w), free))
        for step in (0.0, np.asarray(q["step_xi"])):
            values = dict(zip(free, [float(v) for v in core.xi_to_values(xi + step, free)],
                              strict=True))  # fmt: skip
            warm += (first.fit._replace(w=core.w_of(values | added, more)),)
    return leaky, more, tuple(added), warm


RESEAL_GAIN = 5.0
"""Where the fit with the leaks ends more than this many times the leak test's predicted gain (half
its chi^2) below the sealed fit, the sealed fit stopped in a poorer basin, and its leak test, a
score test that holds at the sealed optimum, was not made at one: the sealed fit is done again
from the leaky fit's optimum and tested there (:func:`_resealed`; so too where the leaky fit
leaves a fitted leak not determined). The bundled logs' real leak gains at most 2.6 times (chi^2
161; half chi-square 7299 or 7191 sealed, 7093 to 7126 with the leak); the issue's full design
of ``bench.identify_random --seed 2027``, plant 24 (no leak), gained 7000 times (chi^2 20.1 at a
sealed cost of 144666; 5022 with ``G2``, which the logs then hardly constrained; from the truth,
the sealed fit's leak test read chi^2 6.3)."""


def _resealed(leaky: Identification, a: dict, more: tuple[str, ...], cost: float, q: dict):
    """``(fit, record)``: the sealed fit (arguments ``a``) done again from the optimum of the
    fit with the leaks ``leaky`` (globals ``more``; its leaks dropped, its locals and friction
    modes kept) where that one ended :data:`RESEAL_GAIN` times the sealed leak test ``q``'s
    predicted gain below the sealed fit's ``cost``, or left a fitted leak not determined (seed
    13's plant 21 of ``bench.identify_random``, no leak: sealed at 1582.18, chi^2 306, then 1161.80
    with ``G2`` at a relative standard deviation of 97, a gain of 2.7 times); ``fit`` (a
    :class:`_Fitted`) where it ends below ``cost`` and its own leak test finds no significant
    leak, else None; ``record`` what was found (None where it was not tried)."""
    cost2 = leaky.report.optimizer["fit"]["cost"]
    gain = cost - cost2
    free = a["free"]
    table = getattr(leaky.report, "parameters", None) or {}
    vague = [k for k in more if k not in free and not table.get(k, {}).get("determined", True)]
    if leaky.fit is None or not gain > 0 or not (gain > RESEAL_GAIN * 0.5 * q["chi2"] or vague):
        return None, None
    values = core.values_of(leaky.fit.w, more)
    warm = leaky.fit._replace(w=core.w_of({k: values[k] for k in free}, free))
    if vague:
        why = (
            f"the fit with the leaks left {' '.join(vague)} not determined: whether the"
            " sealed fit's leak test was made at the sealed optimum is checked"
        )
    else:
        why = (
            f"the fit with the leaks ended {gain:.6g} below the sealed fit, more than"
            f" {RESEAL_GAIN:g} times its leak test's predicted gain (chi^2 / 2 ="
            f" {0.5 * q['chi2']:.3g}): the sealed fit was not at the sealed optimum"
        )
    if a["stream"] is not None:
        print(f"identify: {why}; the sealed fit again from there", file=a["stream"], flush=True)
    again = _fitted(**(a | {"warm": (warm,)}))
    ok = again.cost < cost and not leak.significant(again.leak)
    record = {"cost": again.cost, "leak_test": again.leak, "kept": ok, "why": why}
    return (again if ok else None), record


def identify(
    logs: list[RigLog],
    base: Params = _DEFAULT_PARAMS,
    *,
    retry_starts: int = RETRY_STARTS,
    fit_leaks: bool = True,
    **kw: Any,
) -> Identification:
    """Fit the free parameters of ``base`` to ``logs`` (see ``identify.core``; the keyword
    arguments and their defaults: :func:`_attempt`'s); a fit refused as inadequate or failed
    is tried once more, from ``retry_starts`` more random starts (0: never), and the attempt
    of lower cost is the result.

    Where the fit's leak test finds a significant leak (:mod:`identify.leak`) and
    ``fit_leaks``, the fit is done again with the leaking chambers' ``G1 G2`` free beside the
    others, from the first fit's values and the test's estimates (:func:`_with_leaks`): the
    plant has the leak (``pneuleg_jax.chamber.leak_flow``), sealed only by default. That fit
    (tried again where refused) is the result where it ends lower, as a fit that holds the
    first (``G = 0``) should; ``optimizer.leak_fit`` says what the sealed fit found.

    A search that ends in a poorer optimum is refused by the same tests as a model that does
    not explain the logs (:data:`RETRY_STARTS`); the second attempt tells them apart where the
    first start's basin was the trouble. ``identification.json``'s ``optimizer.retry`` says
    whether it ran, both attempts' costs and statuses, and which was kept.
    """
    if retry_starts < 0:
        raise ValueError(f"retry_starts = {retry_starts}: must be >= 0")
    bound = _ATTEMPT.bind(logs, base, **kw)  # a TypeError names an unknown argument
    bound.apply_defaults()
    a = bound.arguments
    stream = a["stream"]
    t = time.perf_counter()
    # The sealed fit is judged only where it is the result: not where its leak test (at the
    # scans' optimum) finds a leak and the fit with the leaks ends lower.
    fitted = _fitted(**a)
    leaky = _with_leaks(fitted, a["base"], a["free"]) if fit_leaks else None
    first = None
    if leaky is None:
        first = fitted.judge()
        if fit_leaks and first.fit is not fitted.fit:  # the second opinion moved the fit
            leaky = _with_leaks(first, a["base"], a["free"])
        if leaky is None:
            return _retried(first, time.perf_counter() - t, a, retry_starts)
    # A fit refused for its leak is not tried again sealed: more starts do not mend a model.
    if stream is not None:
        print(f"identify: the logs show a leak (identify.leak); fitting {' '.join(leaky[2])}"
              " beside the others", file=stream, flush=True)  # fmt: skip
    a_sealed = a
    a = a | {"base": leaky[0], "free": leaky[1], "warm": leaky[3]}
    t = time.perf_counter()
    second = _retried(_attempt(**a), time.perf_counter() - t, a | {"warm": ()}, retry_starts)
    cost2 = second.report.optimizer["fit"]["cost"]
    # The fit with the leaks holds the sealed one (G = 0): a higher cost is a search that failed.
    if first is None and not cost2 < fitted.cost:
        first = fitted.judge()
    cost = fitted.cost if first is None else first.report.optimizer["fit"]["cost"]
    sealed = {"status": "not judged (the fit with the leaks replaced it)", "cost": cost,
              "leak_test": fitted.leak}  # fmt: skip
    if first is not None:
        sealed |= {"status": first.report.status, "leak_test": first.report.adequacy["leak"]}
    method = ("the sealed fit's leak test found a significant leak (identify.leak); the chambers"
              f" whose leak it put above {LEAK_T_FIT:g} standard errors are fitted beside the"
              " others")  # fmt: skip
    again, resealed = _resealed(second, a_sealed, leaky[1], cost, sealed["leak_test"])
    if again is not None:
        t = time.perf_counter()
        judged = again.judge()
        res = _retried(judged, again.seconds + time.perf_counter() - t, a_sealed, retry_starts)
        if first is None:
            sealed["status"] = "not judged (the sealed fit done again replaced it)"
        res.report.optimizer["leak_fit"] = {
            "fitted": [], "kept": "sealed, fitted again from the fit with the leaks",
            "sealed_fit": sealed, "with_the_leaks": {"fitted": list(leaky[2]), "cost": cost2},
            "resealed": resealed, "method": method,
        }  # fmt: skip
        return res
    kept = second if cost2 < cost else first
    assert kept is not None
    kept.report.optimizer["leak_fit"] = {
        "fitted": list(leaky[2]),
        "kept": "with the leaks" if kept is second else "sealed (the fit with the leaks ended"
        f" higher, at cost {cost2:.8g})",
        "sealed_fit": sealed,
        "method": method,
    }  # fmt: skip
    if resealed is not None:
        kept.report.optimizer["leak_fit"]["resealed"] = resealed
    kept.report.timing_s["sealed_fit"] = (
        fitted.seconds if first is None else first.report.timing_s["total"]
    )
    return kept


def _retried(first: Identification, took: float, a: dict, retry_starts: int) -> Identification:
    """``first`` (of the arguments ``a``, ``took`` seconds), or where it was refused and
    ``retry_starts`` allows, the lower of it and a second attempt (:func:`identify`)."""
    starts, seed, refine_starts, stream = a["starts"], a["seed"], a["refine_starts"], a["stream"]
    status = first.report.status
    if status not in RETRY_STATUSES or retry_starts == 0:
        return first
    cost = first.report.optimizer["fit"]["cost"]
    retry: dict = {"first_attempt": {"status": status, "cost": cost, "starts": starts,
                                     "seed": seed, "seconds": took}}  # fmt: skip
    if took > RETRY_MAX_S:
        retry["ran"] = False
        retry["why_not"] = f"the first attempt took {took:.0f} s (> {RETRY_MAX_S:g} s)"
        first.report.optimizer["retry"] = retry
        return first
    more = dict(starts=starts + retry_starts, seed=seed + 1, refine_starts=refine_starts + 1)
    if stream is not None:
        print(
            f"identify: the fit was refused ({status}, cost {cost:.6g}); a second attempt from"
            f" {more['starts']} starts (seed {more['seed']}) before saying so",
            file=stream,
            flush=True,
        )
    t = time.perf_counter()
    second = _attempt(**(a | more))
    took2 = time.perf_counter() - t
    cost2 = second.report.optimizer["fit"]["cost"]
    kept = second if cost2 < cost else first
    retry.update(
        ran=True,
        second_attempt={"status": second.report.status, "cost": cost2, **more, "seconds": took2},
        kept="second" if kept is second else "first",
        method="a fit refused as inadequate or failed is tried once more from more random"
        " starts (identify.fit.RETRY_STARTS); the attempt of lower cost is the result",
    )
    kept.report.optimizer["retry"] = retry
    kept.report.timing_s["total_both_attempts"] = took + took2
    return kept


def _attempt(*args: Any, **kw: Any) -> Identification:
    """One attempt of :func:`identify`, whole (:func:`_fitted`'s arguments)."""
    return _fitted(*args, **kw).judge()


def _fitted(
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
    max_fit_s: float | None = stretches.MAX_FIT_S,
    warm: tuple[core.FitResult, ...] = (),
) -> _Fitted:
    """One attempt of :func:`identify`: fit the ``free`` parameters of ``base`` to ``logs``,
    up to the scans and the leak test at their optimum; the rest (its ``judge``) on demand.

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
        max_fit_s: logs longer than this in all [s] are fitted on their most informative
            stretches, and what the rest would change is checked (:mod:`identify.stretches`);
            None fits every row.
        warm: fits of the same logs' segments to go on from, their globals in ``free``'s
            coordinates (``starts``, ``search_iters`` and ``refine_starts`` then unused:
            :func:`identify.starts.multistart`).

    ``judge()`` returns an :class:`Identification`; ``ok`` False (with ``problems``) if the fit
    hit its iteration limit, ended at a bound, did not reduce the loss, or the second solver
    disagrees (status "failed"), if the residuals are not the noise the logs show or a log's
    free run leaves it (status "inadequate", :func:`identify.verdict.adequacy`,
    :mod:`identify.freerun`), or if a free parameter is not determined by the logs (status
    "not_determined", :func:`identify.verdict.excitation` and the curvature).
    """
    if starts < 1:
        raise ValueError(f"starts = {starts}: must be >= 1")
    if search_iters < 0:
        raise ValueError(f"search_iters = {search_iters}: must be >= 0")
    if iters < 1:
        raise ValueError(f"iters = {iters}: must be >= 1")
    if max_fit_s is not None and not max_fit_s > 0:
        raise ValueError(f"max_fit_s = {max_fit_s}: must be > 0 (or None: fit every row)")
    Tc = _check_logs(logs + list(heldout or []), base)
    check_params(base)
    _check_start(base, free)
    names = names or [log.source for log in logs]
    heldout = list(heldout or [])
    heldout_names = heldout_names or [log.source for log in heldout]
    cfg = core.Config(free=free, st=st, Tc=Tc)
    timing: dict[str, float] = {}
    t0 = time.perf_counter()

    # Each log's own noise, the segments weighted by it.
    assumed = {"z": core.SIGMA_Z, "p1": core.SIGMA_P, "p2": core.SIGMA_P}
    noise_est = [noise.estimate(log, assumed) for log in logs]
    sigmas = np.array([[q[c]["sigma"] for c in noise.CHANNELS] for q in noise_est])
    # Long logs: the fit on their most informative stretches, each one's noise its log's
    # (identify.stretches); the rest is checked after the second opinion.
    whole = (logs, names, sigmas)
    chosen = stretches.choose(logs, base.u0, max_fit_s) if max_fit_s is not None else None
    if chosen is not None:
        logs = [stretches.cut(logs[s.log], s) for s in chosen]
        names = [stretches.name(names[s.log], whole[0][s.log], s) for s in chosen]
        noise_est = [noise_est[s.log] for s in chosen]
        sigmas = sigmas[[s.log for s in chosen]]
    segs = core.make_segments(logs, segment, sigmas, pad_to=segment_pad)
    for x in warm:
        if np.shape(x.w) != (len(free),) or np.shape(x.deltas)[0] != segs.z.shape[0]:
            raise ValueError(
                f"warm: a fit of {np.shape(x.w)[0]} globals and {np.shape(x.deltas)[0]}"
                f" segments; these logs have {segs.z.shape[0]} segments and {len(free)}"
                " parameters are free"
            )

    # The starts, the search, Levenberg-Marquardt from the best (identify.starts).
    skip = () if second_opinion else ("second opinion",)
    rest_chunks = None  # the rest's length over the fit's (the progress estimate's)
    if chosen is not None:
        fitted = sum(s.b - s.a for s in chosen)
        rest_chunks = (sum(len(log) for log in whole[0]) - fitted) / fitted
    progress = Progress(stream, skip, rest_chunks)
    ms = multistart(logs, segs, base, cfg, st, starts=starts, search_iters=search_iters,
                    iters=iters, refine_starts=refine_starts, seed=seed, progress=progress,
                    timing=timing, warm=warm)  # fmt: skip

    # The scans across the cost's stick-slip steps (identify.scans).
    progress.start("scans")
    t = time.perf_counter()
    fr, scans = core.polish(ms.fit, segs, base, cfg, max_iter=iters)
    timing["scans"] = time.perf_counter() - t
    progress.finish("scans")
    encoder_rest = np.asarray(segs.rest, bool)
    # From here on, each segment starts in the friction mode the fit chose.
    segs = segs._replace(rest=jnp.asarray(fr.rest))
    # The curvature (computed again below only where the second opinion moves the fit) and the
    # chambers' leaks at the scans' optimum (identify.leak).
    progress.start("curvature and leak test")
    t = time.perf_counter()
    # fused on stretches, as the rest check's AD Jacobian (identify.jacobian.UNFUSED)
    cv0 = core.curvature(fr.w, fr.deltas, segs, base, cfg, fused=chosen is not None)
    leak0 = leak.test(cv0, segs, free)
    timing["curvature"] = time.perf_counter() - t
    progress.finish("curvature and leak test")
    p0 = Params(*(float(x) for x in core.model_of(jnp.asarray(fr.w), base, free)[0]))
    scanned = fr
    took = time.perf_counter() - t0

    def judge(fr: core.FitResult) -> Identification:
        """The rest of the attempt on the scanned fit ``fr``."""
        t1 = time.perf_counter()
        # The second opinion (identify.second), which may carry the fit to a lower optimum.
        runs: list[dict] = []
        adopted = None
        if second_opinion:
            progress.start("second opinion")
            t = time.perf_counter()
            fr, runs, adopted = consult(fr, ms.w_base, segs, base, cfg, second_nfev, iters)
            timing["second_opinion"] = time.perf_counter() - t
            progress.finish("second opinion")

        # Long logs: the rows left out of the fit, their locals fitted at the fitted globals
        # (identify.stretches); their step is taken beside the curvature.
        part = None
        if chosen is not None:
            progress.start("rest of the logs")
            t = time.perf_counter()
            left = stretches.complement(chosen, whole[0], segment)
            rest_logs = [stretches.cut(whole[0][s.log], s) for s in left]
            rest_sigmas = whole[2][[s.log for s in left]]
            part = stretches.check_rest(fr.w, segs, rest_logs, rest_sigmas, segment, base, cfg,
                                        [whole[1][s.log] for s in left])  # fmt: skip
            timing["rest_of_the_logs"] = time.perf_counter() - t
            progress.finish("rest of the logs")

        # The curvature, the fit's problems and the parameter table (identify.verdict, .table).
        progress.start("fit quality")
        p_fit, du1, du2 = core.model_of(jnp.asarray(fr.w), base, free)
        p_fit = Params(*(float(x) for x in p_fit))
        values = core.values_of(fr.w, free)
        cv, leak_q = cv0, leak0
        if fr is not scanned:  # the second opinion carried the fit to a lower optimum
            t = time.perf_counter()
            cv = core.curvature(fr.w, fr.deltas, segs, base, cfg, fused=chosen is not None)
            leak_q = leak.test(cv, segs, free)
            timing["curvature"] += time.perf_counter() - t
        lag_q = lag.test(cv, segs, cfg.Tc)  # the pressure readings' lag (identify.lag)

        rest_q = None  # what the rows left out of the fit would change (identify.stretches)
        if part is not None:
            rest_q = stretches.rest_step(cv.S, part, cv.cov_xi, cv.s2, free, Z95)
        blind = tuple(n for n, v in zip(free, np.diag(cv.cov_gn), strict=True) if np.isinf(v))
        problems, at_bound = fit_problems(fr, float(ms.c_start[0]), iters, free, values, blind)
        # Parameters the logs cannot determine: by what they contain, then by the curvature.
        not_determined = not_determined_at_bound(at_bound, values, free, blind) | excitation(
            logs, base, free, {n: values[n] - base.u0 for n in free if n.startswith("u0_")}
        )
        # The friction terms' intervals from the cost's own rise (identify.profile).
        t = time.perf_counter()
        with np.errstate(divide="ignore", invalid="ignore"):
            effect = dict(zip(free, np.diag(cv.cov_xi) / np.diag(cv.cov_gn), strict=True))
        prof = profile.intervals(fr, segs, base, cfg, cv.s2, effect, values)
        timing["profile"] = time.perf_counter() - t
        pt = parameter_table(cv, values, free, base, p_fit, at_bound, not_determined, prof)
        not_determined = pt.not_determined

        # Fit quality, the figures' traces, the free-run test on every log (identify.freerun); a
        # held-out log's free run is its validation (its initial spools are not fitted: of at rest
        # for the first voltages and at null, the one that passes the test best, chosen per log
        # and reported).
        t = time.perf_counter()
        n_max = -(-max(len(log) for log in logs + heldout) // FREE_RUN_PAD) * FREE_RUN_PAD
        seg_tr, free_tr, spool_eq, r_final = traces.fitted(
            fr, segs, base, cfg, logs, p_fit, float(du1), float(du2), st, n_max
        )
        stats = residual_stats(r_final, segs, names, cv.dof)
        quality = _fit_quality(names, logs, seg_tr, free_tr)
        traces_ = {
            n: {"t": np.asarray(log.t), "seg": s, "free": f, "log": log}
            for n, log, s, f in zip(names, logs, seg_tr, free_tr, strict=True)
        }
        h_noise = [noise.estimate(log, assumed) for log in heldout]
        all_logs = dict(zip(names + heldout_names, logs + heldout, strict=True))
        log_sigmas = {n: {c: q[c]["sigma"] for c in noise.CHANNELS}
                      for n, q in zip(all_logs, noise_est + h_noise, strict=True)}  # fmt: skip
        runs_ = freerun.check_logs(all_logs, p_fit, float(du1), float(du2), st, n_max, log_sigmas,
                                   dict(zip(names, spool_eq, strict=True)))  # fmt: skip
        # Models within the reported intervals (identify.prediction), replayed on each held-out
        # log and on each log whose free run failed: does a held-out free run test the fit, and is
        # a failed one farther than the parameters' spread allows (identify.freerun)?
        cov = prediction.reported_covariance(cv.cov_xi, pt.table, free)
        sets = prediction.draws(values, cov, free, prediction.ENSEMBLE)
        spreads = {
            n: prediction.spread(
                log, p_fit, base.u0, sets, st, n_max, runs_[n]["spools"], runs_[n]["free"]
            )
            for n, log in all_logs.items()
            if n in heldout_names or freerun.failed(runs_[n])
        }
        for n in runs_:
            if freerun.failed(runs_[n]):
                runs_[n] = freerun.allow_parameters(runs_[n], all_logs[n], log_sigmas[n],
                                                    spreads[n].ms)  # fmt: skip
        heldout_quality, h_traces = freerun.heldout(runs_, heldout_names, heldout)
        for n, log in zip(heldout_names, heldout, strict=True):
            q = prediction.judge(log, runs_[n], p_fit, base.u0, sets, st, n_max, spreads[n])
            heldout_quality[n]["free_run_determined"] = q
            if not q["determined"]:
                heldout_quality[n]["note"] = prediction.line(n, q, runs_[n]["rms_z_m"])
        traces_.update(h_traces)
        adequate = adequacy(stats, cv.s2, runs_, lag_q, rest_q, leak_q)
        verdicts = data_verdicts(adequate, not_determined, cv.s2)  # apart from the fit's problems
        timing["fit_quality"] = time.perf_counter() - t
        progress.finish("fit quality")

        stretch_q = stretches.summary(chosen, whole[0], whole[1], max_fit_s, rest_q)
        if rest_q is not None and not rest_q["passed"]:
            problems.append(stretches.line(rest_q, stretch_q["fitted_s"], stretch_q["logs_s"]))

        second: dict = {"solver": "none (disabled)"}
        if second_opinion:
            second, disagreements = second_summary(runs, values, free, adopted, fr.cost)
            problems += disagreements
        timing["total"] = took + time.perf_counter() - t1
        status = status_of(problems, adequate["adequate"], not not_determined)
        problems += verdicts
        report = IdentificationReport(**{
            "status": status,
            "problems": problems,
            "free": list(free),
            "logs": names,
            "heldout_logs": heldout_names,
            "stretches": stretch_q,
            "parameters": pt.table,
            "valve_nulls": {n: values[n] for n in free if n.startswith("u0_")},
            "flow_gain": pt.flow_gain,
            "correlation": {"names": list(free), "matrix": pt.corr},
            "identifiability": {
                "verdict": " ".join(pt.verdict_lines),
                "pairs": pt.pairs,
                "not_determined": pt.poorly,
                "poorly_determined": pt.poor_list,
            },
            "fit": quality,
            "heldout_fit": heldout_quality,
            "adequacy": adequate,
            "initial_spools": record.initial_spools(names, logs, du1, du2, spool_eq, base.u0),
            "noise_model": record.noise_model(names, noise_est, sigmas, stats, cv),
            "optimizer": record.optimizer(
                ms, fr, scans, segs, encoder_rest, free=free, segment=segment, starts=starts,
                search_iters=search_iters, seed=seed, iters=iters,
            ),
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
        if warm:
            report.optimizer["search"] = {
                "method": "none: Levenberg-Marquardt went on from fits of the same segments, their"
                " globals, locals and friction modes (identify.starts._warm)",
                "equation_error": report.optimizer["search"]["equation_error"],
                "start_values": [core.values_of(x.w, free) for x in warm],
                "final_costs": [float(c) for c in ms.final],
            }
        return Identification(p_fit, report, traces_, ok=not problems, problems=problems, fit=fr)

    return _Fitted(p0, scanned, scanned.cost, leak0, took, partial(judge, scanned))


_ATTEMPT = inspect.signature(_fitted).replace(return_annotation="Identification")
identify.__signature__ = _ATTEMPT.replace(  # type: ignore[attr-defined]
    parameters=[
        *_ATTEMPT.parameters.values(),
        inspect.Parameter(
            "retry_starts", inspect.Parameter.KEYWORD_ONLY, default=RETRY_STARTS, annotation="int"
        ),
        inspect.Parameter(
            "fit_leaks", inspect.Parameter.KEYWORD_ONLY, default=True, annotation="bool"
        ),
    ]
)
