"""The adequacy verdict's free-run test (issue 13): the statistic of identify.freerun on
synthetic free runs, and its place in the verdict."""

from types import SimpleNamespace

import numpy as np

from identify import freerun, verdict

N = 1000
SIGMA = {"z": 3e-6, "p1": 2e3, "p2": 2e3}
NO_SPREAD = {"z": 0.0, "p1": 0.0, "p2": 0.0}


def _log(rng, truth):
    """A "log": the truth plus white noise of SIGMA."""
    return SimpleNamespace(**{c: truth[c] + rng.normal(0.0, SIGMA[c], N) for c in SIGMA})


def _truth():
    t = np.linspace(0.0, 1.0, N)
    return {"z": 0.05 + 0.02 * t, "p1": 2e5 + 5e4 * t, "p2": 3e5 - 4e4 * t}


def test_white_noise_passes():
    # A correct model's free run with an exact start: log - free is white noise of SIGMA, so T
    # is chi^2_N / N (mean 1, sd 0.045): P(T > 3) is below 1e-100, none of 200 exceeds even 3.
    rng = np.random.default_rng(1)
    truth = _truth()
    ts = [
        max(freerun.statistic(truth, _log(rng, truth), SIGMA, NO_SPREAD).values())
        for _ in range(200)
    ]
    assert max(ts) <= min(3.0, freerun.T_MAX)
    assert abs(np.mean(ts) - 1.0) < 0.1


def test_spread_discounts_the_start():
    # A free run off by what its start's uncertainty gives passes once the spread is counted.
    rng = np.random.default_rng(2)
    truth = _truth()
    log = _log(rng, truth)
    off = dict(truth, z=truth["z"] + 2 * np.sqrt(freerun.T_MAX) * SIGMA["z"])
    assert freerun.statistic(off, log, SIGMA, NO_SPREAD)["z"] > freerun.T_MAX
    spread = dict(NO_SPREAD, z=4 * freerun.T_MAX * SIGMA["z"] ** 2)
    assert freerun.statistic(off, log, SIGMA, spread)["z"] <= freerun.T_MAX


def test_drifting_or_biased_free_run_fails():
    rng = np.random.default_rng(3)
    truth = _truth()
    log = _log(rng, truth)
    # Each 3 T_MAX times the noise's mean square: T about 3 T_MAX (the drift) or 1 + 3 T_MAX.
    k = np.sqrt(3 * freerun.T_MAX)
    drift = dict(truth, z=truth["z"] + np.linspace(0.0, np.sqrt(3) * k * SIGMA["z"], N))
    bias = dict(truth, p1=truth["p1"] + k * SIGMA["p1"])
    t_drift = freerun.statistic(drift, log, SIGMA, NO_SPREAD)
    t_bias = freerun.statistic(bias, log, SIGMA, NO_SPREAD)
    assert t_drift["z"] > freerun.T_MAX and t_drift["p1"] < 1.5
    assert t_bias["p1"] > freerun.T_MAX and t_bias["z"] < 1.5


def _q(t):
    return {"tested": True, "T": t, "passed": max(t.values()) <= freerun.T_MAX}


def test_a_failing_free_run_makes_the_model_inadequate():
    good = {"chi2_per_dof": 1.0, "lag1_autocorrelation": 0.0, "rms": 1.0, "samples": 100}
    stats = {"a": {"z": good, "p1": good, "p2": good}}
    ok = _q({"z": 0.5, "p1": 1.0, "p2": 1.1})
    bad = _q({"z": 0.5, "p1": 1.0, "p2": 3 * freerun.T_MAX})
    untested = {"tested": False, "reason": "the piston moves at its first row"}
    v = verdict.adequacy(stats, 1.0, {"a": ok, "held": untested})
    assert v["adequate"] and v["free_run_reasons"] == []
    v = verdict.adequacy(stats, 1.0, {"a": ok, "held": bad})
    assert not v["adequate"]
    assert v["worst_logs"] == ["held"] and "held p2 (free run)" in v["worst_channels"]
    assert "held free run: p2 error" in v["free_run_reasons"][0]
    assert verdict.status_of([], v["adequate"], True) == "inadequate"


def test_a_log_that_starts_moving_is_not_tested():
    still = SimpleNamespace(z=np.r_[np.full(20, 0.1), np.linspace(0.1, 0.2, 50)])
    moving = SimpleNamespace(z=np.linspace(0.1, 0.2, 70))
    assert freerun.starts_at_rest(still) and not freerun.starts_at_rest(moving)


