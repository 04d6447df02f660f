"""The one closed loop (:mod:`pneuleg_jax.loop`): against a hand-written Python loop on a toy rig,
and every place that runs on it against the hand-written loop it replaced (kept here as the
oracle, written as it stood before): bit-identical, as the conversions were."""

from __future__ import annotations

import casadi as ca
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from data import generate_logs as gen
from data import sensors
from pneuleg import firmware as ex
from pneuleg_jax import PAPER_GAINS, PAPER_SCENARIO, Gains, Params, Settings, chamber, loop, plant
from pneuleg_jax.constants import P_ATM
from pneuleg_jax.controller import Controller, energy_pd, pd_command
from pneuleg_jax.flow import flow_law
from pneuleg_jax.xp import JNP, casadi_namespace

P, G, SC, ST = Params(), PAPER_GAINS, PAPER_SCENARIO, Settings()


def _same(a, b) -> None:
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        x, y = np.asarray(x), np.asarray(y)
        assert x.shape == y.shape and x.dtype == y.dtype
        np.testing.assert_array_equal(x, y)


# --- the combinator on a toy rig ------------------------------------------------------------
# Rig: y' = 0.9 y + u1 - 0.5 u2, read as (y, 2 y). Controller: u = (k a + prev, b - k), counting
# its samples k and remembering its last a. Sensor: one sample of delay on the first channel,
# plus the period's input x.
TOY_RIG = loop.Rig(init=1.0, period=lambda y, u1, u2: 0.9 * y + u1 - 0.5 * u2,
                   observe=lambda y: (y, 2.0 * y))  # fmt: skip


def _toy_controller():
    def step(c, a, b):
        k, prev = c
        return (k * a + prev, b - k), (k + 1.0, a)

    return Controller(lambda: (0.0, 0.0), step)


def _delay_sensor():
    def read(s, observed, x):
        a, b = observed
        return (s + (0.0 if x is None else x), b), a

    return loop.Sensor(lambda: 0.25, read)


def _by_hand(n, xs=None):
    """The loop's timing written out: sample, answer, hold, advance; the last sample too."""
    y, c, s = TOY_RIG.init, (0.0, 0.0), 0.25
    step, read = _toy_controller().step, _delay_sensor().read
    rows = []
    for i in range(n + 1):
        measured, s_next = read(s, TOY_RIG.observe(y), None if xs is None else xs[i])
        u, c_next = step(c, *measured)
        rows.append((y, *u, *measured))
        if i < n:  # the final sample is answered, but no period follows it
            y, c, s = TOY_RIG.period(y, *u), c_next, s_next
    return np.array(rows), (y, c, s)


@pytest.mark.parametrize("with_xs", [False, True])
def test_run_is_the_loop_written_by_hand(with_xs):
    n = 7
    xs = np.linspace(-0.3, 0.4, n + 1) if with_xs else None
    res = loop.run(TOY_RIG, _toy_controller(), n, sensor=_delay_sensor(),
                   xs=None if xs is None else jnp.asarray(xs),
                   record=lambda y, u, m: jnp.stack([y, *u, *m]))  # fmt: skip
    rows, (y, c, s) = _by_hand(n, xs)
    assert res.rows.shape == (n + 1, 5)  # n periods, n + 1 samples: the last is the final state
    np.testing.assert_allclose(res.rows, rows, rtol=1e-15, atol=0.0)
    ry, (rk, rprev), rs = res.final
    np.testing.assert_allclose([ry, rk, rprev, rs], [y, c[0], c[1], s], rtol=1e-15)
    assert float(rk) == n  # the carry after the last period: the final sample is not carried


def test_the_last_input_reaches_only_the_final_sample():
    n = 5
    xs = jnp.zeros(n + 1)
    a = loop.run(TOY_RIG, _toy_controller(), n, sensor=_delay_sensor(), xs=xs)
    b = loop.run(TOY_RIG, _toy_controller(), n, sensor=_delay_sensor(), xs=xs.at[n].set(10.0))
    _same(jax.tree.map(lambda r: r[:n], a.rows), jax.tree.map(lambda r: r[:n], b.rows))
    assert float(b.rows[2][0][n] - a.rows[2][0][n]) == pytest.approx(10.0)  # delayed channel


def test_default_sensor_and_record():
    res = loop.run(TOY_RIG, _toy_controller(), 3)
    y, u, measured = res.rows
    np.testing.assert_allclose(measured[0], y)  # ideal sensors read the rig exactly
    np.testing.assert_allclose(measured[1], 2.0 * y)
    np.testing.assert_allclose(u[1], 2.0 * y - np.arange(4.0))


