"""Tests of ``tune/``: the solver, the smoothed plant on both backends, the bound, the CLI."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pneuleg.cli import main
from pneuleg_jax import PAPER_GAINS, PAPER_SCENARIO, Params, Scenario, Settings
from pneuleg_jax import plant as exact_plant
from pneuleg_jax.constants import P_ATM
from pneuleg_jax.flow import flow_law
from pneuleg_jax.xp import JNP
from tune import bound, crosscheck, optimize, smooth, tuner
from tune.objective import Weights

P = Params()
SM = smooth.Smoothing()


def random_states(rng: np.random.Generator, n: int) -> np.ndarray:
    """Random sliding states inside the stroke: z, v, p1, p2 (absolute), xv1, xv2."""
    return np.column_stack(
        [
            rng.uniform(0.01, 0.24, n),
            rng.uniform(-0.3, 0.3, n),
            rng.uniform(0.6e5, 6.5e5, n),
            rng.uniform(0.6e5, 6.5e5, n),
            rng.uniform(-4e-3, 4e-3, n),
            rng.uniform(-4e-3, 4e-3, n),
        ]
    )


def test_rhs_jax_and_casadi_agree_with_derivatives():
    f_ca = crosscheck.casadi_rhs(P, SM)
    import casadi as ca

    xs, us = ca.SX.sym("x", 6), ca.SX.sym("u", 2)
    jac_ca = ca.Function("J", [xs, us], [ca.jacobian(f_ca(xs, us), ca.vertcat(xs, us))])

    def f_jax(xu):
        return jnp.stack(smooth.rhs(tuple(xu[:6]), xu[6], xu[7], P, SM, JNP))

    jac_jax = jax.jit(jax.jacfwd(f_jax))
    rng = np.random.default_rng(4)
    states = random_states(rng, 40)
    us_ = rng.uniform(0.0, 10.0, (40, 2))
    for x, u in zip(states, us_, strict=True):
        xu = np.concatenate([x, u])
        val_ca = np.asarray(f_ca(x, u)).ravel()
        val_jx = np.asarray(f_jax(jnp.asarray(xu)))
        np.testing.assert_allclose(val_jx, val_ca, rtol=1e-11, atol=1e-9)
        J_ca = np.asarray(jac_ca(x, u))
        J_jx = np.asarray(jac_jax(jnp.asarray(xu)))
        scale = np.maximum(np.abs(J_ca), 1e-6 * np.max(np.abs(J_ca), axis=1, keepdims=True))
        assert np.max(np.abs(J_jx - J_ca) / scale) < 1e-8


@pytest.mark.parametrize("flow", ["iso6358", "isentropic"])
def test_smoothed_rhs_is_the_exact_model_but_for_friction(flow):
    """Chambers and valves of the smoothed plant are the exact model's, in the flow form it is
    given; only F_f differs."""
    sm_ = SM._replace(flow=flow)
    law = flow_law(P, flow, sm_.pr_lam)
    rng = np.random.default_rng(7)
    for x in random_states(rng, 30):
        u = rng.uniform(0.0, 10.0, 2)
        d = np.sign(x[1])
        ex = exact_plant.rhs(
            exact_plant.Continuous(*map(jnp.asarray, x)),
            jnp.asarray(False),
            jnp.asarray(d),
            u[0],
            u[1],
            P,
            law,
            Settings(flow=flow),
        )
        sm = smooth.rhs(tuple(x), u[0], u[1], P, sm_, JNP)
        for i in (0, 2, 3, 4, 5):
            np.testing.assert_allclose(float(sm[i]), float(ex[i]), rtol=1e-12, atol=1e-12)
        friction_gap = P.Fc * (d - np.tanh(x[1] / SM.v_eps)) / P.m
        np.testing.assert_allclose(float(sm[1]) - float(ex[1]), friction_gap, atol=1e-9)


def test_cross_check_runs_the_exact_models_flow_form_and_substeps(monkeypatch):
    """``tune --flow isentropic`` is cross-checked on an isentropic smoothed plant with the
    exact model's substeps and laminar limit (the smoothing the problem is built with)."""
    from tune import crosscheck_run

    seen = []

    class Built(Exception):
        pass

    def build(p, sc, n, sm, *args, **kw):
        seen.append(sm)
        raise Built

    monkeypatch.setattr(crosscheck, "build_casadi", build)
    st = Settings(flow="isentropic", n_sub=3, pr_lam=0.99)
    with pytest.raises(Built):
        crosscheck_run.run(P, PAPER_GAINS, PAPER_SCENARIO, 10, st, Weights(), shared=True)
    assert (seen[0].flow, seen[0].n_sub, seen[0].pr_lam) == ("isentropic", 3, 0.99)
    assert seen[0][:2] == SM[:2]  # the friction and stop smoothing keep their defaults


