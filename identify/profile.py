"""The friction terms' intervals from the cost itself, where the curvature cannot see them.

``F_s``, ``F_c`` and ``B_v`` act through stick-slip events, so the cost is piecewise smooth
with steps between the pieces (:mod:`identify.scans`): the curvature at the optimum sees only
its own piece, and on the randomized benchmark it gave intervals that missed the truth by 4
to 7 of their standard deviations (``bench/identify_random.json``: plant 22's ``F_s`` 1.9 %
off, interval +-0.5 %). The likelihood's own interval does not assume a smooth cost: every
value whose cost, with the rest refitted, rises above the optimum's by less than
``chi2_1(0.95) s^2 / 2`` (half chi-square, the fit's cost; ``s^2`` its chi^2/dof) times the
parameter's design effect (its cluster-robust variance over the Gauss-Newton one, at least 1,
as :mod:`identify.curvature` inflates the covariance for correlated residuals).

Here the cost is :func:`identify.scans.scan`'s: the parameter moved by each factor of
:data:`identify.scans.SCAN` (0.9 .. 1.1), every segment's locals refitted, the other globals
held (a conditional profile: narrower than the full one, so the widening below is a floor).
On each side the interval reaches past the last scanned value inside towards the first
outside, to where a quadratic rise through the optimum and that point meets the threshold
(the first try, the first value outside itself, floored every friction interval at the grid's
+-1.5 % and failed ``tests/test_e2e.py``'s 1 % on an exact model), or the scan's end if no
value is outside (``beyond_scan``); the reported 95 % interval is the hull of this and the
curvature's.
"""

from __future__ import annotations

import numpy as np

from pneuleg_jax import Params

from .lm import FitResult
from .scans import SCAN, scan_costs
from .segments import Config, Segments

PROFILED = ("Fs", "Fc", "Bv")
"""The parameters that act through stick-slip events (``tau_v Cd`` and the nulls shape every
pressure trace smoothly: their curvature holds)."""
CHI2_1_95 = 3.841458820694124  # the chi-square (1 dof) 95 % quantile


def intervals(fr: FitResult, segs: Segments, base: Params, cfg: Config, s2: float,
              effect: dict[str, float], values: dict[str, float]) -> dict[str, dict]:  # fmt: skip
    """Per profiled free parameter: the scan's factors and cost rises, the threshold, and the
    interval ``[lo, hi]`` (SI) it gives (module docstring). ``effect``: each parameter's design
    effect (robust over Gauss-Newton variance)."""
    out: dict[str, dict] = {}
    for name in PROFILED:
        if name not in cfg.free:
            continue
        steps = np.asarray(SCAN[name])
        totals = scan_costs(fr, name, segs, base, cfg)
        ref = int(np.flatnonzero(steps == 1.0)[0])
        rise = totals - totals[ref]
        threshold = 0.5 * CHI2_1_95 * s2 * max(1.0, effect.get(name, 1.0))
        outside = ~(np.isfinite(rise) & (rise <= threshold))
        below = [k for k in range(ref - 1, -1, -1) if outside[k]]
        above = [k for k in range(ref + 1, len(steps)) if outside[k]]
        lo = _bound(steps, rise, threshold, below[0], +1) if below else float(steps[0])
        hi = _bound(steps, rise, threshold, above[0], -1) if above else float(steps[-1])
        out[name] = {
            "factors": steps.tolist(),
            "cost_rise": rise.tolist(),
            "threshold": threshold,
            "ci95": [values[name] * lo, values[name] * hi],
            "beyond_scan": {"low": not below, "high": not above},
        }
    return out


def _bound(steps: np.ndarray, rise: np.ndarray, threshold: float, k: int, inward: int) -> float:
    """The interval's end between the last scanned factor inside (``k + inward``) and the
    first outside (``k``): where a quadratic rise through the optimum and the outside point
    reaches the threshold, but never short of the last factor inside (the cost is only
    piecewise smooth: what was scanned inside stays inside)."""
    f_out, f_in = float(steps[k]), float(steps[k + inward])
    r = float(rise[k])
    f_quad = 1.0 + (f_out - 1.0) * np.sqrt(threshold / r) if np.isfinite(r) else f_in
    return min(f_in, f_quad) if inward > 0 else max(f_in, f_quad)