def test_checkpoint_changes_nothing_but_memory():
    def final(y0, checkpoint):
        rig = TOY_RIG._replace(init=y0)
        return loop.run(rig, _toy_controller(), 6, checkpoint=checkpoint).final[0]

    assert float(final(1.0, True)) == float(final(1.0, False))
    assert float(jax.grad(final)(1.0, True)) == float(jax.grad(final)(1.0, False))


def test_body_runs_on_plain_numbers_and_symbols():
    # The body makes no JAX call itself: it runs on floats and on CasADi symbols alike.
    f = loop.body(TOY_RIG.period, TOY_RIG.observe, _toy_controller())
    (y, c, s), row = f((1.0, (2.0, 0.5), ()), None)
    assert (y, c) == (0.9 + 2.5 - 0.5 * 0.0, (3.0, 1.0)) and row[1] == (2.5, 0.0)
    sym = ca.SX.sym("y")
    (ys, _, _), _ = f((sym, (2.0, 0.5), ()), None)
    assert float(ca.Function("f", [sym], [ys])(1.0)) == y


# --- every converted place against the loop it replaced --------------------------------------
def _old_cosim(p, sc, spec, n, st, quantise):
    """pneuleg/firmware.py's hand-written co-simulation loop, as it stood before loop.run."""
    init, step = ex.fixed_controller(spec)
    Tc = spec.constants["TC"].value
    qz, qp, qu = spec.q["z"], spec.q["p"], spec.q["u"]
    bz, bp = spec.inputs["z"], spec.inputs["p"]
    law = flow_law(p, st.flow, st.pr_lam)
    zero = jnp.zeros(())
    y0 = plant.initial_state(sc.z0, sc.p10, sc.p20, zero, zero, p)
    q = ex.to_q_input

    def control(y, c):
        z, p1, p2 = y.x.z, plant.gauge(y.x.p1), plant.gauge(y.x.p2)
        zm, p1m, p2m = sensors.quantise(z, p1, p2) if quantise else (z, p1, p2)
        (u1q, u2q), c = step(c, q(zm, qz, *bz), q(p1m, qp, *bp), q(p2m, qp, *bp))
        return (u1q / 2.0**qu, u2q / 2.0**qu), (zm, p1m, p2m), c

    def row(y):
        return (y.x.z, y.x.v, plant.gauge(y.x.p1), plant.gauge(y.x.p2), y.x.xv1, y.x.xv2)

    @jax.jit
    def run(y0, c0):
        def body(carry, _):
            y, c = carry
            (u1, u2), meas, c = control(y, c)
            return (plant.period(y, u1, u2, Tc, p, st, law), c), (*row(y), u1, u2, y.stuck, *meas)

        (y, c), rows = jax.lax.scan(body, (y0, c0), length=n)
        (u1, u2), meas, _ = control(y, c)
        last = (*row(y), u1, u2, y.stuck, *meas)
        return tuple(
            jnp.concatenate([r, jnp.asarray(v)[None]]) for r, v in zip(rows, last, strict=True)
        )

    return run(y0, init())


@pytest.mark.parametrize("quantise", [True, False])
def test_cosimulation_is_the_loop_it_replaced(quantise):
    spec = ex.firmware_spec(P, G, SC, dead_band=ex.sensor_dead_band(P, SC))
    new = ex.cosimulate(P, SC, spec, 120, ST, quantise_sensors=quantise)
    old = _old_cosim(P, SC, spec, 120, ST, quantise)
    _same((*new.traj[1:], new.z_meas, new.p1_meas, new.p2_meas), old)


def _old_truth(p, sc, noise, u_open, active, leak, closed, st):
    """data/generate_logs.py's _run_truth as it stood before loop.run."""
    TC = gen.TC
    ctrl = energy_pd(p, Gains(Tc=TC), sc)
    law = flow_law(p, st.flow, st.pr_lam)
    y0 = plant.initial_state(sc.z0, sc.p10, sc.p20, 0.0, 0.0, p)

    def leaked(p_i, V_i):
        q_out = leak * (p_i - P_ATM)
        return p_i + TC * chamber.pressure_rate(
            p_i, V_i, 0.0, 0.0, q_out, chamber.sqrt_temperature(p_i, p), p
        )

    def body(carry, inp):
        y, c = carry
        nz, uo, on = inp
        zm, p1m, p2m = sensors.quantise(
            y.x.z, plant.gauge(y.x.p1) + nz[0], plant.gauge(y.x.p2) + nz[1]
        )
        if closed:
            (u1, u2), c_next = ctrl.step(c, zm, p1m, p2m)
            u1, u2 = jnp.where(on, u1, p.u0), jnp.where(on, u2, p.u0)
            c = jax.tree_util.tree_map(lambda a, b: jnp.where(on, a, b), c_next, c)
        else:
            u1, u2 = uo[0], uo[1]
        u1, u2 = gen._dac(u1), gen._dac(u2)
        y1 = plant.period(y, u1, u2, TC, p, st, law)
        V1, V2 = chamber.volumes(y1.x.z, p)
        y1 = y1._replace(x=y1.x._replace(p1=leaked(y1.x.p1, V1), p2=leaked(y1.x.p2, V2)))
        row = (zm, p1m, p2m, u1, u2, y.x.z, y.x.v, plant.gauge(y.x.p1), plant.gauge(y.x.p2))
        return (y1, c), row

    return jax.lax.scan(body, (y0, ctrl.init()), (noise, u_open, active))[1]


