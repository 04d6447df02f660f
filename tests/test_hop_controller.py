"""The hop controller and the touchdown switch (pneuleg_jax.hop_controller) on hand-made traces.

The traces are synthetic: a position that rises after the switch turns on and falls from a
chosen sample (the maximum compression), constant pressures, and a switch scripted sample by
sample. Every transition's sample is fixed by the trace, so each assertion names the sample
HOPPING.md's rule gives.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pneuleg_jax import loop
from pneuleg_jax.controller import run_controller
from pneuleg_jax.hop_controller import (
    COMPRESSION,
    FLIGHT,
    THRUST,
    flight_setpoints,
    hop_controller,
    run_hop_controller,
    touchdown_switch,
)
from pneuleg_jax.hop_params import Hop, HopShape
from pneuleg_jax.params import PAPER_GAINS, Gains, Params

P = Params()
G = PAPER_GAINS
HOP = Hop(p2f=Hop().p1f + P.Fc / P.A)
MAXC = HopShape()
DELAY = HopShape(trigger="delay")
N = 260
ON, PEAK, OFF = 60, 75, 140  # switch seen on, last rising sample of z, switch seen off


def trace(on=ON, peak=PEAK, off=OFF, n=N, on2=None):
    """``(z, p1, p2, switch)``: z rises 1 mm a sample from ``on`` to ``peak`` then falls; the
    pressures wander (so the flight law's derivative term is not zero); the switch is on in
    ``[on, off)`` (and from ``on2`` on, if given)."""
    t = np.arange(n)
    z = 0.05 + 1e-3 * np.clip(t - on, 0, peak - on) - 1e-3 * np.clip(t - peak, 0, 40)
    p1 = 0.24e6 + 3e3 * np.sin(t / 7.0)
    p2 = 0.26e6 + 2e3 * np.cos(t / 5.0)
    sw = (t >= on) & (t < off)
    if on2 is not None:
        sw |= t >= on2
    return z, p1, p2, sw


def run(hop=HOP, shape=MAXC, tr=None, whole_periods=True, g=G):
    u1, u2, ph = run_hop_controller(P, g, hop, shape, *(tr or trace()), whole_periods)
    return np.asarray(u1), np.asarray(u2), np.asarray(ph)


def first(mask, start=0):
    return start + int(np.argmax(np.asarray(mask)[start:]))


# --- the state machine's timings --------------------------------------------------------------
def test_max_compression_cycle_timings():
    u1, u2, ph = run()
    assert np.all(ph[:ON] == FLIGHT)
    assert first(ph == COMPRESSION) == ON
    t0 = PEAK + 1  # the first sample with z below the previous one
    assert np.all(ph[ON:t0] == COMPRESSION) and ph[t0] == THRUST
    assert np.all(u1[ON:t0] == P.u0) and np.all(u2[ON:t0] == P.u0)
    n_t = 30  # T_T = 30 ms in 1 ms periods
    np.testing.assert_array_equal(u1[t0 : t0 + n_t], P.u0 + 5.0)
    np.testing.assert_array_equal(u2[t0 : t0 + n_t], P.u0 - 5.0)
    np.testing.assert_array_equal(u1[t0 + n_t : OFF], P.u0)
    assert np.all(ph[t0:OFF] == THRUST) and np.all(ph[OFF:] == FLIGHT)
    assert not np.any(u1[OFF:] == P.u0 + 5.0)


def test_a_T_scales_the_thrust():
    u1, u2, _ = run(HOP._replace(a_T=0.4))
    t0 = PEAK + 1
    np.testing.assert_allclose(u1[t0 : t0 + 30], P.u0 + 2.0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(u2[t0 : t0 + 30], P.u0 - 2.0, rtol=0, atol=1e-12)


def test_minimum_flight_time():
    """The switch on at sample 8 of flight (< 20 ms) is ignored until the 20th sample; after a
    hop, a switch back on 5 samples into the new flight waits the same 20 samples."""
    _, _, ph = run(tr=trace(on=8, peak=40, off=110, on2=115))
    assert first(ph == COMPRESSION) == 20
    assert first(ph == FLIGHT, 21) == 110
    assert first(ph == COMPRESSION, 110) == 130
    _, _, ph = run(HOP._replace(t_flight_min=0.005), tr=trace(on=8, peak=40))
    assert first(ph == COMPRESSION) == 8


def test_minimum_thrust_time():
    """The switch off 2 samples after THRUST began: FLIGHT waits until 5 ms after."""
    t0 = PEAK + 1
    _, _, ph = run(tr=trace(off=t0 + 2))
    assert ph[t0] == THRUST and first(ph == FLIGHT, t0) == t0 + 5
    _, _, ph = run(HOP._replace(t_thrust_min=0.012), tr=trace(off=t0 + 2))
    assert first(ph == FLIGHT, t0) == t0 + 12


def test_switch_lost_in_compression_returns_to_flight():
    _, _, ph = run(tr=trace(peak=100, off=70))
    assert np.all(ph[ON:70] == COMPRESSION) and np.all(ph[70:] == FLIGHT)


@pytest.mark.parametrize("t_d, start", [(0.0, ON), (0.007, ON + 7), (0.0214, ON + 21)])
def test_delay_trigger(t_d, start):
    """THRUST ``t_d`` after the switch (whole periods: 21.4 ms -> 21), whatever z does."""
    u1, _, ph = run(HOP._replace(t_d=t_d), DELAY)
    assert first(ph == THRUST) == start
    assert np.all(ph[ON:start] == COMPRESSION)
    np.testing.assert_array_equal(u1[start : start + 30], P.u0 + 5.0)
    assert u1[start + 30] == P.u0


def test_flight_law_is_the_energy_pd_at_the_flight_set_points_and_restarts():
    """The first flight's commands are the energy-PD's at (z_f, p1f, p2f); the second flight's
    are a fresh energy-PD (no derivative from before the stance) on the second flight's samples."""
    z, p1, p2, sw = tr = trace()
    u1, u2, _ = run(tr=tr)
    sc = flight_setpoints(P, HOP)
    r1, r2 = run_controller(P, G, sc, z[:ON], p1[:ON], p2[:ON])
    np.testing.assert_allclose(u1[:ON], r1, rtol=0, atol=1e-12)
    np.testing.assert_allclose(u2[:ON], r2, rtol=0, atol=1e-12)
    s1, s2 = run_controller(P, G, sc, z[OFF:], p1[OFF:], p2[OFF:])
    np.testing.assert_allclose(u1[OFF:], s1, rtol=0, atol=1e-12)
    np.testing.assert_allclose(u2[OFF:], s2, rtol=0, atol=1e-12)
    # the derivative term would have been there: a run through that never left FLIGHT differs
    t1, _ = run_controller(P, G, sc, z, p1, p2)
    assert abs(float(t1[OFF]) - u1[OFF]) > 1e-3


def test_p2f_nan_is_the_flight_equilibrium():
    a = run(Hop())
    b = run(HOP)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])


