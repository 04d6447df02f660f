"""How well the fit's intervals determine a log's free run: can that free run test the fit?

A held-out log validates an identification by its free run (the log's voltages replayed open
loop, :func:`identify.traces.free_run`): a fitted model whose free run stays as close to the
log as the true model's would is as good as the truth for that log. But the open-loop replay
of a closed-loop step integrates every error of the flow into the position, and a stick-slip
piston turns a small shift into a different place to stick: on the randomized benchmark,
parameters drawn around the TRUTH within the fit's own 95 % intervals gave free runs more than
1.5 times the truth's error on 30 to 65 % of draws for five of eight plants (and a median of
4.8 times for one), so the 1.5x criterion there says nothing about the fit.

So each held-out log's free run is repeated for ``ENSEMBLE`` parameter sets drawn from the
fit's covariance (normal in the coordinates ``xi``, :mod:`identify.coords`, widened to the
reported intervals where :mod:`identify.profile` widened them; a parameter the logs do not
determine drawn uniformly across its whole range, :data:`identify.coords.BOUNDS`, as the logs
say nothing about it), from the same start and initial spools, and each draw's free run is
set beside the fit's: its RMS distance ``d_k`` from the fitted free run and its position error
``e_k`` against the log, beside the fit's ``e``. The
log's free run is reported *determined* (a test of the fit) when both hold:

- **No draw replays the log much closer.** Were the truth one of these draws, the 1.5x criterion
  would read ``e / e_k``: at most ``1 - QUANTILE`` of the draws may beat the fit by more than
  :data:`RATIO` (the ``QUANTILE`` of ``e / e_k`` at most ``RATIO``).
- **The draws stay near the fitted run.** Were the fit right, the truth's free run would lie
  about a draw's distance ``d`` from the fit's, and the log at the truth's own error ``e_t`` from
  the truth's, the two independent: ``e**2 ~ d**2 + e_t**2``. A correct fit then meets
  ``e <= RATIO e_t`` only where ``d <= e sqrt(1 - 1/RATIO**2)`` (:data:`SPREAD`, 0.745 at 1.5x), so
  the ``QUANTILE`` of ``d_k`` may not exceed ``SPREAD e``. The first condition alone misses this:
  on the randomized benchmark (seed 2013, plant 18) every parameter was within 3.8 % of the truth
  and inside its interval, the draws' median distance from the fitted run was 877 um against the
  fit's error of 96 um (the truth's: 9.6 um), one null moved by 1.1 mV (its interval +-3.6 mV)
  took the truth's run to 144 um, and as most draws replayed the log worse than the fit, the
  first rule called that free run determined.

Otherwise the report says that models within the fit's intervals differ by more than that on
this log, so its free run cannot validate the parameters (the log may hold what the fitted
logs lack: fit it too).

Where it is wrong: the draws are only as honest as the covariance's correlations, and those are
not. On seed 13's benchmark the joint 95 % region holds the truth in 4 of 6 ok plants and 8 of
24 adequate ones while 40 of 42 intervals do (seed 2013: 0 of 2 and 2 of 16, all 14 intervals
holding; ``bench.identify_random.joint``). On the full design's plant 24 every interval held
the truth, tau_v and Cd correlated at -0.985 but both low (the truth's squared distance 653
over 6 parameters), and the held-out step, which follows that combination, was called
determined with the fit's free run 2.32 times the truth's (``bench/identify_history.md``,
2026-12-25 evening).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from data.logs import RigLog
from pneuleg_jax import Params, Settings

from . import coords
from .traces import free_run

ENSEMBLE = 16  # parameter draws per log
QUANTILE = 0.9  # of the ratios e / e_k, compared with RATIO
SEED = 1  # the draws' seed: the verdict is repeatable
RATIO = 1.5  # the held-out criterion: a correct model's free run within 1.5x of the truth's
SPREAD = float(np.sqrt(1.0 - 1.0 / RATIO**2))  # the draws' distance allowed, over e (docstring)


def draws(values: dict[str, float], cov_xi: np.ndarray, free: tuple[str, ...], n: int,
          seed: int = SEED) -> list[dict[str, float]]:  # fmt: skip
    """``n`` sets of the free parameters' values drawn from ``N(xi, cov_xi)`` in the fit's
    coordinates; a coordinate with an infinite or undefined variance (not determined) is drawn
    uniformly across its fitted coordinate's range (:func:`identify.coords.eta_bounds`: ``Fs``
    beside ``Fc`` as ``Fs / Fc`` in 1..5).

    Not held at its value: before 2026-12-24 it was, and on seed 13's plant 12 of
    ``bench/identify_random.json`` (one log of a piston that never moved, friction not
    determined and held at its start) every draw replayed the held-out step equally badly, so
    its free run, 4840 times what the noise allowed, was called a test of the fit, and the
    model inadequate."""
    xi0 = coords.values_to_xi(values, free)
    seen = np.isfinite(np.diag(cov_xi))
    c = np.where(np.outer(seen, seen), np.nan_to_num(cov_xi, posinf=0.0), 0.0)
    ev, V = np.linalg.eigh(0.5 * (c + c.T))
    L = V * np.sqrt(np.clip(ev, 0.0, None))[None, :]
    T = coords.linear_map(free)
    lo, hi = coords.eta_bounds(free)
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        xi = xi0 + L @ rng.standard_normal(len(free))
        if not seen.all():  # xi = T eta: the unseen coordinates' eta across their bounds
            eta = np.linalg.solve(T, xi)
            eta[~seen] = rng.uniform(lo[~seen], hi[~seen])
            xi = np.where(seen, xi, T @ eta)  # the seen ones' xi as drawn
        vals = coords.xi_to_values(xi, free)
        out.append(dict(zip(free, (float(v) for v in vals), strict=True)))
    return out


def reported_covariance(cov_xi: np.ndarray, table: dict[str, dict],
                        free: tuple[str, ...]) -> np.ndarray:  # fmt: skip
    """``cov_xi`` with each parameter whose reported interval was widened beyond the
    curvature's (:mod:`identify.profile`: ``ci95_curvature`` beside ``ci95``) scaled to the
    reported width, its correlations kept: the draws are then models within the intervals the
    report gives. A parameter reported not determined gets an infinite variance (drawn across
    its range by :func:`draws`), however large its finite one."""
    f = np.ones(len(free))
    for i, n in enumerate(free):
        q = table[n]
        if q.get("ci95") and q.get("ci95_curvature"):
            (a, b), (c, d) = q["ci95"], q["ci95_curvature"]
            f[i] = max(1.0, float(np.log(b / a) / np.log(d / c)))
    cov = cov_xi * np.outer(f, f)
    out = [i for i, n in enumerate(free) if table[n].get("determined") is False]
    cov[out, :] = 0.0
    cov[:, out] = 0.0
    cov[out, out] = np.inf
    return cov


class Spread(NamedTuple):
    """The free runs of parameter sets beside a log's fitted free run (:func:`spread`)."""

    d: np.ndarray  # per set: the position RMS distance [m] from the fitted free run
    e: np.ndarray  # per set: the position RMS error [m] against the log
    ms: dict[str, float]  # per channel: the mean over sets of the mean square distance (SI^2)