@pytest.mark.parametrize("closed", [True, False])
def test_log_generator_is_the_loop_it_replaced(closed):
    n = gen.PRE_TRIGGER + 60
    rng = np.random.default_rng(3)
    noise = jnp.asarray(rng.normal(0.0, sensors.PSE520_NOISE_PA, size=(n, 2)))
    u_open = jnp.asarray(P.u0 + rng.uniform(-0.3, 0.3, size=(n, 2)))
    sc, truth, leak = gen.EXPERIMENTS[3].scenario, gen.TRUTH, jnp.asarray(1e-9)
    new = gen._run_truth(truth, sc, noise, u_open, leak, closed, ST)
    active = jnp.arange(n) >= gen.PRE_TRIGGER
    old = jax.jit(_old_truth, static_argnames=("closed", "st"))(
        truth, sc, noise, u_open, active, leak, closed=closed, st=ST
    )
    _same(new, old)


def _old_absolute_energy(p, g, sc, n, st):
    """commands/montecarlo.py's closed_loop_absolute_energy as it stood before loop.run."""
    ctrl = energy_pd(p, g, sc._replace(p1d=sc.p1d + P_ATM, p2d=sc.p2d + P_ATM))
    y0 = plant.initial_state(sc.z0, sc.p10, sc.p20, 0.0, 0.0, p)

    def body(carry, _):
        y, c = carry
        (u1, u2), c = ctrl.step(c, y.x.z, y.x.p1, y.x.p2)
        return (plant.period(y, u1, u2, g.Tc, p, st), c), y.x.z

    (y, _), z = jax.lax.scan(body, (y0, ctrl.init()), length=n)
    return jnp.max(jnp.append(z, y.x.z)), y.x.z, y.x.p1, y.x.p2


def test_absolute_energy_diagnostic_is_the_loop_it_replaced():
    from pneuleg.commands.section3 import closed_loop_absolute_energy

    new = closed_loop_absolute_energy(P, G, SC, 150, ST)
    over, z, p1, p2 = jax.jit(_old_absolute_energy, static_argnames=("n", "st"))(
        P, G, SC, n=150, st=ST
    )
    _same(new["final_error_mm"], (z - SC.zd) * 1e3)
    _same(new["overshoot_mm"], jnp.maximum(over - SC.zd, 0.0) * 1e3)
    _same(new["final_p1_error_MPa"], (plant.gauge(p1) - SC.p1d) * 1e-6)


def _old_smooth_period(carry, wts, p, g, sc, sm, w, xp=JNP):
    """tune/smooth.py's period as it stood before loop.body."""
    from tune import smooth
    from tune.objective import constraint_mm, direction, scales, stage_parts

    x = tuple(carry[:6])
    e1, e2 = smooth.energy_errors(x[0], x[2], x[3], p, g, sc)
    u1raw = pd_command(e1, (e1 - carry[6]) / g.Tc, g.Kp1, g.Kd1, p)
    u2raw = pd_command(e2, (e2 - carry[7]) / g.Tc, g.Kp2, g.Kd2, p)
    u1, u2 = xp.clip(u1raw, 0.0, 10.0), xp.clip(u2raw, 0.0, 10.0)
    for _ in range(sm.n_sub):
        x = smooth._rk4(x, u1, u2, g.Tc / sm.n_sub, p, sm, xp)
    dz, dp = scales(sc)
    parts = stage_parts(x[0], x[2] - P_ATM, x[3] - P_ATM, u1raw, u2raw, sc, w, dz, dp, xp)
    cost = wts[0] * parts[0] + wts[1] * parts[1] + wts[2] * parts[2] + wts[3] * parts[3]
    return (*x, e1, e2), (cost, constraint_mm(x[0], sc, direction(sc)), x[0])


