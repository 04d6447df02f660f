"""The optax search over many starts and the Levenberg-Marquardt fit of globals and locals."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from pneuleg_jax import Params

from .jacobian import jacobian_b, residuals_b
from .localfit import (
    encoder_modes,
    refit_stalled,
    reseat_locals,
    segment_chi2,
    segment_costs,
    spool_starts,
)
from .model import _arrays
from .normal import cost, lm_step, local_gn_step, normal_diagonals, predicted_cost
from .segments import N_LOCAL, Config, Segments

LAM0 = 1.0
"""Starting damping (relative to the scaled diagonal). Measured on the bundled logs from the
default start (100-period segments, the encoder's modes): 1e-3 lets the first steps (the cost
falling from 1e8 to 1e5) throw stick-slip segments' locals into poor basins, and the fit ends
at 4.8e4; 1 reaches 7.9e3."""
LAM_UP = 4.0  # damping factor after a failed trial step
LAM_MAX = 1e10  # largest damping (relative to the diagonal)
LAM_FLAT = 1e2  # a decrease below ftol at a damping above this is not convergence
CHI2_TOL = 0.01
"""Least decrease of the cost (half chi-square) over ``CHI2_WINDOW`` accepted steps that is
still progress: on the bundled logs a run at a kink spent its last third on decreases below
1e-4 each, with the damping too high for ``ftol``'s test; with this one it stops there, at the
same cost to 3e-7 relative."""
CHI2_WINDOW = 5


class FitResult(NamedTuple):
    w: np.ndarray  # (n,) bounded coordinates of the globals
    deltas: np.ndarray  # (S, 6) locals
    rest: np.ndarray  # (S,) bool: the segments' starting friction modes (True: at rest)
    cost: float  # half chi-square at the optimum
    cost0: float  # at the start
    iterations: int
    converged: bool  # the step and the relative decrease fell below the tolerances
    history: list[float]  # cost per iteration
    at_limit: bool = False  # ran out of iterations (neither converged nor stalled)


def _progress(label: str, it: int, values, stream) -> None:
    if stream is not None:
        vals = np.atleast_1d(np.asarray(values))
        text = " ".join(f"{v:.6e}" for v in vals)
        print(f"[{label}] iter {it:3d} loss {text}", file=stream, flush=True)


def search(
    w_starts: np.ndarray,
    segs: Segments,
    base: Params,
    cfg: Config,
    *,
    iters: int = 40,
    lr: float = 0.15,
    stream=None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Several starts at once (vmapped): ``optax.adam`` on the globals (gradient ``J^T r``),
    a Gauss-Newton step on every segment's locals per iteration, the friction modes as the
    encoder suggests.

    Returns ``(w (B, n), deltas (B, S, 6), cost (B,), cost at the starts (B,))``: each
    start's best iterate over ``iters`` iterations (the start itself, its locals at the
    measurements, included). The loss of every start is printed
    to ``stream`` each iteration."""
    B = w_starts.shape[0]
    S = segs.z.shape[0]
    opt = optax.adam(optax.cosine_decay_schedule(lr, max(iters, 1), alpha=0.1))
    w = jnp.asarray(w_starts)
    rest = encoder_modes(segs, B)
    deltas = spool_starts(w, jnp.zeros((B, S, N_LOCAL)), rest, segs, base, cfg)
    state = jax.vmap(opt.init)(w)
    arrs = _arrays(segs)

    @jax.jit
    def update(w, deltas, state, r, Jg, Jl):
        grad = jnp.einsum("bsri,bsr->bi", Jg, r)
        upd, state = jax.vmap(opt.update)(grad, state, w)
        return optax.apply_updates(w, upd), deltas + jax.vmap(local_gn_step)(r, Jl), state

    # Each start's best iterate is kept: Adam's steps are not descent steps, and a start that
    # is already good (the equation-error one) can leave its basin (measured: the bundled logs'
    # equation-error start went from cost 4.3e5 at once to 1.2e6 after 8 steps).
    best_w, best_d = np.asarray(w).copy(), np.asarray(deltas).copy()
    best_c = np.full(B, np.inf)
    costs0 = None
    for it in range(iters + 1):
        if it < iters:
            r, Jg, Jl = jacobian_b(w, deltas, rest, arrs, base, cfg)
        else:
            r = residuals_b(w, deltas, rest, arrs, base, cfg)
        costs = np.asarray(jax.vmap(cost)(r))
        costs0 = costs if costs0 is None else costs0
        _progress("search", it, costs, stream)
        better = np.isfinite(costs) & (costs < best_c)
        best_w[better], best_d[better], best_c[better] = (
            np.asarray(w)[better],
            np.asarray(deltas)[better],
            costs[better],
        )
        if it < iters:
            w, deltas, state = update(w, deltas, state, r, Jg, Jl)
    return best_w, best_d, best_c, costs0