def test_unknown_trigger_is_refused():
    with pytest.raises(ValueError, match="trigger"):
        hop_controller(P, G, HOP, HopShape(trigger="soon"))


# --- whole periods and the continuous thrust --------------------------------------------------
@pytest.mark.parametrize("shape", [MAXC, DELAY])
@pytest.mark.parametrize("T_T, t_d", [(0.030, 0.0), (0.012, 0.004), (0.017, 0.009)])
def test_continuous_equals_whole_periods_on_whole_periods(shape, T_T, t_d):
    hop = HOP._replace(T_T=T_T, t_d=t_d)
    for a, b in zip(run(hop, shape, whole_periods=False), run(hop, shape), strict=True):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("shape", [MAXC, DELAY])
def test_continuous_thrust_keeps_the_spool_input_integral(shape):
    """T_T = 30.4 ms, t_d = 3.3 ms: sum of (u1 - u0) T_c is 5 a_T T_T exactly, the start and the
    end periods carrying fractions; the whole-period version rounds to 30 periods."""
    hop = HOP._replace(T_T=0.0304, t_d=0.0033, a_T=0.8)
    u1, _, _ = run(hop, shape, whole_periods=False)
    dev = (u1 - P.u0)[ON:OFF]
    np.testing.assert_allclose(dev.sum() * G.Tc, 4.0 * 0.0304, rtol=1e-12)
    partial = dev[(dev > 1e-9) & (dev < 4.0 - 1e-9)]
    assert partial.size == (1 if shape == MAXC else 2)
    w1, _, _ = run(hop, shape)
    np.testing.assert_allclose((w1 - P.u0)[ON:OFF].sum() * G.Tc, 4.0 * 0.030, rtol=1e-12)


def _sum_u1(shape, tr):
    def f(T_T, t_d):
        hop = HOP._replace(T_T=T_T, t_d=t_d)
        return run_hop_controller(P, G, hop, shape, *tr, False)[0].sum()

    return f


@pytest.mark.parametrize("shape", [MAXC, DELAY])
@pytest.mark.parametrize("T_T", [0.0304, 0.030])
def test_gradient_in_T_T_is_finite_and_nonzero(shape, T_T):
    """d(sum u1)/dT_T = 5 a_T / T_c inside a period; at a whole number of periods (where the
    window's end meets a period boundary) it is still finite and nonzero."""
    f = _sum_u1(shape, tuple(jnp.asarray(a) for a in trace()))
    d_T, d_d = jax.jit(jax.grad(f, argnums=(0, 1)))(T_T, 0.0033)
    assert np.isfinite(d_T) and d_T != 0.0
    if T_T == 0.0304:
        np.testing.assert_allclose(d_T, 5.0 / G.Tc, rtol=1e-9)
        h = 1e-5
        cd = (f(T_T + h, 0.0033) - f(T_T - h, 0.0033)) / (2 * h)
        np.testing.assert_allclose(d_T, cd, rtol=1e-6)
    # the start: continuous in t_d for the delay trigger (sum unchanged while the window fits:
    # the start moves as the end does), none for max_compression
    assert d_d == 0.0


