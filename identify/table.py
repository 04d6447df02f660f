"""The identification's parameter table: values with their 95 % intervals, what the logs do
not determine, the identifiability verdict and the flow gain (``identification.json``)."""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

from pneuleg_jax import Params

from . import core

CORRELATION_FLAG = 0.95  # |correlation| above which a pair is reported as not separable
REL_STD_FLAG = 0.5  # relative standard deviation above which a parameter is "not determined"
POOR_REL_STD = 0.05
"""Relative standard deviation above which a determined parameter is "poorly determined" (its
95 % interval wider than about +-10 %, the accuracy asked of the friction terms); for a valve
null, a 95 % half-width above ``POOR_NULL_V``; for the parameters of :data:`POOR_REL_STD_BY`
their own figure."""
POOR_REL_STD_BY = {"tau_v": 0.025, "Cd": 0.025}
"""The valve's time constant and discharge coefficient are asked to 5 % (issue 13), so an
interval wider than about +-5 % flags them: a tau_v of +-8.5 % that ends 5.8 % off was reported
determined before (``bench/identify_random.json`` plant 24)."""
POOR_NULL_V = 0.02  # V


def poorly_determined(name: str, std_relative: float, half_width_95: float) -> bool:
    """Whether a determined parameter's interval is too wide for the accuracy asked of it: a
    valve null (``u0_*``) by its 95 % half-width [V], any other by its relative standard
    deviation (:data:`POOR_REL_STD`, :data:`POOR_REL_STD_BY`)."""
    if name.startswith("u0_"):
        return half_width_95 > POOR_NULL_V
    return std_relative > POOR_REL_STD_BY.get(name, POOR_REL_STD)


Z95 = 1.959963984540054  # two-sided 95 % quantile of the normal distribution


class ParameterTable(NamedTuple):
    table: dict[str, dict[str, Any]]  # per free parameter (identification.json "parameters")
    corr: np.ndarray  # correlations of the free parameters' coordinates
    pairs: list[dict]  # pairs correlated beyond CORRELATION_FLAG
    poorly: list[str]  # not determined
    poor_list: list[str]  # determined, but poorly
    verdict_lines: list[str]
    flow_gain: dict[str, Any]
    not_determined: dict[str, str]  # name -> why (the logs' content, then the curvature)