def levenberg_marquardt(
    w0: np.ndarray,
    deltas0: np.ndarray,
    rest: np.ndarray | jnp.ndarray,
    segs: Segments,
    base: Params,
    cfg: Config,
    *,
    max_iter: int = 50,
    rtol: float = 1e-9,
    ftol: float = 1e-7,
    xtol: float = 1e-8,
    stream=None,
    label: str = "fit",
) -> list[FitResult]:
    """Levenberg-Marquardt on globals and locals together (block normal equations), for a
    batch of starts at once (vmapped; ``w0`` (B, n), ``deltas0`` (B, S, 6), friction modes
    ``rest`` (B, S) held).

    A start has converged when the undamped Gauss-Newton model predicts less than ``rtol``
    relative decrease of the cost (a stationary point to the model's accuracy), or when three
    accepted steps in a row, at a damping below ``LAM_FLAT``, each lowered the cost by less than
    ``ftol`` relative (the stick-slip
    events make the cost only piecewise smooth, and the model's prediction then stays above
    what any step realises), or when the last ``CHI2_WINDOW`` accepted steps together lowered
    it by less than ``CHI2_TOL`` (half chi-square), or when no damping up to ``LAM_MAX``
    reduces the cost and the last step tried was below ``xtol`` relative to the point (a kink).
    It has stalled when no damping reduces the cost and the steps tried stayed larger."""
    arrs = _arrays(segs)
    rest = jnp.asarray(rest)
    step_b = jax.vmap(lm_step)
    diag_b = jax.vmap(normal_diagonals)
    pred_b = jax.vmap(predicted_cost)
    w, deltas = jnp.asarray(w0), jnp.asarray(deltas0)
    B = w.shape[0]
    lam = np.full(B, LAM0)
    active = np.ones(B, bool)
    converged = np.zeros(B, bool)
    iterations = np.zeros(B, int)
    flat = np.zeros(B, int)  # consecutive accepted steps with a relative decrease below ftol
    r, Jg, Jl = jacobian_b(w, deltas, rest, arrs, base, cfg)
    # The scaling: the largest diagonals of J^T J met so far (More's choice in MINPACK): a
    # column that flattens (a segment's locals where the piston sticks, a parameter whose
    # effect vanishes) then does not make its steps unbounded.
    dg, dl = diag_b(Jg, Jl)
    c = np.asarray(jax.vmap(cost)(r))
    c0 = c.copy()
    history = [[float(x)] for x in c]
    for it in range(1, max_iter + 1):
        _progress(label, it - 1, c, stream)
        # Stationarity: what the undamped Gauss-Newton step would still gain.
        dw0, dd0 = step_b(r, Jg, Jl, jnp.full(B, 1e-12), dg, dl)
        gain = c - np.asarray(pred_b(r, Jg, Jl, dw0, dd0))
        newly = active & (gain < rtol * c)
        converged |= newly
        active &= ~newly
        if not active.any():
            break
        pending = active.copy()
        w_new, d_new, c_new = np.asarray(w).copy(), np.asarray(deltas).copy(), c.copy()
        rel_step = np.full(B, np.inf)  # the last trial's step relative to the point
        while True:
            dw, dd = step_b(r, Jg, Jl, jnp.asarray(lam), dg, dl)
            rel_step = np.maximum(
                np.max(np.abs(np.asarray(dw)), axis=-1) / (1.0 + np.max(np.abs(w), axis=-1)),
                np.max(np.abs(np.asarray(dd)), axis=(-2, -1))
                / (1.0 + np.max(np.abs(deltas), axis=(-2, -1))),
            )
            c_pred = np.asarray(pred_b(r, Jg, Jl, dw, dd))
            # At the stepped globals each segment keeps the better of its stepped and its old
            # locals (the segments are independent given the globals): one segment whose
            # linear model fails at a stick-slip event then no longer blocks the others' steps.
            cs_step = segment_costs(residuals_b(w + dw, deltas + dd, rest, arrs, base, cfg))
            cs_keep = segment_costs(residuals_b(w + dw, deltas, rest, arrs, base, cfg))
            take = ~(cs_keep < cs_step)
            d_try = np.where(take[..., None], np.asarray(deltas + dd), np.asarray(deltas))
            c_try = np.sum(np.where(take, cs_step, cs_keep), axis=-1)
            ok = pending & np.isfinite(c_try) & (c_try < c)
            rho = (c - c_try) / np.maximum(c - c_pred, 1e-300)
            # Nielsen's damping update from the gain ratio (actual / predicted decrease) on a
            # success, a fixed factor on a failure: a damping that grew without limit over a
            # few failed trials at a stick-slip kink would never come down again.
            lam = np.where(
                ok,
                np.maximum(lam * np.maximum(1 / 3, 1 - (2 * np.clip(rho, 0, 1) - 1) ** 3), 1e-12),
                lam,
            )
            w_new[ok] = np.asarray(w + dw)[ok]
            d_new[ok] = d_try[ok]
            c_new[ok] = c_try[ok]
            bad = pending & ~ok
            lam = np.where(bad, np.minimum(lam * LAM_UP, LAM_MAX), lam)
            pending &= ~ok
            if not pending.any() or np.all(lam[pending] >= LAM_MAX):
                break
        # A start no damping could improve has ended: converged where the last trial step was
        # below ``xtol`` of the point (a local optimum at a stick-slip kink, where the
        # Gauss-Newton model never turns stationary), stalled otherwise.
        at_kink = pending & (rel_step < xtol)
        converged |= at_kink
        active &= ~pending
        iterations[active] = it
        # Small decreases count towards convergence only while the damping does not make the
        # steps small.
        flat = np.where(active & (c - c_new < ftol * c) & (lam < LAM_FLAT), flat + 1, 0)
        for b in np.flatnonzero(active):
            history[b].append(float(c_new[b]))
        w, deltas, c = jnp.asarray(w_new), jnp.asarray(d_new), c_new
        # The cost is half a chi-square: a decrease below CHI2_TOL over CHI2_WINDOW accepted
        # steps moves no parameter by a meaningful fraction of its interval, whatever the
        # damping (at a stick-slip kink the damping stays high and the steps creep on).
        stalled = np.array(
            [len(h) > CHI2_WINDOW and h[-CHI2_WINDOW - 1] - h[-1] < CHI2_TOL for h in history]
        )
        done = active & ((flat >= 3) | stalled)
        converged |= done
        active &= ~done
        if not active.any():
            break
        r, Jg, Jl = jacobian_b(w, deltas, rest, arrs, base, cfg)
        dg_new, dl_new = diag_b(Jg, Jl)
        dg, dl = jnp.maximum(dg, dg_new), jnp.maximum(dl, dl_new)
    _progress(label, int(iterations.max()), c, stream)
    w_np, d_np, m_np = np.asarray(w), np.asarray(deltas), np.asarray(rest)
    return [
        FitResult(
            w_np[b],
            d_np[b],
            m_np[b],
            float(c[b]),
            float(c0[b]),
            int(iterations[b]),
            bool(converged[b]),
            history[b],
            bool(active[b]),
        )
        for b in range(B)
    ]