@pytest.mark.parametrize("flow, n_sub", [("iso6358", 1), ("isentropic", 2)])
def test_smoothed_period_is_the_one_it_replaced_on_both_backends(flow, n_sub):
    from tune import smooth
    from tune.objective import Weights

    sm, w = smooth.Smoothing(flow=flow, n_sub=n_sub), Weights()
    g = G._replace(Kp1=0.05, Kd1=2e-4)  # a larger gain: the command leaves 0..10 V
    wts = jnp.ones((80, 4))
    carry0 = tuple(jnp.asarray(v, dtype=float) for v in smooth.initial_carry(P, g, SC))

    def scan(period):
        return jax.jit(
            lambda c0: jax.lax.scan(lambda c, wt: period(c, wt, P, g, SC, sm, w), c0, wts)
        )(carry0)

    _same(scan(smooth.period), scan(_old_smooth_period))
    cx, sym, wt = casadi_namespace(), ca.SX.sym("c", 8), [1.0, 2.0, 3.0, 4.0]
    outs = []
    for period in (smooth.period, _old_smooth_period):
        new, (cost, c, z) = period([sym[i] for i in range(8)], wt, P, g, SC, sm, w, cx)
        f = ca.Function("f", [sym], [ca.vertcat(*new, cost, c, z)])
        outs.append(np.asarray(f(np.asarray(jnp.stack(carry0)))))
    np.testing.assert_array_equal(outs[0], outs[1])


def _old_random_scan(p, nulls, sens, effect, sc, noise, u_open, active, closed):
    """bench/random_rig.py's _scan as it stood before loop.run."""
    from bench.random_rig import SETTINGS, TC, _dead_band

    ctrl = energy_pd(p, Gains(Tc=TC), sc)
    law = flow_law(p, SETTINGS.flow, SETTINGS.pr_lam)
    y0 = plant.initial_state(sc.z0, sc.p10, sc.p20, 0.0, 0.0, p)
    lsb, count, (leak, width, lag) = sens[0], sens[1], effect
    decay = jnp.where(lag > 0, jnp.exp(-TC / jnp.maximum(lag, 1e-9)), 0.0)

    def body(carry, inp):
        y, c, ps = carry
        nz, uo, on = inp
        ps = decay * ps + (1.0 - decay) * jnp.stack([plant.gauge(y.x.p1), plant.gauge(y.x.p2)])
        pm = jnp.round((ps + nz) / lsb) * lsb
        zm = jnp.round(y.x.z / count) * count
        if closed:
            (u1, u2), c_next = ctrl.step(c, zm, pm[0], pm[1])
            u1, u2 = jnp.where(on, u1, p.u0), jnp.where(on, u2, p.u0)
            c = jax.tree_util.tree_map(lambda a, b: jnp.where(on, a, b), c_next, c)
        else:
            u1, u2 = uo[0], uo[1]
        u1 = jnp.round(jnp.clip(u1, 0, 10) * 1e4) * 1e-4
        u2 = jnp.round(jnp.clip(u2, 0, 10) * 1e4) * 1e-4
        e1 = p.u0 + _dead_band(u1 - nulls[0], width)
        e2 = p.u0 + _dead_band(u2 - nulls[1], width)
        y1 = gen.leak_period(plant.period(y, e1, e2, TC, p, SETTINGS, law), p, leak, TC)
        return (y1, c, ps), (zm, pm[0], pm[1], u1, u2)

    ps0 = jnp.stack([jnp.asarray(sc.p10, float), jnp.asarray(sc.p20, float)])
    return jax.lax.scan(body, (y0, ctrl.init(), ps0), (noise, u_open, active))[1]


@pytest.mark.slow  # the benchmark's rig (6 substeps a period) compiled twice: about 45 s
def test_random_rig_is_the_loop_it_replaced():
    from bench import random_rig as rr

    rng = np.random.default_rng(5)
    rig = rr.draw_rig(rng, None)._replace(leak=2e-10, dead_band=0.2, lag=2e-3)  # all effects
    run = rr.draw_run(rng, rig.p, 0.08, "step_pretrigger")
    n = run.n
    noise = jnp.asarray(rng.normal(0.0, rig.sigma_p, size=(n, 2)))
    u_open = jnp.full((n, 2), 5.0)
    args = (rig.p, jnp.array([rig.u0_1, rig.u0_2]), jnp.array([rig.lsb_p, rig.count_z]),
            jnp.array([rig.leak, rig.dead_band, rig.lag]), run.sc, noise, u_open)  # fmt: skip
    new = rr._scan(*args, run.pre, True)
    old = jax.jit(_old_random_scan, static_argnames=("closed",))(
        *args, jnp.arange(n) >= run.pre, closed=True
    )
    _same(new, old)
