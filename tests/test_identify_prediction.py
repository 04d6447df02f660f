"""identify.prediction: whether a held-out log's free run is determined well enough by the fit's
intervals to validate it, on a log of the model itself (an open-loop PRBS, recorded through an
encoder count and pressure noise drawn here)."""

from __future__ import annotations

import numpy as np
import pytest

from data.logs import make_log
from identify import coords, freerun, prediction, verdict
from pneuleg_jax import Params, Settings, open_loop

P = Params()
FREE = ("Fc", "Bv", "u0_1", "u0_2")
ST = Settings()


def _prbs(rest_rows: int):
    """1 s of PRBS at 1 kHz, valves about 5 V +-0.3 V (at 5 V for the first ``rest_rows``),
    from rest at mid-stroke."""
    rng = np.random.default_rng(7)
    n = 1000
    s = np.repeat(rng.choice([-1.0, 1.0], n // 40 + 1), 40)[:n]
    s[:rest_rows] = 0.0
    u1, u2 = 5.0 + 0.3 * s, 5.0 - 0.3 * s
    p20 = 0.2e6 + P.m * P.g / P.A
    tr = open_loop(P, u1, u2, 1e-3, 0.1, 0.2e6, p20, ST)
    count = 10e-6
    z = np.round(np.asarray(tr.z)[:n] / count) * count
    p1 = np.asarray(tr.p1)[:n] + rng.normal(0.0, 1500.0, n)
    p2 = np.asarray(tr.p2)[:n] + rng.normal(0.0, 1500.0, n)
    return make_log(np.arange(n) * 1e-3, z, p1, p2, u1, u2)


@pytest.fixture(scope="module")
def log():
    """The PRBS from its first row: the piston moves at once (no free-run test)."""
    return _prbs(0)


@pytest.fixture(scope="module")
def log_at_rest():
    """The PRBS after 60 rows at null: its free run is tested (identify.freerun)."""
    return _prbs(60)


def _values():
    return {"Fc": P.Fc, "Bv": P.Bv, "u0_1": P.u0, "u0_2": P.u0}


def test_draws_follow_the_covariance_and_span_what_is_not_determined():
    """The draws' sample covariance in the fit's coordinates is the one given; a coordinate
    with an infinite variance (not determined) is uniform across its bounds, whatever its
    value."""
    cov = np.diag([0.02**2, 0.05**2, 1e-3**2, np.inf])
    cov[0, 1] = cov[1, 0] = 0.6 * 0.02 * 0.05
    sets = prediction.draws(_values(), cov, FREE, 4000, seed=3)
    xi = np.array([coords.values_to_xi(s, FREE) for s in sets])
    b = coords.BOUNDS["u0_2"]
    assert b.lo <= xi[:, 3].min() < b.lo + 0.01 and b.hi - 0.01 < xi[:, 3].max() <= b.hi
    # uniform: the mean of 4000 draws has a sd of (hi - lo) / 219 = 9 mV; 30 mV is 3.3 of it
    assert abs(np.mean(xi[:, 3]) - 0.5 * (b.lo + b.hi)) < 0.03
    c = np.cov(xi[:, :3].T)
    np.testing.assert_allclose(np.sqrt(np.diag(c)), [0.02, 0.05, 1e-3], rtol=0.05)
    assert abs(c[0, 1] / np.sqrt(c[0, 0] * c[1, 1]) - 0.6) < 0.05


def test_an_undetermined_static_friction_is_drawn_as_its_ratio_to_the_coulomb_friction():
    free = ("Fs", "Fc")
    cov = np.diag([np.inf, 0.01**2])
    sets = prediction.draws({"Fs": 15.0, "Fc": 10.0}, cov, free, 2000, seed=4)
    fc = np.array([q["Fc"] for q in sets])
    ratio = np.array([q["Fs"] for q in sets]) / fc
    assert abs(np.std(np.log(fc)) - 0.01) < 0.001  # Fc as its covariance says
    r = coords.FS_RATIO
    assert r.lo <= ratio.min() < 1.02 * r.lo and 0.98 * r.hi < ratio.max() <= r.hi


def test_a_free_run_is_undetermined_where_the_intervals_allow_far_better_replays(log):
    """A fit 10 mV off in the first valve's null. With an interval of 1e-6 V about it, every
    draw replays the log as badly as the fit: its free run is determined (and tests the fit:
    the truth replays the log far closer). With +-30 mV (95 %) the draws reach the truth and
    beat the fit by more than 1.5x: not determined, said so."""
    sigma = {"z": 10e-6 / np.sqrt(12.0), "p1": 1500.0, "p2": 1500.0}
    du1 = 0.010
    fit = _values() | {"u0_1": P.u0 + du1}
    run = freerun.check_log(log, P, du1, 0.0, ST, len(log), sigma)
    true_run = freerun.check_log(log, P, 0.0, 0.0, ST, len(log), sigma)
    assert run["rms_z_m"] > 3 * true_run["rms_z_m"]  # the 10 mV show in the free run
    tight = prediction.draws(fit, np.eye(4) * 1e-12, FREE, 8)
    q = prediction.judge(log, run, P, P.u0, tight, ST, len(log))
    assert q["determined"] and abs(q["ratio_q90"] - 1.0) < 0.01
    loose = prediction.draws(fit, np.diag([1e-12, 1e-12, 0.015**2, 1e-12]), FREE, 16)
    q = prediction.judge(log, run, P, P.u0, loose, ST, len(log))
    assert not q["determined"] and q["ratio_q90"] > prediction.RATIO
    assert q["draws_rms_z_m"]["min"] < run["rms_z_m"] / prediction.RATIO
    assert "do not determine" in prediction.line("held", q, run["rms_z_m"])


def test_a_free_run_is_undetermined_where_the_draws_spread_beyond_the_fits_error(log):
    """The fit at the truth, its intervals +-30 mV (95 %) in the first valve's null: almost
    every draw replays the log worse than the fit (the first condition holds), but their free
    runs lie far beyond the fit's error from the fit's, so a fit one such draw away from the
    truth would have failed 1.5x: not determined, the spread named. With an interval of 1 mV
    the draws stay within the fit's error of it: determined."""
    sigma = {"z": 10e-6 / np.sqrt(12.0), "p1": 1500.0, "p2": 1500.0}
    run = freerun.check_log(log, P, 0.0, 0.0, ST, len(log), sigma)
    loose = prediction.draws(_values(), np.diag([1e-12, 1e-12, 0.015**2, 1e-12]), FREE, 16)
    q = prediction.judge(log, run, P, P.u0, loose, ST, len(log))
    assert q["ratio_q90"] <= prediction.RATIO  # no draw beats the fit by 1.5x
    assert q["spread_q90_over_fit_error"] > 3.0 * prediction.SPREAD
    assert not q["determined"]
    text = prediction.line("held", q, run["rms_z_m"])
    assert "the fit's error from the fit's" in text and "closer than the fit" not in text
    narrow = prediction.draws(_values(), np.diag([1e-12, 1e-12, 0.0005**2, 1e-12]), FREE, 16)
    q = prediction.judge(log, run, P, P.u0, narrow, ST, len(log))
    assert q["determined"], q


def test_draws_come_from_the_reported_intervals_where_the_profile_widened_them():
    """Fc's reported interval twice its curvature's width (in log): its standard deviation
    doubles, its correlation with Bv stays; Bv, reported as the curvature gave it, stays."""
    cov = np.array([[1e-4, 0.5e-4], [0.5e-4, 1e-4]])
    table = {"Fc": {"ci95": [9.0, 11.0], "ci95_curvature": [np.sqrt(9.0 * 10), np.sqrt(11.0 * 10)]},
             "Bv": {"ci95": [1.0, 2.0]}}  # fmt: skip
    out = prediction.reported_covariance(cov, table, ("Fc", "Bv"))
    f = np.log(11.0 / 9.0) / np.log(np.sqrt(11.0 / 9.0))
    np.testing.assert_allclose(f, 2.0)
    np.testing.assert_allclose(out, [[4e-4, 1e-4], [1e-4, 1e-4]])


def test_a_failed_free_run_is_judged_again_with_the_intervals_spread(log_at_rest):
    """A fit 20 mV off in the first valve's null: its free run fails on the noise and the
    start's spread alone. With the null's standard deviation 20 mV (the truth one standard
    deviation away) the draws' spread explains the error: it passes; with 5 mV (four away) or
    0.1 mV it still fails, T_start_only kept beside T."""
    log = log_at_rest
    sigma = {"z": 10e-6 / np.sqrt(12.0), "p1": 1500.0, "p2": 1500.0}
    du1 = 0.020
    fit = _values() | {"u0_1": P.u0 + du1}
    run = freerun.check_log(log, P, du1, 0.0, ST, len(log), sigma)
    assert freerun.failed(run) and max(run["T"].values()) > 10 * freerun.T_MAX
    verdicts = {}
    for sd in (1e-4, 0.005, 0.020):
        sets = prediction.draws(fit, np.diag([1e-12, 1e-12, sd**2, 1e-12]), FREE, 16)
        sp = prediction.spread(log, P, P.u0, sets, ST, len(log), run["spools"], run["free"])
        q = freerun.allow_parameters(run, log, sigma, sp.ms)
        assert q["T_start_only"] == run["T"] and all(q["T"][c] <= run["T"][c] for c in run["T"])
        verdicts[sd] = q["passed"]
    assert verdicts == {1e-4: False, 0.005: False, 0.020: True}
    reasons = verdict.adequacy({}, 1.0, {"a": run, "b": q | {"passed": False}})["verdict"]
    assert "the noise and the start allow" in reasons and "the fit's intervals allow" in reasons