CONTINUATIONS = 3
"""How many more times a Levenberg-Marquardt run that stopped on its iteration limit goes on
from where it stopped (:func:`continue_at_limit`): a fit still falling at its limit is not
an optimum. One more run converged each such fit measured first: a scan's run on the random
plant 1 of ``bench.identify_random --seed 2013`` (11 iterations more,
:func:`identify.scans._continued`) and the multi-start's final fit of its plant 6 (4 more,
:mod:`identify.starts`). The second opinion's did not: on the bundled logs, the fit with the
leaks from the sealed fit at half chi-square 7299.32 (7217.21 after its scans), the run from
the second solver's lower optimum (:func:`identify.second.consult`) fell from 7096.22 to
7095.69 in its 60 iterations and to 7095.08 in 60 more, still by 0.029 over the last five
(the test's 0.01: a long valley), and four of ``bench.identify_starts``' ten guesses that
reached it were reported failed (2026-12-24, the Zen 5 machine); 18 iterations more converged
it at 7094.92. Three: each costs only where a run stops on its limit."""


def continue_at_limit(fit: FitResult, segs: Segments, base: Params, cfg: Config, max_iter: int,
                      stream=None) -> FitResult:  # fmt: skip
    """``fit`` (one start's) continued afresh from its end, its globals, locals and modes,
    while it stops on its iteration limit, at most :data:`CONTINUATIONS` times; the iterations
    and histories add up, ``cost0`` stays ``fit``'s, ``at_limit`` is the last run's."""
    for _ in range(CONTINUATIONS):
        if not fit.at_limit:
            break
        w_k, d_k, rest_k = (np.asarray(a)[None] for a in (fit.w, fit.deltas, fit.rest))
        more = levenberg_marquardt(w_k, d_k, rest_k, segs, base, cfg, max_iter=max_iter,
                                   stream=stream)[0]  # fmt: skip
        fit = more._replace(iterations=fit.iterations + more.iterations, cost0=fit.cost0,
                            history=fit.history + more.history)  # fmt: skip
    return fit


