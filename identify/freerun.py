"""The free-run test of the adequacy verdict: does the identified model, replayed open loop over
a whole log, stay as close to it as a correct model would?

The multiple-shooting fit restarts the model every segment from fitted states, so a model can
fit each 50 ms well and still drift away over a whole log (a friction law or valve lag that is
slightly off, an unmodelled sensor lag). The free run (``identify.traces.free_run``: the log's
recorded voltages, from its first row at rest) shows it, but a correct model does not follow a
log exactly either: its start is known only to the noise (the encoder's count, the pressure
noise) and a stick-slip piston amplifies that. So each channel's free-run error is judged
against what the start's uncertainty alone gives:

    T_c = mean((free_c - log_c)^2) / (sigma_c^2 + spread_c)

``sigma_c`` the channel's noise (``identify.noise``), ``spread_c`` the mean square distance of
``ENSEMBLE`` free runs from starts perturbed within that uncertainty (z0 uniform over one count,
p10 p20 normal with their noise) to the free run itself. Under a correct model ``T_c`` is about
one (pressures) or below (position: the ensemble's spread is mostly a pessimistic figure, but
not always: a stick-slip piston's free run is heavy-tailed). The threshold ``T_MAX`` is
calibrated on the true model of fresh random rigs of ``bench.random_rig``
(``python -m bench.identify_random --calibrate``; figures at ``T_MAX``).

A fitted model is not the truth either: models within the fit's intervals replay a log
differently, and a stick-slip piston turns that into millimetres. Were the fit right, the
truth's free run would lie about a draw's distance from the fit's (``identify.prediction``), so
where a log fails the test above, it is judged again with the draws' mean square distance from
the fitted free run added to the allowance (:func:`allow_parameters`, ``T`` and
``T_start_only`` in the report): it fails only where no model the logs allow would be expected
that far from it. On the randomized benchmark (seed 13, plant 19, fitted from the nominal
nulls' equation-error start: every parameter within 1.4 % of the truth and inside its
interval) the held-out step's p1 failed at T = 25 from the start's spread alone, while the
draws' free runs lay a median 3 mm from the fitted one; with their spread (4.0 kPa RMS in p1,
4.3 mm in z) its largest T was 2.1, and the plant ok, its held-out log reported unable to
validate the fit (``identify.prediction``). Plant 20 of the same benchmark, started from the
fitted nulls (``identify.initial``), a leak, every determined value within 0.8 % and 5 mV:
p1's T 31.9 from the start alone, 7.6 with the draws' 2.0 kPa.

A log whose piston moves at its first row (a log cut from a longer run) has no known start: a
free run from rest says nothing about the model there, and the log is not tested (reported). The
initial spools: of at rest for the first voltages, at null and, for a fitted log, as the fit
estimated them, the one whose largest ``T`` is smallest (:func:`check_log`; for a log not
tested, whose free run is closest over the noise; a held-out log has the first two). The third
is what a log cut from a longer run needs, a long log's stretch above all: its spools at the
first row are wherever the voltages before it left them. Measured on a random rig's PRBS stretch
that starts at rest (``bench.random_rig``, the rig integrated as the identifier is, the fit's
intervals all holding the truth): from rest p2's T was 29.6, from the fitted spools about 1."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from data.logs import RigLog
from pneuleg_jax import Params, Settings, open_loop

from . import noise
from .traces import _fit_quality, _initial_spools, commands, free_run

ENSEMBLE = 8  # perturbed starts per log
T_MAX = 12.0
"""Free-run error over (noise + start spread), per channel, above which a log is not explained.
Calibrated on the TRUE model of 40 fresh rigs of ``bench.random_rig`` without unmodelled effect
(``python -m bench.identify_random --calibrate --plants 40 --seed 1013``, every log that starts
at rest, 68 logs; ``bench/identify_random_verdict.json`` "calibration", rerun when the initial
spools came to be chosen by the test, :func:`check_log`): the largest T per plant is below 1.8
in 29 of 40 and below 5 in 38, but the tail is heavy (11.0, 11.5: a held-out step and a
pre-triggered one replayed open loop whose piston sticks elsewhere; a cut step's 11.4 from rest
is 2.6 at null now): at 12 none of the 40 alarms (at 5, 2 of 40; at 3, 7 of 40). Checked on 40
further rigs it had not seen (``--seed 2013``, 72 logs; "calibration_validation"): none alarms
at 12 (largest 9.4; at 5, 2 of 40; at 3, 11 of 40), so 0 false alarms in 40 fresh plants (95 %
upper bound 7 %). The price: only gross free-run failures are caught
(``bench/identify_random_verdict.json`` "summary", "free_run_test")."""
START_ROWS = 10  # the piston must show no count change over a log's first rows to be tested
SEED = 0  # the ensemble's perturbations are drawn from this seed: the verdict is repeatable


def starts_at_rest(log: RigLog) -> bool:
    """No count change over the first ``START_ROWS`` rows: the free run's start at rest holds."""
    z = np.asarray(log.z[:START_ROWS])
    return float(np.ptp(z)) == 0.0