def test_a_fitted_log_cut_mid_transient_is_replayed_from_its_fitted_spools():
    """A log that starts at rest with its spools off rest and null (a stretch cut from a longer
    run), made by the model itself with the spools 0.4 V off: from rest or null its free run
    leaves it (T above T_MAX: 21 for z); with the fit's spools among the starts it is chosen and the
    true model passes."""
    import jax.numpy as jnp

    from data.logs import make_log
    from pneuleg_jax import Params, Settings, open_loop, valve

    p, st, n, Tc = Params(), Settings(), 600, 1e-3
    rng = np.random.default_rng(4)
    u1 = np.r_[np.full(60, 5.0), np.repeat(5.0 + rng.choice([-0.3, 0.3], n // 30 - 2), 30)]
    u2 = 10.0 - u1
    e = (0.4, -0.4)  # the spools' offsets from rest for the first voltages [V equivalent]
    xv = [float(valve.spool_rest(u[0], p)) + p.Kv * d for u, d in ((u1, e[0]), (u2, e[1]))]
    tr = open_loop(p, jnp.asarray(u1), jnp.asarray(u2), Tc, 0.1, 2.3e5, 2.4366e5, st,
                   jnp.asarray(xv[0]), jnp.asarray(xv[1]))  # fmt: skip
    z = np.round(np.asarray(tr.z)[:n] / 1e-5) * 1e-5
    p1 = np.asarray(tr.p1)[:n] + rng.normal(0.0, 2e3, n)
    p2 = np.asarray(tr.p2)[:n] + rng.normal(0.0, 2e3, n)
    log = make_log(np.arange(n) * Tc, z, p1, p2, u1, u2)
    assert freerun.starts_at_rest(log) and np.ptp(z) > 1e-3  # at rest, then it moves
    sigma = {"z": 1e-5 / np.sqrt(12.0), "p1": 2e3, "p2": 2e3}
    alone = freerun.check_log(log, p, 0.0, 0.0, st, n, sigma)
    assert alone["initial_spools"] in ("rest", "null") and not alone["passed"], alone["T"]
    with_fit = freerun.check_log(log, p, 0.0, 0.0, st, n, sigma, fitted=e)
    assert with_fit["initial_spools"] == "fitted" and with_fit["passed"], with_fit["T"]
    assert max(with_fit["T"].values()) < 3.0
    assert "spools" not in freerun.report({"a": with_fit})["a"]


def _plant16_cut_log():
    """The benchmark's ``--seed 2027`` plant 16 (``bench.random_rig``): the rig, its closed-loop
    step recorded from its 189th period, the identifier's settings, the log's noise and the
    rig's null offsets."""
    from bench import random_rig
    from identify import core, noise
    from pneuleg_jax import Settings

    rng = np.random.default_rng([2027, 16])
    n_logs = int(rng.integers(1, 6))
    rig, runs, _ = random_rig.draw_case(rng, None, n_logs, rng.uniform(0.5, 5, n_logs))
    logs = [random_rig.simulate(rig, r, rng, pad_to=6000) for r in runs[:3]]  # one compilation
    assert runs[2].kind == "cut" and runs[2].skip == 189
    assumed = {"z": core.SIGMA_Z, "p1": core.SIGMA_P, "p2": core.SIGMA_P}
    sigma = {c: q["sigma"] for c, q in noise.estimate(logs[2], assumed).items()}
    return rig, logs[2], Settings(), sigma, rig.u0_1 - rig.p.u0, rig.u0_2 - rig.p.u0


def test_the_initial_spools_are_chosen_by_the_test_not_by_the_position_alone():
    """A closed-loop step of a random rig (``bench.random_rig``, the benchmark's ``--seed 2027``
    plant 16, the TRUE model) recorded from its 189th period, piston at rest, spools wherever
    the controller had them. From rest its free run is closer in z (0.18 mm RMS against 0.83
    mm at null: over z's noise, a fraction of a 5 um count, that outweighs the pressures) but
    p2's T is 13.4; at null, whose perturbed starts spread as far, every T is below 5. Chosen
    over the noise alone, rest was taken and a correct model refused; now every start on offer
    is tested and null kept."""
    rig, log, st, sigma, du1, du2 = _plant16_cut_log()
    assert freerun.starts_at_rest(log)
    n = len(log)
    runs_ = freerun.replay(log, rig.p, du1, du2, st, n, None)
    z_err = {k: float(np.mean((f["z"] - log.z) ** 2)) for k, (f, _) in runs_.items()}
    assert z_err["rest"] < z_err["null"]  # the old choice: rest
    q = freerun.check_log(log, rig.p, du1, du2, st, n, sigma)
    assert q["T_by_spools"]["rest"] > freerun.T_MAX, q["T_by_spools"]
    assert q["initial_spools"] == "null" and q["passed"] and max(q["T"].values()) < 5.0, q["T"]


def test_a_log_whose_piston_moves_at_its_first_row_is_not_tested_and_says_why():
    """The cut step above cut again two rows after the piston's first count: a free run from
    rest cannot start there, so the log gets no T, is neither passed nor failed, and says why;
    its free run is the one of the spools on offer closest to the log over the noise."""
    from data.logs import make_log
    from identify import noise

    rig, log, st, sigma, du1, du2 = _plant16_cut_log()
    z = np.asarray(log.z)
    k = int(np.flatnonzero(z != z[0])[0]) + 2
    cols = (np.asarray(c)[k:] for c in (log.t, log.z, log.p1, log.p2, log.u1, log.u2))
    t, *rest = cols
    moving = make_log(t - t[0], *rest)
    assert not freerun.starts_at_rest(moving) and np.ptp(np.asarray(moving.z)[:3]) > 0
    n = len(log)  # the compilation of the test above
    q = freerun.check_log(moving, rig.p, du1, du2, st, n, sigma)
    assert q["tested"] is False and q["reason"] == "the piston moves at its first row"
    assert "T" not in q and "passed" not in q and not freerun.failed(q)
    zero = dict.fromkeys(noise.CHANNELS, 0.0)
    runs_ = freerun.replay(moving, rig.p, du1, du2, st, n, None)
    err = {
        k: sum(freerun.statistic(f, moving, sigma, zero).values()) for k, (f, _) in runs_.items()
    }
    assert set(err) == {"rest", "null"} and q["initial_spools"] == min(err, key=err.get)
    assert np.isfinite(q["rms_z_m"]) and "spools" not in freerun.report({"m": q})["m"]


def test_fs_at_its_lower_bound_is_not_determined_not_a_failed_fit():
    """Fs / Fc at 1, the model's own bound (no static friction above the Coulomb friction
    seen), leaves Fs not determined and the fit not failed; at the upper bound (5), or Fs at a
    bound of its own (Fc not free), the fit failed."""
    from identify import core
    from identify.lm import FitResult

    def problems_of(values, free):
        w = core.w_of(values, free)
        fr = FitResult(w, np.zeros((1, 6)), np.zeros(1, bool), 1.0, 2.0, 5, True, [])
        problems, at_bound = verdict.fit_problems(fr, 2.0, 60, free, values)
        return problems, at_bound, verdict.no_static_excess(at_bound, values, free)

    free = ("Fs", "Fc", "Bv")
    problems, at_bound, why = problems_of({"Fs": 10.00001, "Fc": 10.0, "Bv": 100.0}, free)
    assert at_bound == ["Fs"] and problems == []
    assert why["Fs"].startswith("Fs / Fc = 1.0000, at its lower bound 1")
    assert "breaking away from rest" in why["Fs"]
    assert verdict.status_of(problems, True, not why) == "not_determined"
    problems, at_bound, why = problems_of({"Fs": 49.9999, "Fc": 10.0, "Bv": 100.0}, free)
    assert at_bound == ["Fs"] and why == {} and problems[0].startswith("Fs / Fc = 4.9999")
    lo = core.BOUNDS["Fs"].lo
    problems, at_bound, why = problems_of({"Fs": lo * 1.00001, "Bv": 100.0}, ("Fs", "Bv"))
    assert at_bound == ["Fs"] and why == {} and "ended at a bound" in problems[0]


def test_a_parameter_at_a_bound_the_cost_is_flat_along_is_not_determined_not_a_failed_fit():
    """Cd at its upper bound 1 where the curvature sees nothing along it (blind) leaves Cd not
    determined and the fit not failed; where the cost does rise along it the bound is the
    data's answer and the fit failed."""
    from identify import core
    from identify.lm import FitResult

    free = ("Fc", "Cd")
    values = {"Fc": 10.0, "Cd": 0.99999999}
    fr = FitResult(core.w_of(values, free), np.zeros((1, 6)), np.zeros(1, bool), 1.0, 2.0, 5,
                   True, [])  # fmt: skip
    problems, at_bound = verdict.fit_problems(fr, 2.0, 60, free, values, blind=("Cd",))
    why = verdict.unseen_at_bound(at_bound, ("Cd",))
    assert at_bound == ["Cd"] and problems == [] and "cost flat along it" in why["Cd"]
    assert verdict.status_of(problems, True, not why) == "not_determined"
    problems, at_bound = verdict.fit_problems(fr, 2.0, 60, free, values, blind=("Fc",))
    assert verdict.unseen_at_bound(at_bound, ("Fc",)) == {}
    assert len(problems) == 1 and problems[0].startswith("Cd = 1 - ended at a bound")
