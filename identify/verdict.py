"""Verdicts on a fit: the fit's own problems (convergence, the loss, the bounds), from its
residuals and its logs whether the model explains them (adequacy), and which free parameters
these logs cannot determine at all (excitation)."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from data.logs import RigLog
from pneuleg_jax import Params

from . import core, freerun, lag, leak, noise
from .lm import FitResult

CHI2_ADEQUATE = 2.0
"""chi^2/dof (against each log's own noise, :mod:`identify.noise`) above which the model does
not explain the logs: residuals 1.4 times the noise. Measured: the bundled logs (with their
small leak) give 0.79 overall (a resting piston's constant quantisation error is absorbed by
its segment's ``z0``) and 1.02 to 1.06 in each log's largest channel; converged exact-model
plants of ``bench.identify_random`` about 0.8."""
CHI2_ADEQUATE_LOG = 3.0  # ... of any single log or channel ("one log much worse")
LAG1_ADEQUATE = 0.5
"""Lag-1 autocorrelation of a pressure channel's residuals above which they are "strongly
correlated in time" (white sensor noise: about 0; the encoder's channel is not tested, its
quantisation error is correlated whenever the piston is slow)."""
STILL_COUNTS = 2  # a piston whose reading spans at most this many counts "never moves"
VALVE_STILL_V = 0.02  # V: a valve whose command stays this close to its null "never leaves it"


def fit_problems(fr: FitResult, cost_given: float, iters: int, free: tuple[str, ...],
                 values: dict[str, float],
                 blind: tuple[str, ...] = ()) -> tuple[list[str], list[str]]:  # fmt: skip
    """The fit ``fr``'s own problems: not converged (``iters``: its iteration limit), the loss
    not reduced from ``cost_given`` (at the given parameters), a free parameter at a bound
    (``values``: the fitted ones), but not one the cost is flat along there (``blind``,
    :func:`unseen_at_bound`). Returns ``(problems, the free parameters at a bound)``."""
    problems: list[str] = []
    if not fr.converged:
        if fr.at_limit:
            problems.append(f"the fit stopped on its iteration limit ({iters}) before converging")
        else:
            problems.append("the fit could not reduce the loss further but has not converged")
    if not fr.cost < cost_given:
        problems.append(
            f"the loss was not reduced ({cost_given:.6g} at the given parameters,"
            f" {fr.cost:.6g} at the end)"
        )
    sig = np.asarray(jax.nn.sigmoid(jnp.asarray(fr.w)))
    at_bound = [
        n for n, s in zip(free, sig, strict=True) if s < core.AT_BOUND or s > 1 - core.AT_BOUND
    ]
    not_failed = not_determined_at_bound(at_bound, values, free, blind)
    for n in at_bound:
        b = core.coordinate_bound(n, free)
        if n in not_failed:
            continue
        if b is core.FS_RATIO:
            problems.append(
                f"Fs / Fc = {values['Fs'] / values['Fc']:.6g} ended at a bound ({b.lo:g}..{b.hi:g})"
            )
        else:
            problems.append(f"{n} = {values[n]:.6g} {b.unit} ended at a bound ({b.lo:g}..{b.hi:g})")
    return problems, at_bound


def no_static_excess(at_bound: list[str], values: dict[str, float],
                     free: tuple[str, ...]) -> dict[str, str]:  # fmt: skip
    """``{"Fs": why}`` where ``Fs / Fc`` ended at its lower bound 1 (``at_bound``, ``values``:
    :func:`fit_problems`'), else ``{}``.

    The bound is the model's own (static friction at least the Coulomb friction, MODEL.md),
    not a search box: a fit that ends there sees no break-away force above ``Fc``. The logs
    then do not tell ``Fs``, whatever it is, and the other parameters stand on their own: on
    ``bench.identify_random`` four plants whose one log was a move into a stop ended so
    (their truths 1.25 to 2 times ``Fc``; seed 13's plants 9 and 27, seed 2013's 4 and 10),
    every other determined parameter within 6 % of its truth and its interval holding it. So
    ``Fs`` is reported not determined, not the fit failed; at the upper bound (5) the fit did
    fail."""
    if not ("Fs" in at_bound and core.coordinate_bound("Fs", free) is core.FS_RATIO):
        return {}
    ratio = values["Fs"] / values["Fc"]
    if ratio >= 1.01:
        return {}
    return {
        "Fs": f"Fs / Fc = {ratio:.4f}, at its lower bound 1: the fit sees no static friction"
        " above the Coulomb friction, so these logs do not tell Fs (a log of the piston"
        " breaking away from rest would)"
    }


def unseen_at_bound(at_bound: list[str], blind: tuple[str, ...]) -> dict[str, str]:
    """``{name: why}`` for each parameter at a bound (``at_bound``) along which the cost is flat
    there (``blind``: an infinite Gauss-Newton variance, :func:`identify.curvature.curvature`).

    Nothing in the logs stopped the search anywhere along it, so where it ended says nothing,
    the bound included: the parameter is not determined and the fit did not fail on it. Seed
    13's plant 12 of ``bench/identify_random.json`` (one log cut from a closed-loop step, the
    piston still, the pressures within their noise, the valves chattering on it) ended so with
    ``Cd`` at 1, from random starts and from the truth (0.71) alike, and was reported failed."""
    return {
        n: "it ended at a bound with the cost flat along it: the logs hold nothing about it"
        for n in at_bound
        if n in blind
    }


def not_determined_at_bound(at_bound: list[str], values: dict[str, float],
                            free: tuple[str, ...],
                            blind: tuple[str, ...] = ()) -> dict[str, str]:  # fmt: skip
    """``{name: why}`` for the parameters at a bound that are not determined rather than the
    fit failed on them: :func:`no_static_excess` and :func:`unseen_at_bound`."""
    return no_static_excess(at_bound, values, free) | unseen_at_bound(at_bound, blind)


def residual_stats(r: np.ndarray, segs: core.Segments, names: list[str], dof: int) -> dict:
    """Per log and channel: chi^2/dof of the weighted residuals ``r`` (S, 3 L + 3) (each
    channel's share of the degrees of freedom in proportion to its samples), the residuals'
    RMS in SI (``r`` over the weight), and their lag-1 autocorrelation within segments."""
    L = segs.z.shape[1]
    mask = np.asarray(segs.mask) > 0
    weight = np.asarray(segs.weight)
    n_data = 3 * int(mask.sum())
    out: dict[str, dict] = {}
    for i, name in enumerate(names):
        mine = np.asarray(segs.log_index) == i
        per: dict[str, dict] = {}
        for k, c in enumerate(noise.CHANNELS):
            rc = r[mine, k * L : (k + 1) * L]
            m = mask[mine]
            n = int(m.sum())
            x = np.where(m, rc, 0.0)
            pairs = m[:, 1:] & m[:, :-1]
            den = float(np.sum(x**2))
            lag1 = float(np.sum((x[:, 1:] * x[:, :-1])[pairs]) / den) if den > 0 else 0.0
            per[c] = {
                "chi2_per_dof": float(np.sum(x**2) / max(n * dof / n_data, 1.0)),
                "rms": float(np.sqrt(np.sum((x / weight[mine, k : k + 1]) ** 2) / max(n, 1))),
                "lag1_autocorrelation": lag1,
                "samples": n,
            }
        out[name] = per
    return out


def adequacy(stats: dict, s2: float, free_runs: dict[str, dict] | None = None,
             lag_test: dict | None = None, rest: dict | None = None,
             leak_test: dict | None = None) -> dict:  # fmt: skip
    """Whether the model explains the logs: chi^2/dof overall and per log and channel against
    the noise, the pressure residuals' correlation in time (see the thresholds), the pressure
    readings' lag against the model (``lag_test``: :func:`identify.lag.test`'s result), the
    chambers' leaks (``leak_test``: :func:`identify.leak.test`'s result), and
    each log's free run (``free_runs``: :func:`identify.freerun.check_logs`' results, the
    held-out logs' included) against what noise and an uncertain start allow
    (``freerun.T_MAX``), and for logs fitted on stretches the rows left out (``rest``:
    :func:`identify.stretches.rest_step`'s result) at the fitted parameters."""
    free_runs = free_runs or {}
    reasons = []
    free_reasons = []
    worst_logs: list[str] = []
    worst_channels: list[str] = []
    if s2 > CHI2_ADEQUATE:
        reasons.append(f"chi^2/dof = {s2:.3g} > {CHI2_ADEQUATE:g}: the residuals exceed the noise")
    for name, per in stats.items():
        for c, q in per.items():
            bad = []
            if q["chi2_per_dof"] > CHI2_ADEQUATE_LOG:
                bad.append(f"chi^2/dof {q['chi2_per_dof']:.3g}")
            if c != "z" and q["lag1_autocorrelation"] > LAG1_ADEQUATE:
                bad.append(f"lag-1 autocorrelation {q['lag1_autocorrelation']:.2f}")
            if bad:
                reasons.append(f"{name} {c}: " + ", ".join(bad))
                worst_channels.append(f"{name} {c}")
                if name not in worst_logs:
                    worst_logs.append(name)
    if rest is not None and rest["chi2_per_dof_rest"] > CHI2_ADEQUATE_LOG:
        reasons.append(
            f"the rows left out of the fit: chi^2/dof {rest['chi2_per_dof_rest']:.3g} at the"
            f" fitted parameters (> {CHI2_ADEQUATE_LOG:g}"
            + "".join(f"; worst {_where(q)}" for q in rest.get("worst", [])[:1])
            + ")"
        )
        worst_logs.append("the rows left out of the fit")
    if lag_test is not None and lag_test["shown"]:
        reasons.append(lag.line(lag_test))
        worst_channels.append("p1 p2 (lag)")
    if leak_test is not None and leak_test["shown"]:
        reasons.append(leak.line(leak_test))
        worst_channels.append("p1 p2 (leak)")
    for name, q in free_runs.items():
        if freerun.failed(q):
            c = max(q["T"], key=q["T"].get)
            allow = "the noise and the start"
            if "T_start_only" in q:
                allow = "the noise, the start and the fit's intervals"
            free_reasons.append(
                f"{name} free run: {c} error {q['T'][c]:.3g} times what {allow} allow"
                f" (> {freerun.T_MAX:g})"
            )
            reasons.append(free_reasons[-1])
            worst_channels.append(f"{name} {c} (free run)")
            if name not in worst_logs:
                worst_logs.append(name)
    by_log = {n: max(q["chi2_per_dof"] for q in per.values()) for n, per in stats.items()}
    ranked = sorted(by_log, key=by_log.get, reverse=True)
    ok = not reasons
    return {
        "adequate": ok,
        "verdict": (
            "the model explains these logs: residuals at the noise level, pressure residuals"
            " uncorrelated in time and not lagging the model, no leak that would move a parameter,"
            " free runs within what the noise and the start allow"
            if ok
            else "the model does NOT explain these logs: " + "; ".join(reasons)
        ),
        "worst_logs": worst_logs or ranked[:1],
        "worst_channels": worst_channels,
        "chi2_per_dof": s2,
        "chi2_per_dof_by_log": by_log,
        "thresholds": {
            "chi2_per_dof": CHI2_ADEQUATE,
            "chi2_per_dof_log_or_channel": CHI2_ADEQUATE_LOG,
            "lag1_autocorrelation_pressure": LAG1_ADEQUATE,
            "free_run_T": freerun.T_MAX,
            "pressure_lag_t": lag.T_LAG,
            "pressure_lag_s": lag.LAG_MIN,
            "leak_chi2": leak.CHI2_LEAK,
            "leak_move_standard_errors": leak.MOVE_MIN,
        },
        "pressure_lag": lag_test,
        "leak": leak_test,
        "free_run": freerun.report(free_runs),
        "free_run_reasons": free_reasons,
        "adequate_without_free_run": len(reasons) == len(free_reasons),
    }


def excitation(logs: list[RigLog], base: Params, free: tuple[str, ...], du: dict) -> dict:
    """Free parameters the logs cannot determine whatever the fit, with the reason: friction
    without a moving piston, a valve's lag, flow gain or null without its command leaving it."""
    out: dict[str, str] = {}
    q = max(noise.smallest_step(log.z) for log in logs) or core.SIGMA_Z * math.sqrt(12.0)
    span = max(float(np.ptp(log.z)) for log in logs)
    if span <= STILL_COUNTS * q * (1 + 1e-9):
        for n in ("Fs", "Fc", "Bv"):
            if n in free:
                out[n] = f"the piston never moves in these logs (z spans {span * 1e3:.3g} mm)"
    moves = []
    for j, name in enumerate(("u0_1", "u0_2")):
        null = base.u0 + du.get(name, 0.0)
        dev = max(float(np.max(np.abs((log.u1, log.u2)[j] - null))) for log in logs)
        moves.append(dev > VALVE_STILL_V)
        if not moves[-1] and name in free:
            out[name] = f"valve {j + 1} never leaves its null (max |u - u0| = {dev:.3g} V)"
    if not any(moves):
        for n in ("tau_v", "Cd"):
            if n in free:
                out[n] = "neither valve leaves its null in these logs"
    return out


def data_verdicts(adequate: dict, not_determined: dict[str, str], s2: float) -> list[str]:
    """The data's verdicts, apart from the fit's own problems: the model does not explain the
    logs (:func:`adequacy`'s result ``adequate``; ``s2`` the chi^2/dof), free parameters not
    determined (``not_determined``: name -> why)."""
    verdicts: list[str] = []
    if not adequate["adequate"]:
        verdicts.append(
            "the model does not explain these logs (worst: "
            + ", ".join(adequate["worst_channels"] or adequate["worst_logs"])
            + f"; chi^2/dof {s2:.3g})"
        )
        verdicts += adequate["free_run_reasons"]
    if not_determined:
        verdicts.append(
            "not determined by these logs: "
            + "; ".join(f"{n} ({why})" for n, why in not_determined.items())
        )
    return verdicts


def status_of(fit_problems: list[str], adequate: bool, determined: bool) -> str:
    """ "failed" (the fit itself: convergence, a bound, the second solver), else "inadequate"
    (the model does not explain the logs), else "not_determined" (a free parameter), else
    "ok"."""
    if fit_problems:
        return "failed"
    if not adequate:
        return "inadequate"
    return "ok" if determined else "not_determined"


def _where(seg: dict) -> str:
    """A stretch of a log as ``LOG FROM-TO s``."""
    return f"{seg['log']} {seg['from_s']:.3f}-{seg['to_s']:.3f} s"
