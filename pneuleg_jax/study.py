"""A finished fluctuation study and its statistics (CONTRACT.md's ``montecarlo.json``).

:mod:`pneuleg_jax.montecarlo` produces a :class:`Study`; this module only reads one (numpy,
no JAX): the summary quantities, the overshoot count, the percentiles, the worst samples.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

from .params import Params

METRICS: tuple[str, ...] = (
    "overshoot_mm",
    "final_error_mm",
    "final_p1_error_MPa",
    "final_p2_error_MPa",
    "settling_time_s",
)
"""The quantities of ``summary.json`` (CONTRACT.md), in the order they are reported."""

OVERSHOOT_THRESHOLD_MM = 1e-3
"""A sample overshoots if ``overshoot_mm`` exceeds this [mm] (CONTRACT.md's ``n_overshoot``)."""


class Study(NamedTuple):
    """A finished study: per-sample values of the varied fields and their summaries.

    Attributes:
        values: varied field -> ``(N,)`` numpy array of the sampled values (SI).
        summaries: metric (:data:`METRICS`) -> ``(N,)`` numpy array.
        wall_s: time of the rollouts, compilation included [s].
        n_devices: devices the chunks were sharded over.
        chunk: samples per compiled batch (after rounding to the device count).
    """

    values: dict[str, np.ndarray]
    summaries: dict[str, np.ndarray]
    wall_s: float
    n_devices: int
    chunk: int


def percentile(x: np.ndarray, q: float) -> float:
    """The ``q``-th percentile (linear between order statistics, numpy's default), with ``+inf``
    sorted above every finite value: the result is ``inf`` if an order statistic it interpolates
    from is ``inf``. (numpy would return ``nan`` between two infinities.) NaNs are excluded."""
    x = np.sort(np.asarray(x, dtype=np.float64)[~np.isnan(x)])
    if x.size == 0:
        return float("nan")
    pos = q / 100.0 * (x.size - 1)
    lo, hi = int(math.floor(pos)), int(math.ceil(pos))
    if not (math.isfinite(x[lo]) and math.isfinite(x[hi])):
        return float(x[hi]) if math.isinf(x[hi]) else float(x[lo])
    return float(x[lo] + (pos - lo) * (x[hi] - x[lo]))


def metric_stats(x: np.ndarray) -> dict[str, float]:
    """``{"max", "p99", "p50", "min"}`` of the samples ``x`` (signed; see :func:`percentile`)."""
    finite = np.asarray(x, dtype=np.float64)
    finite = finite[~np.isnan(finite)]
    if finite.size == 0:
        nan = float("nan")
        return {"max": nan, "p99": nan, "p50": nan, "min": nan}
    return {
        "max": float(np.max(finite)),
        "p99": percentile(finite, 99.0),
        "p50": percentile(finite, 50.0),
        "min": float(np.min(finite)),
    }


def statistics(study: Study) -> dict[str, Any]:
    """CONTRACT.md's statistics of a study: ``n_overshoot``, ``metrics`` (max/p99/p50/min of each
    summary quantity), plus ``n_failed`` (samples with a NaN summary, left out of the metrics) and
    ``n_not_settled`` (samples that end outside the settling band: ``settling_time_s = inf``)."""
    s = study.summaries
    failed = np.zeros_like(s[METRICS[0]], dtype=bool)
    for m in METRICS:
        failed |= np.isnan(s[m])
    ok = ~failed
    return {
        "n_overshoot": int(np.sum(s["overshoot_mm"][ok] > OVERSHOOT_THRESHOLD_MM)),
        "n_failed": int(np.sum(failed)),
        "n_not_settled": int(np.sum(np.isinf(s["settling_time_s"][ok]))),
        "metrics": {m: metric_stats(s[m][ok]) for m in METRICS},
    }


def worst_indices(study: Study, k: int) -> dict[str, list[int]]:
    """Indices of the ``k`` worst samples by ``|final_error_mm|``, by ``overshoot_mm`` and by the
    larger ``|final_p*_error_MPa|`` (NaN samples first: a failed rollout is the worst of all)."""
    s = study.summaries
    scores = {
        "final_error_mm": np.abs(s["final_error_mm"]),
        "overshoot_mm": s["overshoot_mm"],
        "pressure_error_MPa": np.maximum(
            np.abs(s["final_p1_error_MPa"]), np.abs(s["final_p2_error_MPa"])
        ),
    }
    out = {}
    for name, score in scores.items():
        score = np.where(np.isnan(score), np.inf, score)
        out[name] = [int(i) for i in np.argsort(-score, kind="stable")[:k]]
    return out


def sample_params(base: Params, study: Study, i: int) -> Params:
    """The plant of sample ``i`` of ``study`` (plain floats)."""
    return base._replace(**{k: float(v[i]) for k, v in study.values.items()})