def replay(log: RigLog, p: Params, du1: float, du2: float, st: Settings, n_max: int,
           fitted=None) -> dict[str, tuple[dict, object]]:  # fmt: skip
    """The free runs from each initial spools on offer (rest, null and, given, ``fitted``: two
    voltage equivalents, :func:`identify.traces.free_run`): by name, (run, spools)."""
    options = {"rest": "rest", "null": "null"} | ({} if fitted is None else {"fitted": fitted})
    return {k: (free_run(log, p, du1, du2, st, n_max, v), v) for k, v in options.items()}


def spread(log: RigLog, p: Params, du1: float, du2: float, st: Settings, n_max: int,
           sigma: dict[str, float], spools, centre: dict) -> dict[str, float]:  # fmt: skip
    """Per channel: the mean square distance of ``ENSEMBLE`` free runs from perturbed starts to
    the free run ``centre`` (see the module), the initial spools ``spools`` as
    :func:`identify.traces.free_run` takes them."""
    rng = np.random.default_rng(SEED)
    q = sigma["z"] * np.sqrt(12.0)  # one count
    z0 = log.z[0] + rng.uniform(-q / 2, q / 2, ENSEMBLE)
    p10 = log.p1[0] + rng.normal(0.0, sigma["p1"], ENSEMBLE)
    p20 = log.p2[0] + rng.normal(0.0, sigma["p2"], ENSEMBLE)
    u1, u2 = commands(log, du1, du2, n_max)
    xv = _initial_spools(log, p, du1, du2, spools)
    run = jax.vmap(
        lambda a, b, c: open_loop(
            p, u1, u2, log.Tc, a, b, c, st, jnp.asarray(xv[0]), jnp.asarray(xv[1])
        )  # fmt: skip
    )
    tr = run(jnp.asarray(z0), jnp.asarray(p10), jnp.asarray(p20))
    n = len(log)
    return {
        c: float(np.mean((np.asarray(getattr(tr, c))[:, :n] - centre[c][None]) ** 2))
        for c in noise.CHANNELS
    }


def statistic(free: dict, log: RigLog, sigma: dict[str, float], spread_: dict[str, float]):
    """Per channel ``T_c`` (see the module) of the free run ``free`` against ``log``."""
    return {
        c: float(np.mean((free[c] - np.asarray(getattr(log, c))) ** 2))
        / (sigma[c] ** 2 + spread_[c])
        for c in noise.CHANNELS
    }