def test_smoothed_rollouts_agree_between_backends():
    """The whole smoothed problem (objective and constraint rows) on both backends."""
    n, w = 30, Weights()
    x0 = optimize.from_gains(PAPER_GAINS, shared=False)
    prob = crosscheck.build_casadi(P, PAPER_SCENARIO, n, SM, w, False, 1e-3, x0, w_reg=0.0)
    fc = jax.jit(crosscheck.jax_problem(P, PAPER_SCENARIO, n, SM, w, False, 1e-3))
    rng = np.random.default_rng(1)
    for x in x0 + rng.normal(0.0, 0.3, (3, 6)):
        J_ca, c_ca = prob.fg(x)
        J_jx, c_jx = fc(jnp.asarray(x))
        np.testing.assert_allclose(float(J_jx), float(J_ca), rtol=1e-10)
        np.testing.assert_allclose(np.asarray(c_jx), np.asarray(c_ca).ravel(), atol=1e-10)


def test_augmented_lagrangian_ends_feasible_at_the_known_optimum():
    # min (x0 - 3)^2 + 10 (x1 - 2)^2  s.t.  x0 + x1 <= 1: optimum x0 = -7/11, x1 = 18/11.
    def fc(x):
        return (x[0] - 3.0) ** 2 + 10.0 * (x[1] - 2.0) ** 2, jnp.stack([x[0] + x[1] - 1.0])

    res = optimize.solve(fc, np.zeros(2), n_outer=10)
    assert res.feasible and res.c_max <= 0.0
    np.testing.assert_allclose(res.x, [-7 / 11, 18 / 11], atol=1e-3)


def test_gain_scaling_round_trips():
    g = PAPER_GAINS._replace(Kp2=0.07, Kd1=2e-4, dE1=0.3, dE2=-1.2)
    back = optimize.to_gains(optimize.from_gains(g, False), False, g.Tc, exp=np.exp)
    np.testing.assert_allclose(np.array(back), np.array(g), rtol=1e-12)
    with pytest.raises(ValueError, match="must be > 0"):
        optimize.from_gains(g._replace(Kd2=0.0), False)


def test_tail_mean_is_the_mean_of_the_worst():
    v = jnp.arange(10.0)
    assert float(tuner.tail_mean(v, 0.8)) == pytest.approx(8.5)
    assert float(tuner.tail_mean(v, 0.0)) == pytest.approx(4.5)


def test_samples_stay_in_the_box():
    s = tuner.sample_params(P, 200, 0.2, jax.random.PRNGKey(3))
    for f in tuner.ROBUST_FIELDS:
        v = np.asarray(getattr(s, f)) / getattr(P, f)
        assert v.min() >= 0.8 and v.max() <= 1.2 and v.std() > 0.05
    assert np.all(np.asarray(s.m) == P.m)


def test_stiffness_is_the_adiabatic_force_slope():
    sc = PAPER_SCENARIO

    def force(z):  # closed chambers compressed adiabatically from the set point at z_d
        V1d, V2d = P.A * (P.s - sc.zd + P.z10), P.A * (sc.zd + P.z20)
        V1, V2 = P.A * (P.s - z + P.z10), P.A * (z + P.z20)
        p1 = (sc.p1d + P_ATM) * (V1d / V1) ** P.k
        p2 = (sc.p2d + P_ATM) * (V2d / V2) ** P.k
        return (p2 - p1) * P.A - P.m * P.g

    h = 1e-7
    slope = -(force(sc.zd + h) - force(sc.zd - h)) / (2 * h)
    assert bound.pneumatic_stiffness(P, sc) == pytest.approx(slope, rel=1e-6)
    b = bound.worst_case_error_bound(P, sc, 0.2)
    assert b["bound_mm"] == pytest.approx(2 * 0.2 * P.Fc / slope * 1e3, rel=1e-6)


