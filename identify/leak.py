"""The leak test of the adequacy verdict: do the chambers lose (or gain) gas the model does not?

MODEL.md's chambers are sealed (the plant's leak, ``Params.G1 G2``, is 0 unless given). A real
cylinder leaks past its rod and piston seals and its fittings, and a worn valve passes gas at
its null. Where the valves' nulls are fitted, they take most of a leak (a null offset towards
the exhaust port is an outflow too, growing with the chamber's pressure), with residuals at the
noise: before this test, on the fresh plants of ``bench/identify_random_seed2013.json`` the two
ok plants with a leak had every value within tolerance and 6 of their 14 intervals off the
truth.

A chamber's heat exchange with its walls, which the adiabatic model also lacks, can look
alike (the pressure of a chamber just filled falls as its gas cools), and the sentence says so.

So the test adds the parameters the alternative needs, a laminar leak of each chamber to the
atmosphere, mass flow ``q_out,i = G_i (p_i - p_atm)`` (the bundled logs' and the randomized
benchmark's leak; :func:`pneuleg_jax.chamber.leak_flow`, ``Params.G1 G2``, 0 unless a
parameter file gives them). Its Jacobian columns are the residuals' derivatives in ``G_1 G_2``
at the fit, the segment's locals held: forward-mode AD through the segments' integration, two
more directions of the curvature's Jacobian (:func:`identify.jacobian._jacobian_ad`), so they
carry the valve flows' and the piston's answer to the lower pressure. One Gauss-Newton step
estimates both ``G_i`` with everything else refitted. The logs show a flow the model lacks
when the two are jointly significant (chi^2 with 2 degrees of freedom above
:data:`CHI2_LEAK`) and refitting with them moves some fitted parameter by more than
:data:`MOVE_MIN` of its standard error (the step's difference from the globals' own step
without them): a leak that would change no interval does not matter to the result, and a sealed
fit (``--sealed``) stands with it. ``identify`` fits every significant leak, whether it matters
or not (``identify.fit._with_leaks``: the move was knife-edge as a rule for fitting).

Where it is wrong (open, 2026-12-25): chambers a controller holds. Where the piston rests while
the controller holds both chambers, a leak and a null offset are both a mass flow into a fixed
volume at a fixed pressure, and the test, with the nulls fitted, sees a leak that is not there.
The issue's full design's plant 18 (``bench.identify_random --seed 2027 --max-logs 5 --min-s 0.5
--max-s 5``; no leak; two moves into the top stop, each held there for 2 s, chamber 1 at its
dead volume): chi^2 23.1 at the sealed fit from the truth (G1 at 4.8 standard errors, carried by
some 80 held segments, each a small share of the same sign), 115.5 from the truth on its two
stop logs alone, 5.0 on the three others. The model is exact there: with the true states as the
record, the segments replay the held stop to 0.01 Pa. It is the controller's answer to the
pressure noise, which it feeds back into the voltages: at the truth, every segment's locals the
true states, the held segments' leak columns tested against the nulls' and the locals' alone,
three noise draws gave chi^2 65, 38 and 37; with the controller fed the noise-free pressures
(the noise in the record only) 3.5, 3.0 and 4.3; with the nulls held (the locals alone
eliminated) 2.7, 0.1 and 2.1. The rest is not understood: on the benchmark's own noise draws,
the held rows alone (rows 300 on) gave 0.43 at the truth; neither projecting the held segments'
leak columns on their own null and local columns (mended plant 18's fit, 23.1 -> 0.10, kept the
leaks of seeds 13 and 2013, but gave 53.3 there: reverted), nor leaving them out (lost seed 13's
plant 2's real leak, 38.9 -> 6.9), nor clustering the robust variance over blocks of 5 to 40
segments is a rule. The lag test (:mod:`identify.lag`) at the same sealed fits is not moved: t =
-0.45, and -0.34 on the stop logs alone.

What it found (``tests/test_identify_leak.py`` has problems built there; figures of
2026-12-24, the exact columns of a8fe276):
- the bundled logs (nulls known, their leak ``G = 1.7e-11`` in both chambers): ``G_1 = 1.47e-11
  +- 0.12e-11``, ``G_2 = 1.63e-11 +- 0.15e-11``, chi^2 161, and refitting would move ``Cd`` by
  1.35 and ``tau_v`` by 1.10 standard errors: shown. The sealed fit's ``Cd`` interval missed the
  truth. Fitted (``identify.fit.identify``), every interval holds it, the leaks' too;
- the fresh plants of ``bench/identify_random_seed2013.json`` (nulls fitted): both leak plants
  shown (2: ``G`` 1.71e-10 +- 0.32e-10 and 2.39e-10 +- 0.29e-10 against 1.96e-10, chi^2 131,
  ``u0_2`` moved 8.5 standard errors; 11: 1.39e-10 +- 0.43e-10 and 1.91e-10 +- 0.19e-10
  against 1.90e-10, chi^2 402) and fitted, and none of the 14 effect-free plants (chi^2 at most
  10.8). The columns of the pressure change alone, before (the valve flows' answer left out),
  had shown neither: the nulls seemed to take the leak, and plant 29 of seed 13 read
  ``G_2 = -0.9e-11 +- 0.7e-11`` against 1.6e-10. Seed 13 (``bench/identify_random.json``):
  its 4 leak plants shown and fitted, and 1 of its 20 effect-free plants (21, at the poor
  optimum of a search failure; since ``identify.fit._resealed`` the sealed fit done again from
  the leaky fit's optimum shows none there, chi^2 1.3, and stands);
- 10 minutes of the bundled PRBS (``bench/identify_long_10min_results.json``, 15 s of it
  fitted): ``G_1 = 0.02e-11 +- 0.42e-11``, ``G_2 = 0.42e-11 +- 0.35e-11``, correlated +0.99:
  their sum unseen, their difference at 5 standard errors, where the truth's leak is the same
  in both (chi^2 97, ``tau_v`` moved 1.34 standard errors): shown, nothing fitted, refused;
  without the leak (``--model``) and on random rig 5 none shown (chi^2 1.9 and 5.1).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from . import added
from .coords import LEAKS
from .curvature import Curvature
from .segments import Segments

G_UNIT = 1e-11  # kg/(s Pa): the columns' unit (the bundled logs' leak is 1.7 of it)
CHI2_LEAK = 19.33
"""The joint estimate's chi^2 (2 degrees of freedom) above which the leak is significant: the
probability of |t| > 4 for one standard normal, 6.3e-5, as :data:`identify.lag.T_LAG`."""
MOVE_MIN = 1.0
"""The leak matters when refitting with it moves a fitted parameter by more than this many of
its standard errors (a bias of one standard error takes a 95 % interval's coverage to 83 %)."""


def test(cv: Curvature, segs: Segments, free: tuple[str, ...]) -> dict:
    """The chambers' leaks at the fit ``cv`` (``free`` fitted; its ``Ja`` the columns, module
    docstring): each estimate [kg/(s Pa)] beyond the parameters' own ``G1 G2`` with its
    standard error, the joint chi^2, how far refitting with them moves each fitted parameter
    (in its standard errors) and whether the logs show a leak that matters."""
    assert cv.Ja is not None
    fitted = [k in free for k in LEAKS]
    # a fitted leak's column is 0 (the fitted value replaces the plant's, identify.coords)
    cols = np.asarray(cv.Ja) * G_UNIT * ~np.array(fitted)
    dx, cov, dx0 = added.step(cv, segs, cols)
    G = dx[-2:]
    # a chamber always at the atmosphere tells nothing of its leak: no estimate, no share of chi^2
    seen = np.flatnonzero(np.any(cols != 0.0, axis=(0, 1)))
    var = np.where(np.isin(np.arange(2), seen), np.diag(cov), np.inf)
    chi2 = float(G[seen] @ np.linalg.solve(cov[np.ix_(seen, seen)], G[seen])) if len(seen) else 0.0
    se_globals = np.sqrt(np.diag(cv.cov_xi))
    with np.errstate(divide="ignore", invalid="ignore"):
        moves = np.where(np.isfinite(se_globals) & (se_globals > 0), (dx[:-2] - dx0) / se_globals,
                         0.0)  # fmt: skip
    worst = int(np.argmax(np.abs(moves))) if len(moves) else 0
    move = float(abs(moves[worst])) if len(moves) else 0.0
    shown = chi2 > CHI2_LEAK and move > MOVE_MIN
    return {
        "G_kg_per_s_Pa": [float(g) * G_UNIT for g in G],
        "standard_error_kg_per_s_Pa": [float(np.sqrt(v)) * G_UNIT for v in var],
        "t": [float(g / np.sqrt(v)) for g, v in zip(G, var, strict=True)],
        "chi2": chi2,
        "moves_in_standard_errors": {n: float(m) for n, m in zip(free, moves, strict=True)},
        "largest_move": {"parameter": free[worst] if free else None, "standard_errors": move},
        # the one step's globals, in the fit's coordinates (xi): where a fit with the leak starts
        "step_xi": [float(x) for x in dx[:-2]],
        "shown": bool(shown),
        "fitted": fitted,
        "thresholds": {"chi2": CHI2_LEAK, "move_standard_errors": MOVE_MIN},
    }


def _estimates(q: dict) -> str:
    def one(i: int, g: float, se: float | None) -> str:
        if q.get("fitted", [False, False])[i - 1]:
            return f"G_{i} fitted"
        if se is None or not np.isfinite(se):  # null in identification.json
            return f"G_{i} not seen (chamber {i} stays at the atmosphere)"
        return f"G_{i} = {g:.2g} +- {se:.2g} kg/(s Pa)"

    pairs = zip(q["G_kg_per_s_Pa"], q["standard_error_kg_per_s_Pa"], strict=True)
    text = ", ".join(one(i, g, se) for i, (g, se) in enumerate(pairs, start=1))
    return text + f" (chi^2 = {q['chi2']:.3g})"


def line(q: dict) -> str:
    """The verdict's sentence for a leak the logs show."""
    mv = q["largest_move"]
    return (
        f"the chambers leak as through {_estimates(q)}, and refitting with the leak moves"
        f" {mv['parameter']} by {mv['standard_errors']:.2g} standard errors: a leak the model"
        " does not have (or heat exchange with the walls, which the adiabatic chambers lack and"
        " which can look alike: a filled chamber's pressure falls as its gas cools)"
    )


def resealed_line(report: Mapping[str, Any]) -> str | None:
    """The report's sentence where the sealed fit done again from the fit with the leaks
    (``identify.fit._resealed``, ``optimizer.leak_fit``) replaced it; None elsewhere."""
    leak_fit = report.get("optimizer", {}).get("leak_fit") or {}
    again = leak_fit.get("resealed") or {}
    if not again.get("kept"):
        return None
    first, leaky = leak_fit["sealed_fit"], leak_fit["with_the_leaks"]
    return (
        f"Leak: the first sealed fit's leak test (chi^2 = {first['leak_test']['chi2']:.3g}, at"
        f" cost {first['cost']:.6g}) was not made at the sealed optimum: the sealed fit done"
        f" again from the fit with {' '.join(leaky['fitted'])} (cost {leaky['cost']:.6g}) ends at"
        f" {again['cost']:.6g} and its leak test finds none (chi^2 ="
        f" {again['leak_test']['chi2']:.3g}), so no leak is fitted."
    )


def significant(q: dict) -> bool:
    """Whether the test's estimates are jointly significant (shown or not)."""
    return q["chi2"] > CHI2_LEAK


def summary(q: dict, free: tuple[str, ...]) -> str:
    """The report's sentence on the leak test, whatever it found."""
    fitted = [f"G{i}" for i, f in enumerate(q.get("fitted", [False, False]), start=1) if f]
    if len(fitted) == 2:
        return "Leak: G1 and G2 fitted (the table), the chambers' leaks to the atmosphere."
    if q["shown"]:
        return "Leak: " + line(q) + "."
    if significant(q):
        mv = q["largest_move"]
        text = (
            f"Leak: the chambers leak as through {_estimates(q)}; refitting with the leak would"
            f" move no parameter by more than {mv['standard_errors']:.2g} standard errors"
            f" ({mv['parameter']}), so the result stands."
        )
    else:
        text = f"Leak: none seen, {_estimates(q)}."
    if any(n.startswith("u0_") for n in free):
        text += (
            " With the valve nulls fitted, a null offset is a flow that grows with the pressure"
            " too: the leak's estimates are the wider for it."
        )
    return text