def refine(
    w0: np.ndarray,
    segs: Segments,
    base: Params,
    cfg: Config,
    *,
    max_iter: int = 50,
    rounds: int = 4,
    stream=None,
) -> list[FitResult]:
    """The final fit of a batch of starts ``w0`` (B, n): the locals fitted afresh from the
    measurements and the friction modes chosen per segment (:func:`reseat_locals`; a search's
    locals, fitted under wrong globals, can sit in a poor basin of a stick-slip segment), then
    Levenberg-Marquardt; the locals re-seated at its optimum (those of stalled segments refitted
    longer, :func:`refit_stalled`) and the fit repeated while any segment changes (at most
    ``rounds`` fits; the last is not re-seated). Once, segments far above the noise after that
    are set aside for one fit (:func:`_set_aside`), and the next fit has them back. Each start
    keeps its lowest-cost fit of every segment; iterations add up over the rounds.

    Each start is refined on its own: the rounds' and the set-aside's decisions are a start's
    own, so that its fit does not depend on which others are refined with it. Batched, they
    were shared (the rounds went on while any start changed, a segment was set aside for all
    where it dominated one): on seed 13's plant 21 of ``bench.identify_random`` the
    equation-error start ended at cost 1171 beside one partner and 10740 beside another. The
    Jacobians ran one start at a time anyway (``identify.jacobian.ONE_AT_A_TIME``)."""
    if w0.shape[0] > 1:
        return [f for k in range(w0.shape[0])
                for f in refine(w0[k : k + 1], segs, base, cfg, max_iter=max_iter,
                                rounds=rounds, stream=stream)]  # fmt: skip
    B = w0.shape[0]
    S = segs.z.shape[0]
    w = jnp.asarray(w0)
    # The first round starts from the measurements (delta = 0) with the encoder's modes:
    # locals or modes fitted to poor starting globals hold the fit near them (measured from
    # the default start: modes re-seated first, the fit ended with Fs = Fc at 1.6 times the
    # cost; locals fitted first, at 60 times).
    rest = encoder_modes(segs, B)
    deltas = spool_starts(w, jnp.zeros((B, S, N_LOCAL)), rest, segs, base, cfg)
    fits: list[FitResult] = []
    best: list[FitResult] = []  # each start's lowest-cost fit of every segment
    total = np.zeros(B, int)
    aside: np.ndarray | None = None  # the segments set aside for the next fit
    was_aside = False
    for k in range(rounds):
        fit_segs = segs if aside is None else segs._replace(mask=segs.mask * ~aside[:, None])
        fits = levenberg_marquardt(
            w, deltas, rest, fit_segs, base, cfg, max_iter=max_iter, stream=stream
        )
        total += np.array([f.iterations for f in fits])
        if aside is None:
            best = [f if not best or f.cost < b.cost else b
                    for f, b in zip(fits, best or fits, strict=True)]  # fmt: skip
        w = jnp.asarray(np.stack([f.w for f in fits]))
        deltas = jnp.asarray(np.stack([f.deltas for f in fits]))
        rest = jnp.asarray(np.stack([f.rest for f in fits]))
        if k == rounds - 1:
            # The result is always a Levenberg-Marquardt fit of every segment, its convergence
            # that of the fit with its modes (re-seating after it and discarding that marked a
            # fit at its optimum "not converged").
            break
        rest, deltas, changed = reseat_locals(w, deltas, rest, segs, base, cfg)
        # The longer refit where a few segments far above the noise dominate the cost, and for
        # the segments that were set aside (measured to need it: the segment of _set_aside's
        # docstring, at the truth, 4722 after 8 iterations, 0.8 after 30).
        dominant = _set_aside(*segment_chi2(w, deltas, rest, segs, base, cfg), segs)
        if aside is not None or dominant is not None:
            rest, deltas, more = refit_stalled(w, rest, deltas, segs, base, cfg)
            changed += more
            dominant = _set_aside(*segment_chi2(w, deltas, rest, segs, base, cfg), segs)
        _progress("reseat", k + 1, np.array([changed]), stream)
        if aside is not None:
            aside = None  # back in the next fit, which runs whatever changed
            continue
        if not was_aside and k + 2 < rounds:
            aside = dominant
            if aside is not None:
                was_aside = True
                _progress("set aside", k + 1, np.array([aside.sum()]), stream)
                continue
        if changed == 0:
            break
    return [f._replace(iterations=int(t)) for f, t in zip(best, total, strict=True)]