def spread(log: RigLog, p: Params, u0: float, sets: list[dict[str, float]], st: Settings,
           n_max: int, spools, centre: dict[str, np.ndarray]) -> Spread:  # fmt: skip
    """For each parameter set of ``sets`` (on the plant ``p``, valve nulls ``u0_*`` relative to
    ``u0``), the free run from the same start and initial ``spools``, set beside ``centre``
    (the fitted free run, per channel) and the log (:class:`Spread`). Its ``ms`` is the
    parameters' share of the fitted free run's expected square error per channel, were the
    fit right (the truth about a draw's distance from the fit): the free-run test adds it to
    what the noise and the start allow (:func:`identify.freerun.allow_parameters`)."""
    n = len(log)
    d, e = [], []
    ms = dict.fromkeys(centre, 0.0)
    for vals in sets:
        q = p._replace(**{k: v for k, v in vals.items() if k in Params._fields})
        du1, du2 = vals.get("u0_1", u0) - u0, vals.get("u0_2", u0) - u0
        run = free_run(log, q, du1, du2, st, n_max, spools)
        z = run["z"][:n]
        d.append(float(np.sqrt(np.mean((z - centre["z"]) ** 2))))
        e.append(float(np.sqrt(np.mean((z - np.asarray(log.z)) ** 2))))
        for c in ms:
            ms[c] += float(np.mean((run[c][:n] - centre[c]) ** 2)) / max(len(sets), 1)
    return Spread(np.asarray(d), np.asarray(e), ms)


def judge(log: RigLog, run: dict, p: Params, u0: float, sets: list[dict[str, float]],
          st: Settings, n_max: int, spread_: Spread | None = None) -> dict:  # fmt: skip
    """One log's verdict from its free-run result ``run`` (:func:`identify.freerun.check_log`:
    ``free``, ``spools``, ``rms_z_m``): the draws' distances from the fitted free run and
    their ``QUANTILE`` over the fit's error, the ``QUANTILE`` of ``e / e_k``, and whether the free
    run is determined (both conditions of the module docstring). ``spread_``: the draws' free
    runs (:func:`spread`) where already computed."""
    if spread_ is None:
        spread_ = spread(log, p, u0, sets, st, n_max, run["spools"], run["free"])
    d, e_k = spread_.d, spread_.e
    e = run["rms_z_m"]
    ratio = float(np.quantile(e / np.maximum(e_k, 1e-12), QUANTILE))
    reach = float(np.quantile(d, QUANTILE) / max(e, 1e-12))
    return {
        "parameter_spread_z_m": {"median": float(np.median(d)), "max": float(np.max(d))},
        "draws_rms_z_m": {"median": float(np.median(e_k)), "min": float(np.min(e_k))},
        f"ratio_q{QUANTILE * 100:g}": ratio,
        f"spread_q{QUANTILE * 100:g}_over_fit_error": reach,
        "draws": len(sets),
        "determined": bool(ratio <= RATIO and reach <= SPREAD),
    }


def line(name: str, q: dict, e: float) -> str:
    """The report's sentence for a held-out log whose free run is not determined, naming the
    condition (or both) that failed."""
    k = f"q{QUANTILE * 100:g}"
    r, reach = q[f"ratio_{k}"], q[f"spread_{k}_over_fit_error"]
    why = []
    if r > RATIO:
        why.append(
            f"models within the fit's intervals replay it up to {r:.3g}x closer than the fit"
            f" ({1 - QUANTILE:.0%} of {q['draws']} draws beyond)"
        )
    if reach > SPREAD:
        why.append(
            f"the free runs of models within the intervals lie {reach:.3g}x the fit's error from"
            f" the fit's (the {QUANTILE:.0%} quantile of {q['draws']} draws; a correct fit meets"
            f" {RATIO:g}x only below {SPREAD:.2f}x)"
        )
    return (
        f"held-out log {name} ({e * 1e6:.3g} um RMS): {'; '.join(why)}: these logs do not"
        f" determine its free run well enough for it to validate the parameters"
    )