def write(tmp_path, name, obj):
    path = tmp_path / name
    path.write_text(json.dumps(obj))
    return str(path)


@pytest.mark.parametrize(
    ("scenario", "params", "message"),
    [
        ({"zd": 0.3}, {}, "zd"),
        ({"zd": 0.0}, {}, "outside the stroke"),
        ({}, {"ps": 0.25e6}, "above the supply pressure"),
    ],
)
def test_infeasible_requests_are_refused_up_front(tmp_path, capsys, scenario, params, message):
    args = ["tune", "--out", str(tmp_path / "out"), "--no-casadi", "--cache-dir", ""]
    args += ["--scenario", write(tmp_path, "sc.json", scenario)]
    args += ["--params", write(tmp_path, "p.json", params)]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "out" / "gains.json").exists()


def test_bad_robust_options_are_refused(tmp_path, capsys):
    assert main(["tune", "--robust", "1", "--out", str(tmp_path)]) == 2
    assert "--robust 1" in capsys.readouterr().err
    assert main(["tune", "--robust", "8", "--spread", "1.5", "--out", str(tmp_path)]) == 2


def test_a_solve_that_ends_infeasible_writes_no_gains(tmp_path, capsys, monkeypatch):
    def infeasible(fc, x0, **kw):  # a solver that never found a feasible point
        return optimize.Result(np.asarray(x0), 1.0, 0.1, False, 1, 1, 1, 0.0, [(1.0, 0.1, 1.0)])

    monkeypatch.setattr(optimize, "solve", infeasible)
    out = tmp_path / "out"
    args = ["tune", "--shared", "--no-casadi", "--t-final", "0.2", "--cache-dir", ""]
    args += ["--out", str(out)]
    assert main(args) == 3
    assert "infeasible" in capsys.readouterr().err
    assert not (out / "gains.json").exists()


@pytest.mark.slow  # one gradient compile of the exact rollout: ~1-2 min quiet, 11 min under load
def test_tune_beats_the_paper_without_overshoot(tmp_path):
    """Nominal, shared gains, a short horizon (the move and its end): the tuned gains have a
    lower objective than the paper's, no overshoot on the exact model, settle no later."""
    out = tmp_path / "out"
    args = ["tune", "--shared", "--no-casadi", "--t-final", "0.2", "--rounds", "3"]
    args += ["--cache-dir", ""]
    assert main([*args, "--out", str(out)]) == 0
    gains = json.loads((out / "gains.json").read_text())
    assert sorted(gains) == sorted(["Kp1", "Kp2", "Kd1", "Kd2", "dE1", "dE2", "Tc"])
    assert all(isinstance(v, float) for v in gains.values())
    assert gains["Kp1"] == gains["Kp2"] and gains["Kd1"] == gains["Kd2"]
    rep = json.loads((out / "tuning.json").read_text())
    tuned, paper = rep["tuned"], rep["paper_gains"]
    assert tuned["objective"] < paper["objective"]
    assert tuned["feasible"] and tuned["summary"]["overshoot_mm"] == 0.0
    assert tuned["max_excursion_past_zd_mm"] < 0.0
    assert tuned["summary"]["settling_time_s"] <= paper["summary"]["settling_time_s"]
    assert tuned["solver"]["iterations"] > 0 and tuned["solver"]["wall_s"] > 0
    assert (out / "response.png").stat().st_size > 10_000


def test_corner_samples_cover_the_box():
    s = tuner.sample_params(P, 20, 0.2, jax.random.PRNGKey(5), corners=True)
    rel = np.column_stack([np.asarray(getattr(s, f)) / getattr(P, f) for f in tuner.ROBUST_FIELDS])
    corners = {tuple(r) for r in np.round(rel[:16], 12)}
    assert len(corners) == 16 and corners <= {
        tuple(c) for c in np.array(np.meshgrid(*[[0.8, 1.2]] * 4)).reshape(4, -1).T
    }
    assert np.all((rel[16:] > 0.8) & (rel[16:] < 1.2))
    few = tuner.sample_params(P, 4, 0.2, jax.random.PRNGKey(5), corners=True)
    assert np.asarray(few.Fc).shape == (4,)