def parameter_table(
    cv, values: dict, free: tuple[str, ...], base: Params, p_fit: Params, at_bound: list[str],
    not_determined: dict[str, str], profile: dict[str, dict] | None = None,
) -> ParameterTable:  # fmt: skip
    """The table from the curvature ``cv`` (``core.curvature``) at the fitted ``values``;
    ``not_determined`` (by the logs' content) is extended by what the curvature leaves
    unconstrained. ``profile`` (:func:`identify.profile.intervals`): a parameter's 95 %
    interval is the hull of the curvature's and its profile's (``ci95_curvature`` and
    ``profile`` beside it), and "poorly determined" is judged on the hull."""
    profile = profile or {}
    not_determined = dict(not_determined)
    std = np.sqrt(np.maximum(np.diag(cv.cov_xi), 0.0))
    std_gn = np.sqrt(np.maximum(np.diag(cv.cov_gn), 0.0))
    with np.errstate(invalid="ignore"):  # an unseen parameter's correlations are undefined
        corr = cv.cov_xi / np.outer(std, std)
    table = {}
    rel_ci: dict[str, float] = {}  # the hull's relative half-width in sigmas (profiled ones)
    for i, n in enumerate(free):
        b = core.BOUNDS[n]
        xi = core.values_to_xi(values, (n,))[0]
        if b.log:  # an interval beyond float range (a jackknife blown up by one segment): 0, inf
            with np.errstate(over="ignore", under="ignore"):
                ci = [float(np.exp(xi - Z95 * std[i])), float(np.exp(xi + Z95 * std[i]))]
            rel = float(std[i])
        else:
            ci = [xi - Z95 * std[i], xi + Z95 * std[i]]
            rel = float(std[i] / abs(values[n]))
        ci_curvature, prof = ci, profile.get(n)
        if prof is not None and b.log and 0.0 < ci[0] and math.isfinite(ci[1]):
            ci = [min(ci[0], prof["ci95"][0]), max(ci[1], prof["ci95"][1])]
            rel_ci[n] = max(rel, math.log(ci[1] / ci[0]) / (2 * Z95))
        table[n] = {
            "value": values[n],
            "unit": b.unit,
            "initial": core.initial_values(base, (n,))[n],
            "ci95": ci,
            "std_relative": rel,
            "std_relative_gauss_newton": float(std_gn[i] if b.log else std_gn[i] / abs(values[n])),
            "bounds": (
                [core.FS_RATIO.lo * values["Fc"], core.FS_RATIO.hi * values["Fc"]]
                if core.coordinate_bound(n, free) is core.FS_RATIO
                else [b.lo, b.hi]
            ),
            "at_bound": n in at_bound,
        }
        if n in rel_ci:  # widened by the profile (a seen, positive parameter)
            table[n].update(ci95_curvature=ci_curvature, profile=prof)
        if n not in not_determined and math.isinf(rel) and math.isfinite(std_gn[i]):
            not_determined[n] = (
                "one segment of the logs alone holds what they say about it (a single"
                " break-away or valve transient), so its spread cannot be told from them"
                f" (Gauss-Newton's relative standard deviation"
                f" {table[n]['std_relative_gauss_newton']:.3g} assumes the model exact)"
            )
        elif n not in not_determined and math.isinf(rel):
            not_determined[n] = (
                "the logs hold nothing about it (the cost is flat along it: no finite variance)"
            )
        elif n not in not_determined and not rel <= REL_STD_FLAG:
            not_determined[n] = (
                f"the logs hardly constrain it (relative standard deviation {rel:.3g} > "
                f"{REL_STD_FLAG:g})"
            )
    for n, why in not_determined.items():
        table[n].update(determined=False, reason=why, ci95=None)
    for i, n in enumerate(free):
        table[n].setdefault("determined", True)
        poor = poorly_determined(n, rel_ci.get(n, table[n]["std_relative"]), Z95 * std[i])
        table[n]["poorly_determined"] = bool(table[n]["determined"] and poor)
    poor_list = [n for n in free if table[n]["poorly_determined"]]

    # Identifiability verdict.
    pairs: list[dict[str, Any]] = []
    for i in range(len(free)):
        for j in range(i + 1, len(free)):
            if abs(corr[i, j]) > CORRELATION_FLAG:
                pairs.append({"pair": [free[i], free[j]], "correlation": float(corr[i, j])})
    poorly = [n for n in free if not table[n]["determined"]]
    verdict_lines = [
        "Cd, Kv and Kva enter the model only as the product Cd Kv Kva (MODEL.md): no log can"
        " tell them apart. Kv and Kva are held at their given values and the fitted Cd carries"
        " the product (the flow gain)."
    ]
    if pairs:
        verdict_lines.append(
            "Not separable by these logs (|correlation| > "
            f"{CORRELATION_FLAG}): "
            + "; ".join(
                f"{a}-{b} ({c:+.3f})"
                for (a, b), c in ((q["pair"], q["correlation"]) for q in pairs)
            )
            + "."
        )
    elif not poorly and not poor_list:
        verdict_lines.append(
            f"Checked: no other pair of free parameters is correlated beyond |r| ="
            f" {CORRELATION_FLAG}, every one is excited by the logs and has a relative standard"
            f" deviation below {REL_STD_FLAG:.0%}: each is identifiable from these logs."
        )
    if poorly:
        verdict_lines.append(
            "Not determined by these logs: "
            + "; ".join(f"{n} ({table[n]['reason']})" for n in poorly)
            + "."
        )
    if poor_list:
        verdict_lines.append(
            "Poorly determined (95 % interval wider than +-10 %, tau_v's and Cd's than +-5 %,"
            f" a valve null's than +-{POOR_NULL_V:g} V): " + ", ".join(poor_list) + "."
        )
    if "Fs" in free and "Fc" in free and values["Fs"] <= values["Fc"]:
        verdict_lines.append(
            "Fs <= Fc: the break-away force is max(Fs, Fc), so Fs has no effect and is not"
            " identified."
        )

    flow_gain = {
        "product": "Cd Kv Kva",
        "value_m2_per_V": p_fit.Cd * p_fit.Kv * p_fit.Kva,
        "Kv_held": p_fit.Kv,
        "Kva_held": p_fit.Kva,
    }
    if "Cd" in free:
        k = free.index("Cd")
        flow_gain["ci95_m2_per_V"] = (
            [v * p_fit.Kv * p_fit.Kva for v in table["Cd"]["ci95"]] if table["Cd"]["ci95"] else None
        )
        flow_gain["std_relative"] = float(std[k])

    return ParameterTable(
        table, corr, pairs, poorly, poor_list, verdict_lines, flow_gain, not_determined
    )