ASIDE_CHI2 = 30.0
"""Chi-square per degree of freedom of a segment, its locals refitted longer, above which it
is set aside for one fit (:func:`_set_aside`)."""
ASIDE_SHARE = 0.05
"""The largest share of the real segments set aside (the worst ones)."""
ASIDE_COST_SHARE = 0.25
"""... and the least share of a start's chi-square they must hold together: a few segments
that dominate the fit (the one below held three times the others' together), not the many a
model error leaves above the noise (a first version without this share, and without keeping
each start's best fit, raised the final cost of six of seed 13's random plants in
``bench.identify_random`` and made the effect-free plant 19 inadequate)."""


def _set_aside(chi2: np.ndarray, pd: np.ndarray, segs: Segments) -> np.ndarray | None:
    """The segments (S,) bool to leave out of the next fit, from their chi-square ``chi2`` and
    per degree of freedom ``pd`` (B, S) after the re-seating: those above :data:`ASIDE_CHI2`,
    at most :data:`ASIDE_SHARE` of them, the worst first, where they hold
    :data:`ASIDE_COST_SHARE` of some start's chi-square; None if there are none.

    A segment where the piston's break-away is near its threshold is a cliff in ``F_s``: on a
    random rig's 2-minute PRBS (``bench.identify_long --rig 5``) the segment at 14.05 s, its
    locals refitted at the true parameters, stood at chi^2/dof 0.8, with ``F_s`` 0.05 N (0.13 %)
    higher at 1.2, 0.12 N higher at 402 (the piston no longer breaks away, and while it sticks
    the measurements say nothing of how near it is). Where the fit had arrived, with ``F_s``
    1.3 % high, that segment refitted stood at 1397, its chi-square three times all the other
    segments' together: it held the fit in its optimum. Set aside for one fit, the fit reached
    the truth's basin, and the next, with it again, stayed there (every parameter within 0.09
    %, chi^2/dof 0.84). The result is always the fit of every segment, and the adequacy verdict
    sees every one."""
    real = np.asarray(segs.log_index) >= 0
    worst = np.max(np.where(real[None], pd, 0.0), axis=0)
    over = np.flatnonzero(worst > ASIDE_CHI2)
    keep = over[np.argsort(-worst[over])][: max(1, int(ASIDE_SHARE * real.sum()))]
    held = np.sum(chi2[:, keep], axis=1) / np.maximum(np.sum(np.where(real, chi2, 0.0), axis=1),
                                                       1e-300)  # fmt: skip
    if keep.size == 0 or not np.any(held >= ASIDE_COST_SHARE):
        return None
    aside = np.zeros(real.shape, bool)
    aside[keep] = True
    return aside