def test_gradient_in_t_d_moves_the_window():
    """Delay trigger: d(sum of u1 over the window's first half)/dt_d = -5 a_T / T_c."""
    tr = tuple(jnp.asarray(a) for a in trace())

    def f(t_d):
        hop = HOP._replace(t_d=t_d)
        u1 = run_hop_controller(P, G, hop, DELAY, *tr, False)[0]
        return u1[: ON + 15].sum()

    np.testing.assert_allclose(jax.grad(f)(0.0033), -5.0 / G.Tc, rtol=1e-9)


def test_vmap_over_hops_and_gains():
    tr = trace()
    hops = jax.tree.map(lambda a: jnp.full((3,), a), HOP)._replace(a_T=jnp.array([0.2, 0.5, 1.0]))
    u1, _, ph = jax.vmap(lambda h: run_hop_controller(P, G, h, MAXC, *tr, True))(hops)
    t0 = PEAK + 1
    np.testing.assert_allclose(u1[:, t0], P.u0 + 5.0 * np.array([0.2, 0.5, 1.0]), atol=1e-12)
    assert np.all(ph[:, t0] == THRUST)
    g2 = Gains(Kp1=0.1, Kp2=0.02, Kd1=2e-4, Kd2=0.0, Tc=1e-3)
    a = run(g=g2)
    b = run_controller(P, g2, flight_setpoints(P, HOP), *tr[:3])
    np.testing.assert_allclose(a[0][:ON], np.asarray(b[0])[:ON], atol=1e-12)


# --- the switch -------------------------------------------------------------------------------
def _read_switch(h_f, n_d, hop=HOP):
    sensor = touchdown_switch(hop, HopShape(n_d=n_d))

    def body(s, h):
        (_, _, _, seen), s = sensor.read(s, (0.05, 0.0, 0.0, h), None)
        return s, (seen, s.on)

    _, (seen, on) = jax.lax.scan(body, sensor.init(), jnp.asarray(h_f))
    return np.asarray(seen), np.asarray(on)


def test_switch_hysteresis():
    """Down through h_on = 2 mm (on at 2.0 mm, not at 2.1), up through the band (still on at
    2.7 mm), off above 2.8 mm; a dip into the band from above does not turn it on."""
    h = np.array([5.0, 2.1, 2.0, 1.0, 0.0, 1.5, 2.5, 2.7, 2.79, 2.81, 2.5, 2.1, 1.99]) * 1e-3
    want = [0, 0, 1, 1, 1, 1, 1, 1, 1, 0, 0, 0, 1]
    _, on = _read_switch(h, 0)
    np.testing.assert_array_equal(on, np.array(want, bool))


@pytest.mark.parametrize("n_d", [0, 1, 3])
def test_switch_delay(n_d):
    h = np.where((np.arange(30) >= 10) & (np.arange(30) < 20), 0.0, 0.01)
    seen, on = _read_switch(h, n_d)
    np.testing.assert_array_equal(on, h == 0.0)
    np.testing.assert_array_equal(seen[n_d:], on[: on.size - n_d])
    assert not np.any(seen[:n_d])


def test_switch_and_controller_in_the_loop_jit_vmap_grad():
    """A scripted rig (a falling foot, z rising then falling after touchdown) through
    ``loop.run`` with the switch as the sensor: the thrust starts n_d samples after the foot
    crosses h_on plus the compression; grad in T_T through it is 5 a_T / T_c."""
    Tc = G.Tc

    def rig_for():
        def observe(y):
            t = y[0]
            h = 0.05 - 0.5 * 9.81 * t**2
            z = 0.05 + jnp.maximum(0.0, 0.015 - jnp.abs(t - 0.115))
            return (z, 0.25e6, 0.26e6, jnp.where(t > 0.2, 0.05, h))

        return loop.Rig(jnp.zeros((2,)), lambda y, u1, u2: y + jnp.stack([Tc, u1 * Tc]), observe)

    def total(T_T, a_T):
        hop = HOP._replace(T_T=T_T, a_T=a_T)
        out = loop.run(rig_for(), hop_controller(P, G, hop, MAXC), 260,
                       sensor=touchdown_switch(hop, MAXC))  # fmt: skip
        return out.final[0][1], out.final[1].phase

    value, phase = jax.jit(total)(0.0304, 1.0)
    assert int(phase) == FLIGHT
    d = jax.jit(jax.grad(lambda T: total(T, 1.0)[0]))(0.0304)
    np.testing.assert_allclose(d, 5.0, rtol=1e-9)
    vals = jax.vmap(lambda a: total(0.0304, a)[0])(jnp.array([0.5, 1.0]))
    assert vals[1] > vals[0]
    # the integral of the thrust's deviation is exactly 5 a_T T_T [V s]
    np.testing.assert_allclose(vals[1] - vals[0], 5.0 * 0.5 * 0.0304, rtol=1e-9)