def test_batched_settings_change_only_the_derivative_path():
    """The vmapped search runs with ad="native": same rollout values as the default."""
    st = tuner.batched_settings(Settings())
    assert st.ad == "native" and st.checkpoint and st.n_sub == Settings().n_sub
    from pneuleg_jax import closed_loop

    a = closed_loop(P, PAPER_GAINS, PAPER_SCENARIO, 40, Settings())
    b = closed_loop(P, PAPER_GAINS, PAPER_SCENARIO, 40, st)
    np.testing.assert_array_equal(np.asarray(a.z), np.asarray(b.z))


def test_bound_comparison_ratios():
    limits = bound.worst_case_error_bound(P, PAPER_SCENARIO, 0.2)
    assert limits["bound_energy_stiffness_mm"] > limits["bound_mm"]  # K_E < K
    chk = {"worst_abs_final_error_mm": limits["bound_mm"], "worst_abs_final_p_error_MPa": 1e-3}
    cmp_ = bound.compare(limits, chk, chk)
    assert cmp_["fresh"]["ratio_to_bound"] == pytest.approx(1.0)
    assert cmp_["samples"]["ratio_to_bound_energy_stiffness"] < 1.0


@pytest.mark.slow  # two smoothed-problem solves, 400 periods: ~45 s each on one core
@pytest.mark.parametrize("shared", [True, False])
def test_ipopt_and_optax_agree_on_the_smoothed_problem(shared):
    """The cross-check's acceptance on the command's horizon (0.4 s): 1 % in objective, 5 % in
    every gain, from the same start. Not a shorter horizon: at 120 periods the move has not
    ended, the constraint binds only in the last period, and the problem has a flat valley of
    optima (separate gains: objectives within 2e-4, gains up to 22 % apart)."""
    from tune import crosscheck_run

    st = Settings()
    rep = crosscheck_run.run(P, PAPER_GAINS, PAPER_SCENARIO, 400, st, Weights(), shared=shared)
    assert not rep["cross_started"]  # the first pass agrees: no restart needed
    assert rep["ipopt"]["status"] == "Solve_Succeeded"
    assert rep["relative_difference"]["objective"] <= crosscheck_run.OBJECTIVE_TOL
    assert max(rep["relative_difference"]["gains"].values()) <= crosscheck_run.GAIN_TOL
    assert rep["agree_within_1pct_objective_5pct_gains"]


@pytest.mark.slow  # one vmapped gradient compile: ~1-2 min quiet
def test_robust_tuning_has_no_overshoot_in_any_sample(tmp_path):
    out = tmp_path / "out"
    args = ["tune", "--robust", "16", "--spread", "0.2", "--shared", "--no-casadi"]
    args += ["--t-final", "0.2", "--rounds", "3", "--cache-dir", "", "--out", str(out)]
    assert main(args) == 0
    rep = json.loads((out / "tuning.json").read_text())["robust"]
    assert rep["corners_in_samples"] and rep["tuned_on_samples"]["n_any_excursion"] == 0
    assert rep["tuned_on_fresh"]["N"] == 1000
    assert rep["paper_on_samples"]["n_overshoot"] > 0  # the problem is not trivial
    assert set(rep["versus_bound"]) == {"samples", "fresh"}


