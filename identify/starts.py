"""The identification's multi-start: the starting guesses (the given values, the equation-error
estimate, random ones), the search over them and the Levenberg-Marquardt fits of the best
(``identify.fit``'s first stages)."""

from __future__ import annotations

import time
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from data.logs import RigLog
from pneuleg_jax import Params, Settings

from . import core, initial
from .lm import FitResult, continue_at_limit, levenberg_marquardt
from .progress import Progress


class MultiStart(NamedTuple):
    w_base: np.ndarray  # the given values (bounded coordinates w), the first start
    ee: initial.Estimate  # the equation-error estimate, the second start
    xi_starts: np.ndarray  # (starts, n) every start in the parameters' coordinates xi
    searched: list[int]  # the starts the search ran on (all but the equation-error one)
    c_s: np.ndarray  # cost after the search, per searched start
    c_start: np.ndarray  # cost before the search, per searched start (first: the given values)
    ranked: np.ndarray  # the starts Levenberg-Marquardt finished, in rank order
    fits: list[FitResult]  # their fits
    final: np.ndarray  # their final costs
    best_fit: int  # index into ``fits`` of the lowest final cost
    best: int  # ... and the start it came from

    @property
    def fit(self) -> FitResult:
        return self.fits[self.best_fit]


def multistart(
    logs: list[RigLog],
    segs: core.Segments,
    base: Params,
    cfg: core.Config,
    st: Settings,
    *,
    starts: int,
    search_iters: int,
    iters: int,
    refine_starts: int,
    seed: int,
    progress: Progress,
    timing: dict[str, float],
    warm: tuple[FitResult, ...] = (),
) -> MultiStart:
    """The starts, the search and the Levenberg-Marquardt fits (``identify.fit.identify``'s
    arguments of those names); each stage's seconds go into ``timing``. ``warm``: fits of these
    segments to go on from instead (their globals in ``cfg.free``'s coordinates; their locals
    and modes), Levenberg-Marquardt alone (:func:`_warm`)."""
    if warm:
        return _warm(logs, warm, segs, base, cfg, st, iters, progress, timing)
    free = cfg.free
    # Starts: the given values, the equation-error estimate (from the logs alone, so the result
    # does not hang on the guess), then random ones across the bounds.
    given = core.initial_values(base, free)
    w_base = core.w_of(given, free)
    progress.start("equation-error start")
    t = time.perf_counter()
    ee = initial.estimate(logs, base, st, nulls=("u0_1" in free, "u0_2" in free))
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
    # (``refine_starts`` in all) are refined, each on its own (identify.lm.refine), and the
    # lowest final cost is kept: the stick-slip segments give the fit local optima that a few
    # Adam steps do not tell apart.
    order = [searched[i] for i in np.argsort(np.where(np.isfinite(c_s), c_s, np.inf))]
    ranked = np.array(([1] if len(w_starts) > 1 else []) + order)[: max(1, refine_starts)]
    w_all = np.array(w_starts)
    w_all[searched] = w_s
    fits = core.refine(w_all[ranked], segs, base, cfg, max_iter=iters)
    final = np.array([x.cost for x in fits])
    best_fit = int(np.argmin(np.where(np.isfinite(final), final, np.inf)))
    # The best fit goes on where it stopped on its limit: the random plant 6 of
    # ``bench.identify_random --seed 2013`` stopped there at cost 1628.84, both starts at 60
    # iterations, and was reported failed, every value within 0.9 % of its truth.
    fits[best_fit] = continue_at_limit(fits[best_fit], segs, base, cfg, iters)
    final[best_fit] = fits[best_fit].cost
    timing["fit"] = time.perf_counter() - t
    progress.finish("Levenberg-Marquardt")
    best = int(ranked[best_fit])
    return MultiStart(
        w_base, ee, xi_starts, searched, c_s, c_start, ranked, fits, final, best_fit, best
    )


def _warm(logs, warm: tuple[FitResult, ...], segs, base, cfg, st, iters, progress,
          timing) -> MultiStart:  # fmt: skip
    """:func:`multistart` going on from the fits ``warm``: Levenberg-Marquardt from each one's
    globals, locals and modes (continued at its limit), no search; the lowest final cost is
    kept. A fit with a parameter added (the chambers' leaks, ``identify.fit.identify``) starts
    where the fit without it ended: from the given values with the locals afresh, the bundled
    logs' fit with the leaks ended at half chi-square 11914 and 15207 from its two starts,
    against 7093 from here."""
    progress.start("equation-error start")  # for the record, as the multi-start's
    ee = initial.estimate(logs, base, st, nulls=("u0_1" in cfg.free, "u0_2" in cfg.free))
    progress.finish("equation-error start")
    progress.start("search")
    progress.finish("search")
    progress.start("Levenberg-Marquardt")
    t = time.perf_counter()
    fits = []
    for x in warm:
        w_k, d_k, rest_k = (np.asarray(a)[None] for a in (x.w, x.deltas, x.rest))
        fit = levenberg_marquardt(w_k, d_k, rest_k, segs, base, cfg, max_iter=iters)[0]
        fits.append(continue_at_limit(fit, segs, base, cfg, iters))
    timing["fit"] = time.perf_counter() - t
    progress.finish("Levenberg-Marquardt")
    ws = np.stack([np.asarray(x.w) for x in warm])
    xi = np.asarray(core.w_to_xi(jnp.asarray(ws), cfg.free))
    c0 = np.array([f.cost0 for f in fits])
    final = np.array([f.cost for f in fits])
    best = int(np.argmin(np.where(np.isfinite(final), final, np.inf)))
    k = list(range(len(fits)))
    return MultiStart(ws[0], ee, xi, k, c0, c0, np.array(k), fits, final, best, best)