def check_log(log: RigLog, p: Params, du1: float, du2: float, st: Settings, n_max: int,
              sigma: dict[str, float], fitted=None) -> dict:  # fmt: skip
    """One log's free run (``free``, with the ``initial_spools`` chosen; ``fitted``: the fit's
    estimate of them, for a fitted log) and its test: ``T`` per channel, the position RMS [m],
    ``passed``; ``tested: False`` with the reason where the log's start is unknown.

    The initial spools are a nuisance the log does not show, so each on offer is tried and the
    one with the smallest largest ``T`` is kept, judged with its own spread (every start's
    ensemble is run). Chosen by the error over the noise alone, the position would decide (its
    noise is a fraction of a count, a stick-slip piston's error a millimetre): on the randomized
    benchmark (``--seed 2027``, plant 16, a closed-loop step recorded from its 189th period) the
    true model's free run from rest was closer in z (0.18 against 0.83 mm RMS at null) and
    p2's ``T`` 13.4 against 0.8 at null, whose perturbed starts spread as far as its z error."""
    runs = replay(log, p, du1, du2, st, n_max, fitted)
    if not starts_at_rest(log):
        alone = dict.fromkeys(noise.CHANNELS, 0.0)  # the error over the noise alone
        err = {k: sum(statistic(f, log, sigma, alone).values()) for k, (f, _) in runs.items()}
        pick = min(err, key=err.get)
        free, spools = runs[pick]
        return _run(free, pick, spools, log) | {
            "tested": False, "reason": "the piston moves at its first row"
        }  # fmt: skip
    tests = {}
    for k, (free, spools) in runs.items():
        s = spread(log, p, du1, du2, st, n_max, sigma, spools, free)
        tests[k] = (s, statistic(free, log, sigma, s))
    pick = min(tests, key=lambda k: max(tests[k][1].values()))
    (free, spools), (s, t) = runs[pick], tests[pick]
    return _run(free, pick, spools, log) | {
        "tested": True,
        "T": t,
        "passed": max(t.values()) <= T_MAX,
        "spread_rms": {c: float(np.sqrt(v)) for c, v in s.items()},
        "T_by_spools": {k: max(v[1].values()) for k, v in tests.items()},
    }


def _run(free: dict, pick: str, spools, log: RigLog) -> dict:
    return {"free": free, "initial_spools": pick, "spools": spools,
            "rms_z_m": float(np.sqrt(np.mean((free["z"] - log.z) ** 2)))}  # fmt: skip


def failed(q: dict) -> bool:
    """A :func:`check_log` result that was tested and failed."""
    return bool(q.get("tested")) and not q["passed"]


def allow_parameters(q: dict, log: RigLog, sigma: dict[str, float],
                     parameter_ms: dict[str, float]) -> dict:  # fmt: skip
    """A :func:`check_log` result judged again with ``parameter_ms`` (per channel: the mean
    square distance of free runs of models within the fit's intervals from the fitted one,
    :func:`identify.prediction.spread`) added to the start's spread: ``T`` and ``passed``
    from that, ``T_start_only`` the test before, ``parameter_spread_rms`` the addition."""
    start = {c: v**2 for c, v in q["spread_rms"].items()}
    both = {c: start[c] + parameter_ms[c] for c in noise.CHANNELS}
    t = statistic(q["free"], log, sigma, both)
    return q | {
        "T": t,
        "passed": max(t.values()) <= T_MAX,
        "T_start_only": q["T"],
        "parameter_spread_rms": {c: float(np.sqrt(parameter_ms[c])) for c in noise.CHANNELS},
    }


def check_logs(logs: dict[str, RigLog], p: Params, du1: float, du2: float, st: Settings,
               n_max: int, sigmas: dict[str, dict[str, float]],
               fitted: dict | None = None) -> dict[str, dict]:  # fmt: skip
    """:func:`check_log` for each named log (``sigmas``: each log's noise per channel;
    ``fitted``: the fitted logs' initial spools by name, as the fit estimated them)."""
    fitted = fitted or {}
    return {n: check_log(log, p, du1, du2, st, n_max, sigmas[n], fitted.get(n))
            for n, log in logs.items()}  # fmt: skip


def report(results: dict[str, dict]) -> dict:
    """The JSON-ready part of :func:`check_logs`' results (no traces, the spools by name)."""
    return {n: {k: v for k, v in q.items() if k not in ("free", "spools")}
            for n, q in results.items()}  # fmt: skip


def heldout(results: dict[str, dict], names: list[str], logs: list[RigLog]) -> tuple[dict, dict]:
    """The held-out ``logs``' validation from their free runs in :func:`check_logs`' results:
    their fit quality (free-run NRMSE, with the initial spools chosen) and their traces for the
    figures, by name."""
    quality: dict[str, dict] = {}
    traces: dict[str, dict] = {}
    if logs:
        h_free = [results[n]["free"] for n in names]
        quality = _fit_quality(names, logs, [None] * len(logs), h_free)
        for n in names:
            quality[n]["initial_spools"] = results[n]["initial_spools"]
        for n, log, f_ in zip(names, logs, h_free, strict=True):
            traces[n] = {
                "t": np.asarray(log.t),
                "seg": None,
                "free": f_,
                "log": log,
                "heldout": True,
            }
    return quality, traces
