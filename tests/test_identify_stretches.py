"""identify.stretches: which stretches of long logs are fitted, and what the rest would change.

The logs here are made up in numpy (a piston path of rests and slides, voltages stepped), not by
the model; the step's test is a linear least-squares problem split in two."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

from data.logs import make_log
from identify import localfit, stretches
from pneuleg_jax import Params

TC = 1e-3


def _log(n: int, seed: int, breaks_at: tuple[int, ...] = (), jumps_at: tuple[int, ...] = ()):
    """``n`` rows: a piston that stays put (one encoder count of 10 um) except for a slide of
    200 rows after each row of ``breaks_at``, voltages at 5 V +-0.3 V switched at each row of
    ``jumps_at``, pressures a random walk."""
    rng = np.random.default_rng(seed)
    v = np.zeros(n)
    for k in breaks_at:
        v[k : k + 200] = 0.05
    z = 0.1 + np.round(np.cumsum(v) * TC / 10e-6) * 10e-6
    s = np.ones(n)
    for k in jumps_at:
        s[k:] *= -1.0
    p = 0.2e6 + np.cumsum(rng.normal(0.0, 50.0, (2, n)), axis=1)
    return make_log(np.arange(n) * TC, z, p[0], p[1], 5.0 + 0.3 * s, 5.0 - 0.3 * s)


def test_short_logs_are_fitted_whole():
    assert stretches.choose([_log(3000, 0), _log(2000, 1)], 5.0, max_fit_s=5.0) is None


@pytest.mark.parametrize("seed", range(20))
def test_the_stretches_hold_the_budget_and_with_the_rest_every_row_once(seed):
    """Random logs (1 to 4, of 0.5 to 20 s, events anywhere) and budgets: the stretches lie
    inside their logs, hold at most the budget, do not overlap, are not adjacent (adjacent
    windows are one stretch), none is a log's last few rows alone, and with :func:`complement`
    they cover every row exactly once."""
    rng = np.random.default_rng(seed)
    logs = []
    for i in range(int(rng.integers(1, 5))):
        n = int(rng.integers(500, 20000))
        logs.append(
            _log(n, 100 * seed + i, tuple(rng.integers(0, n, 5)), tuple(rng.integers(0, n, 8)))
        )
    total_s = sum(len(g) for g in logs) * TC
    budget = float(rng.uniform(0.1, 1.0)) * total_s
    chosen = stretches.choose(logs, 5.0, max_fit_s=budget)
    if budget >= total_s:
        assert chosen is None
        return
    assert chosen is not None and sum(s.b - s.a for s in chosen) <= budget / TC + 1e-9
    assert all(s.b - s.a >= 500 for s in chosen)  # no log's last few rows alone
    rest = stretches.complement(chosen, logs, min_rows=1)
    for i, log in enumerate(logs):
        count = np.zeros(len(log), int)
        mine = sorted(s for s in chosen if s.log == i)
        for s in mine + [s for s in rest if s.log == i]:
            assert 0 <= s.a < s.b <= len(log)
            count[s.a : s.b] += 1
        assert np.all(count == 1)
        assert all(b.a > a.b for a, b in zip(mine, mine[1:], strict=False))


def test_the_window_that_alone_holds_an_event_is_chosen():
    """Twenty 1 s windows; the only break-away in 11 and the only valve transient in 17, the
    rest alike. A budget of two windows takes exactly those two."""
    log = _log(20000, 3, breaks_at=(11300,), jumps_at=(17500,))
    chosen = stretches.choose([log], 5.0, max_fit_s=2.0)
    assert chosen == [stretches.Stretch(0, 11000, 12000), stretches.Stretch(0, 17000, 18000)]
    names = [stretches.name("rig", log, s) for s in chosen]
    assert names == ["rig@11.000-11.999s", "rig@17.000-17.999s"]
    piece = stretches.cut(log, chosen[0])
    np.testing.assert_array_equal(piece.z, log.z[11000:12000])
    assert piece.source == "<memory>@11.000-11.999s"  # named after its log's source


def test_the_rest_step_is_what_fitting_everything_would_give_on_a_linear_problem():
    """Linear least squares, rows split into a fitted part and a rest: the fitted part's
    solution plus the rest's step (its normal matrix and gradient at that solution) is the
    solution of all rows; the step over the half-widths is what the report says."""
    rng = np.random.default_rng(5)
    n = 4
    A, B = rng.normal(size=(300, n)), rng.normal(size=(900, n))
    x_true = rng.normal(size=n)
    ya = A @ x_true + rng.normal(0.0, 0.1, 300)
    yb = B @ x_true + 0.3 + rng.normal(0.0, 0.1, 900)  # the rest holds an offset the fit lacks
    xa = np.linalg.lstsq(A, ya, rcond=None)[0]
    x_all = np.linalg.lstsq(np.vstack([A, B]), np.r_[ya, yb], rcond=None)[0]
    part = {"S": B.T @ B, "g": B.T @ (B @ xa - yb), "chi2": 1.0, "dof": 1, "segments": 1,
            "worst": [], "left_out_of_step": 0}  # fmt: skip
    part |= {"S_at_noise": part["S"], "g_at_noise": part["g"]}
    cov = np.diag(np.full(n, 0.01**2))
    free = ("a", "b", "c", "d")
    q = stretches.rest_step(A.T @ A, part, cov, 1.0, free, 1.96)
    step = np.linalg.solve(A.T @ A + B.T @ B, -part["g"])
    np.testing.assert_allclose(xa + step, x_all, rtol=1e-10)
    frac = np.abs(x_all - xa) / (1.96 * 0.01)
    np.testing.assert_allclose([q["step_over_half_width"][k] for k in free], frac, rtol=1e-8)
    assert q["largest"] == pytest.approx(frac.max())
    T = np.sum(((x_all - xa) / 0.01) ** 2)  # the step in the fit's covariance
    assert q["T"] == pytest.approx(T, rel=1e-8) and q["dof_T"] == n
    assert q["T_limit"] == pytest.approx(13.2767, rel=1e-4)  # chi-square(4), 99 %
    assert q["passed"] == (T <= q["T_limit"])
    assert "would move" in stretches.line(q, 30.0, 600.0)


@pytest.fixture(scope="module")
def prbs(tmp_path_factory):
    """2 s of open-loop PRBS of the bundled logs' plant, without the leak (data.generate_logs:
    its own finer integration and sensor noise)."""
    from data import generate_logs as gen
    from data import read_log
    from pneuleg_jax import Scenario

    exp = gen.Experiment("p", "open", 2.0, Scenario(z0=0.12, p10=0.28e6, p20=0.29366e6),
                         "test PRBS", prbs_amplitude=0.25)  # fmt: skip
    folder = tmp_path_factory.mktemp("prbs")
    return read_log(gen.generate(folder, leak=False, experiments=(exp,))[0]), gen.TRUTH


def test_the_rest_check_steps_back_towards_the_truth(prbs):
    """:func:`check_rest` at the truth and at globals 25 % off in Fc and Bv, on 2 s of log in
    chunks of 8 segments: at the truth the rest's Gauss-Newton step is within its own 95 %
    half-widths jointly (its T below chi-square's 99.9 % quantile); from the wrong point it
    takes Fc and Bv most of the way back."""
    from identify import coords, core

    log, truth = prbs
    free = core.DEFAULT_FREE
    cfg = core.Config(free=free, Tc=log.Tc)
    fit_segs = core.make_segments([stretches.cut(log, stretches.Stretch(0, 0, 400))], 50)
    assert np.shape(fit_segs.u1)[0] == 8
    sigmas = np.array([[core.SIGMA_Z, core.SIGMA_P, core.SIGMA_P]])
    true = {n: float(getattr(truth, n)) for n in free}
    xi_true = coords.values_to_xi(true, free)
    for shift, tol in ((1.0, None), (1.25, 0.3)):
        values = true | {"Fc": shift * true["Fc"], "Bv": shift * true["Bv"]}
        w = coords.w_of(values, free)
        part = stretches.check_rest(w, fit_segs, [log], sigmas, 50, Params(), cfg, ["prbs"])
        assert part["segments"] == -(-len(log) // 50) and part["dof"] > 0
        worst = part["worst"]  # the segments the model explains worst, worst first
        assert len(worst) == stretches.N_WORST and all(q["log"] == "prbs" for q in worst)
        per_dof = [q["chi2_per_dof"] for q in worst]
        assert per_dof == sorted(per_dof, reverse=True)
        assert per_dof[0] >= part["chi2"] / part["dof"]  # the worst above the average
        assert all(0.0 <= q["from_s"] < q["to_s"] <= log.t[-1] for q in worst)
        step = -np.linalg.pinv(part["S"]) @ part["g"]
        xi = coords.values_to_xi(values, free)
        if tol is None:
            cov = np.linalg.pinv(part["S"]) * part["chi2"] / part["dof"]
            q = stretches.rest_step(np.zeros_like(part["S"]), part, cov, 1.0, free, 1.96)
            assert q["T"] < chi2.ppf(0.999, len(free)), q
        else:
            i = [free.index("Fc"), free.index("Bv")]
            left = np.abs(xi + step - xi_true)[i]
            assert np.all(left < tol * np.abs(xi - xi_true)[i]), (left, xi - xi_true)


def test_the_rest_step_leaves_out_segments_far_above_the_noise_unless_too_many():
    """The step of the segments at the noise (their ``S g``) where few are left out; where more
    than ``MAX_LEFT_OUT`` are, the step of all and a failed check that says why."""
    n, free = 2, ("a", "b")
    S_all, g_all = np.eye(n), np.array([10.0, 0.0])  # the stalled segments steer it far
    part = {"S": S_all, "g": g_all, "S_at_noise": np.eye(n), "g_at_noise": np.zeros(n),
            "chi2": 100.0, "dof": 90, "segments": 100, "worst": []}  # fmt: skip
    cov = np.eye(n) * 0.01
    q = stretches.rest_step(np.eye(n), part | {"left_out_of_step": 5}, cov, 1.0, free, 1.96)
    assert q["passed"] and q["T"] == 0.0 and q["left_out_of_step"] == 5
    q = stretches.rest_step(np.eye(n), part | {"left_out_of_step": 6}, cov, 1.0, free, 1.96)
    assert not q["passed"] and q["T"] == pytest.approx(25.0 / 0.01)  # step -g / 2 = (-5, 0)
    q = stretches.rest_step(np.eye(n), part | {"left_out_of_step": 6, "g": np.zeros(n)}, cov,
                            1.0, free, 1.96)  # fmt: skip
    assert not q["passed"] and q["T"] == 0.0
    assert stretches.line(q, 15.0, 600.0).startswith("6 of the 100 segments of the 585 s")


def test_the_closing_lines_say_how_much_of_the_logs_was_fitted():
    from identify.report import value_lines

    rest = {"largest": 0.41, "T": 5.2, "T_limit": 18.5}
    rep = {"parameters": {"Fc": {"value": 13.0, "unit": "N", "ci95": [12.9, 13.1]}},
           "stretches": {"used": True, "stretches": [{}, {}], "fitted_s": 15.0, "logs_s": 600.0,
                         "rest": rest}}  # fmt: skip
    lines = value_lines(rep)
    assert lines[0].startswith("  Fc = 13 N  [12.9, 13.1]")
    assert "fitted on 2 stretches, 15 s of 600 s" in lines[-1] and "at most 0.41" in lines[-1]
    assert len(value_lines({**rep, "stretches": {"used": False}})) == 1


def test_a_rest_too_short_for_a_segment_is_checked_as_empty():
    """Stretches that leave only runs shorter than a segment: no rest segments, a zero step
    that passes, no worst segments, and the adequacy verdict does not trip over it."""
    from identify import core, verdict

    n = 200
    t = np.arange(n) * 1e-3
    log = make_log(t, np.full(n, 0.1), np.full(n, 2e5), np.full(n, 2e5), np.full(n, 5.0),
                   np.full(n, 5.0))  # fmt: skip
    free = core.DEFAULT_FREE
    cfg = core.Config(free=free, Tc=1e-3)
    fit_segs = core.make_segments([log], 50)
    sigmas = np.zeros((0, 3))
    part = stretches.check_rest(np.zeros(len(free)), fit_segs, [], sigmas, 50, Params(), cfg)
    assert part["segments"] == 0 and part["worst"] == [] and not part["g"].any()
    q = stretches.rest_step(np.eye(len(free)), part, np.eye(len(free)), 1.0, free, 1.96)
    assert q["passed"] and q["T"] == 0.0 and q["worst"] == []
    good = {c: {"chi2_per_dof": 1.0, "lag1_autocorrelation": 0.0} for c in ("z", "p1", "p2")}
    v = verdict.adequacy({"a": good}, 1.0, rest=q | {"chi2_per_dof_rest": 5.0})
    assert not v["adequate"] and "the rows left out of the fit" in v["verdict"]


@pytest.mark.slow  # about 2 min: a 14 s rig run and the compilation of a 7-parameter chunk
def test_a_stalled_segment_of_the_rest_is_refitted_longer():
    """On a random rig's PRBS (``bench.random_rig``, seed 5; its own integration at 6 substeps),
    the rest of 13.9..14.3 s checked at the true parameters: the segment at 14.05 s, where the
    piston sticks, breaks away and sticks again within 50 ms, stood far above the noise after
    the usual iterations of its locals (chi^2/dof 125 here, measured) and is at the noise once
    refitted longer (1.1); with the refit switched off the check says so again."""
    from bench import random_rig
    from identify import core, fit, noise
    from pneuleg_jax import Settings

    rng = np.random.default_rng(5)
    rig = random_rig.draw_rig(rng, None)
    log = random_rig.simulate(rig, random_rig.draw_run(rng, rig.p, 14.3, "prbs"), rng)
    piece = stretches.cut(log, stretches.Stretch(0, 13900, 14300))
    free = ("Fs", "Fc", "Bv", "tau_v", "Cd", "u0_1", "u0_2")
    cfg = core.Config(free=free, st=Settings(), Tc=log.Tc)
    assumed = {"z": core.SIGMA_Z, "p1": core.SIGMA_P, "p2": core.SIGMA_P}
    est = noise.estimate(log, assumed)
    sig = np.array([[est[c]["sigma"] for c in noise.CHANNELS]])
    segs = core.make_segments([piece], fit.SEGMENT, sig, pad_to=8)
    w = core.w_of(rig.truth(), free)

    def worst(limit: float) -> float:
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(localfit, "STALLED_CHI2", limit)
            part = stretches.check_rest(w, segs, [piece], sig, fit.SEGMENT, Params(), cfg)
        return part["worst"][0]["chi2_per_dof"]

    assert worst(localfit.STALLED_CHI2) < 2.0
    assert worst(np.inf) > 10.0