def test_demo_section_tunes_the_identified_plant(tmp_path, monkeypatch):
    """The demo's tuning reads ``context["params"]`` (the identification's plant), tunes it
    nominally and robustly, evaluates every gain set on it, recommends the robust gains and
    keeps the nominal ones beside them (the solves stubbed: wiring only)."""
    from pneuleg.commands import tune as tune_cli

    identified = P._replace(Fc=13.0, ps=0.5e6)
    nominal = PAPER_GAINS._replace(Kp1=0.06, Kp2=0.06, dE1=0.03)
    robust = PAPER_GAINS._replace(Kp1=0.05, Kp2=0.05, dE1=0.15)
    seen = []
    ok = optimize.Result(np.zeros(4), 0.5, -1e-3, True, 7, 9, 2, 0.1, [])

    def fake_tune(p, g0, sc, n, st, w, shared, *a, **kw):
        seen.append(("tune", p))
        return nominal, ok

    def fake_robust(p, g0, sc, n, st, w, shared, N, spread, *a, **kw):
        seen.append(("robust", p))
        assert N == tune_cli.DEMO_ROBUST_N and spread == 0.2
        return robust, ok, None, None

    def fake_check(p, g, sc, n, st, samples):
        seen.append(("check", p))
        bad = 0 if g is robust else 5
        return {"n_any_excursion": bad, "max_overshoot_mm": 0.1 * bad,
                "worst_abs_final_error_mm": 0.47}  # fmt: skip

    def fake_evaluate(p, g, sc, n, st, w):
        seen.append(("evaluate", p))
        s = {"overshoot_mm": 0.0, "final_error_mm": -1e-3, "final_p1_error_MPa": 1e-5}
        s |= {"final_p2_error_MPa": -1e-5, "settling_time_s": 0.07 if g is nominal else 0.116}
        return {"objective": 0.5 if g is nominal else 1.27, "feasible": True, "summary": s}

    monkeypatch.setattr(tune_cli.api, "tune_nominal", fake_tune)
    monkeypatch.setattr(tune_cli.api, "tune_robust", fake_robust)
    monkeypatch.setattr(tune_cli.api, "robust_check", fake_check)
    monkeypatch.setattr(tune_cli.api, "evaluate", fake_evaluate)
    monkeypatch.setattr(tune_cli, "figure", lambda *a, **k: None)
    context = {"params": identified}
    md = tune_cli.demo_section(tmp_path, context)
    assert seen and all(p is identified for _, p in seen)
    assert context["gains"] is robust and context["nominal_gains"] is nominal
    assert "identified plant" in md and "tuned, robust (**recommended**)" in md
    assert "| Kp [V/J] | 0.0458 | 0.06 | 0.05 |" in md
    assert "| settling time [s] (nominal plant) | 0.116 | 0.07 | 0.116 |" in md
    assert "| tuning plants past z_d (of 32) | 5 | 5 | 0 |" in md
    rec = json.loads((tmp_path / "gains.json").read_text())
    assert rec["Kp1"] == 0.05 and rec["plant"]["params"]["Fc"] == 13.0
    assert json.loads((tmp_path / "nominal_gains.json").read_text())["Kp1"] == 0.06
    starts = json.loads((tmp_path / "demo_tuning.json").read_text())["nominal"]["starts"]
    assert [s["start"] for s in starts] == ["given gains", "given gains, Kp and Kd doubled"]
    assert "default plant" in tune_cli.demo_section(tmp_path, {})


# Two identifications of the bundled logs, the logs given in opposite orders (they differ by at
# most 7.3e-7 relative): out/identify/params.json of `pneuleg demo` and of `pneuleg identify`
# with the logs reversed.
IDENTIFIED_A = {
    "Fs": 15.959900169034764,
    "Fc": 12.948593714985654,
    "Bv": 139.93777928119005,
    "tau_v": 0.005521501494234638,
    "Cd": 0.5197860228693866,
}
IDENTIFIED_B = {
    "Fs": 15.95988846978314,
    "Fc": 12.948592504361343,
    "Bv": 139.93775819180203,
    "tau_v": 0.005521500259981495,
    "Cd": 0.5197860312340089,
}


@pytest.mark.slow  # two nominal tunings per plant on the exact model: ~3 min on two cores
def test_tuning_is_continuous_in_the_plant():
    """Two plants 7e-7 apart tune to gains within 1 % of each other (dE: within 1 % of the set
    point energies): the kept optimum does not jump between local optima. (From the paper's
    gains alone they had tuned to Kp 0.09586 and 0.09476; measured with both starts: 0.109595
    and 0.109599.)"""
    from pneuleg_jax.controller import setpoint_energies
    from tune import api

    plants = [P._replace(**IDENTIFIED_A), P._replace(**IDENTIFIED_B)]
    tuned = [
        api.tune_nominal_starts(p, PAPER_GAINS, Scenario(), 400, Settings(), Weights(), True)
        for p in plants
    ]
    (ga, _, ra), (gb, _, rb) = tuned
    for name in ("Kp1", "Kd1"):
        va, vb = getattr(ga, name), getattr(gb, name)
        assert abs(va - vb) <= 0.01 * max(abs(va), abs(vb)), (name, va, vb)
    E1d, E2d = (float(v) for v in setpoint_energies(plants[0], PAPER_GAINS, Scenario()))
    assert abs(ga.dE1 - gb.dE1) <= 0.01 * E1d and abs(ga.dE2 - gb.dE2) <= 0.01 * E2d
    assert len(ra["starts"]) == len(rb["starts"]) == 2
