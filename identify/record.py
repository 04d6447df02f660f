"""The identification's report as a typed record (``identification.json``), and its larger
sections (``initial_spools``, ``noise_model``, ``optimizer``) built from the fit's results."""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from data.logs import RigLog

from . import core, noise
from .starts import MultiStart

INTERVAL_SCOPE = (
    "the noise at this optimum only. The stick-slip events give the cost several local optima"
    " close in cost, and which one a fit reaches is not in the intervals: on the bundled logs,"
    " ten random starting guesses all ended ok, within 1.8 % of each other's cost, Fc Bv tau_v"
    " and Cd up to 0.6 % apart and Fs 1.7 % (-1.3 % to +0.4 % of the truth, against its"
    " interval's +-1.5 %; python -m bench.identify_starts, 2026-12-24)"
)
"""What the 95 % intervals describe (``identification.json``, the demo report)."""


@dataclass
class IdentificationReport(Mapping[str, Any]):
    """What ``identify.identify`` reports, one field per key of ``identification.json`` (in
    its order). :meth:`to_json` gives the file's content; read-only ``report["key"]`` works
    too (a ``Mapping``), for code written against the plain dict."""

    status: str  # "ok", "failed", "inadequate" or "not_determined" (identify.verdict)
    problems: list[str]  # why the fit is not accepted (empty when ok)
    free: list[str]  # the fitted parameters
    logs: list[str]  # names of the fitted logs
    heldout_logs: list[str]
    stretches: dict[str, Any]  # long logs: the stretches fitted and what the rest would change
    parameters: dict[str, dict[str, Any]]  # per free parameter: value, unit, ci95, ...
    valve_nulls: dict[str, float]
    flow_gain: dict[str, Any]  # the product Cd Kv Kva, with its interval
    correlation: dict[str, Any]  # names and matrix of the free parameters' correlations
    identifiability: dict[str, Any]  # verdict, pairs, not and poorly determined
    fit: dict[str, Any]  # NRMSE per fitted log (multiple shooting, free run)
    heldout_fit: dict[str, Any]  # NRMSE per held-out log (free run)
    adequacy: dict[str, Any]  # do the residuals look like the logs' noise
    initial_spools: dict[str, Any]
    noise_model: dict[str, Any]  # assumed and estimated noise, interval method and scope
    optimizer: dict[str, Any]  # segments, search, Levenberg-Marquardt, scans
    second_opinion: dict[str, Any]  # scipy.optimize.least_squares
    timing_s: dict[str, float]  # seconds per stage
    params: dict[str, float]  # the identified plant (params.json)
    params_note: str | None = None  # only when the valve nulls were fitted

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def to_json(self) -> dict[str, Any]:
        """``identification.json``'s content (without the figures' names, which the writer
        adds): every field in order, ``params_note`` only when set."""
        out = {f.name: getattr(self, f.name) for f in fields(self)}
        if out["params_note"] is None:
            del out["params_note"]
        return out

    def __getitem__(self, key: str) -> Any:
        if key not in self._keys():
            raise KeyError(key)
        return getattr(self, key)

    def __iter__(self) -> Iterator[str]:
        return iter(self._keys())

    def __len__(self) -> int:
        return len(self._keys())

    def _keys(self) -> list[str]:
        return [f.name for f in fields(self) if f.name != "params_note" or self.params_note]


def initial_spools(names: list[str], logs: list[RigLog], du1, du2, spool_eq: list[np.ndarray],
                   u0: float) -> dict[str, Any]:  # fmt: skip
    """Per fitted log: the initial spools the fit estimated (``spool_eq``, voltage equivalents
    relative to rest for the first voltages), against rest and null (``u0``; ``du1 du2``: the
    valves' fitted null shifts)."""
    return {
        n: {
            "method": "fitted: two locals of the log's first segment (voltage equivalents"
            " u_eq, spool = Kv (u_eq - u0)), started from the better of rest for the first"
            " voltages and null",
            "u_eq_V": [
                float(u[0] - d + e)
                for u, d, e in zip((log.u1, log.u2), (du1, du2), spool_eq[i], strict=True)
            ],
            "at_rest_for_first_voltage_V": [float(log.u1[0] - du1), float(log.u2[0] - du2)],
            "null_V": [float(u0 + du1), float(u0 + du2)],
        }
        for i, (n, log) in enumerate(zip(names, logs, strict=True))
    }  # fmt: skip


def noise_model(names: list[str], noise_est: list[dict], sigmas: np.ndarray, stats: dict,
                cv: core.Curvature) -> dict[str, Any]:  # fmt: skip
    """The noise assumed and estimated per log (``noise_est``, ``sigmas`` (logs, 3)), the
    residuals' statistics (``stats``), and how the intervals (curvature ``cv``) rest on them."""
    return {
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
            " the segment locals eliminated (Schur complement S); covariance by the"
            " delete-one-segment jackknife, each segment's removal taken as the Newton step"
            " (S - S_s)^-1 g_s (cluster-robust: residuals within a segment may be correlated,"
            " and a few segments may hold most of a parameter's information); 95 % ="
            " +-1.96 sigma, in log space for positive parameters. std_relative_gauss_newton:"
            " s^2 S^-1 with"
            " s^2 = chi^2/dof, for comparison"
        ),
        "interval_scope": INTERVAL_SCOPE,
    }


def optimizer(ms: MultiStart, fr: core.FitResult, scans, segs: core.Segments,
              encoder_rest: np.ndarray, *, free: tuple[str, ...], segment: int, starts: int,
              search_iters: int, seed: int, iters: int) -> dict[str, Any]:  # fmt: skip
    """The segments and their friction modes, the multi-start ``ms`` (its starts, search and
    fits) and the final fit ``fr`` with its ``scans`` (``identify.fit.identify``'s arguments of
    those names)."""
    return {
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
                "values": ms.ee.values,
                "counts": ms.ee.counts,
                "not_estimated": ms.ee.notes,
            },
            "iterations": search_iters,
            "seed": seed,
            "start_values": [
                dict(zip(free, [float(v) for v in core.xi_to_values(x, free)], strict=True))
                for x in ms.xi_starts
            ],
            "costs_after_search": {
                int(i): float(c) for i, c in zip(ms.searched, ms.c_s, strict=True)
            },  # by start (1, the equation-error one, is not searched)
            "refined": [int(i) for i in ms.ranked],
            "final_costs": ms.final,
            "final_values": [core.values_of(x.w, free) for x in ms.fits],
            "best": ms.best,
        },
        "fit": {
            "method": "Levenberg-Marquardt (More's scaling, block normal equations with the"
            " locals eliminated by the Schur complement) from the equation-error start"
            f" and the search's best, {len(ms.ranked)} starts, each refined on its own; the"
            " lowest final cost kept",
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
    }
