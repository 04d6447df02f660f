"""Physical invariants of the plant that a wrong equation would break."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import as_np, run_hard_case

import pneuleg_jax as pj
from pneuleg_jax import chamber, flow, mechanics, plant, valve
from pneuleg_jax.constants import P_ATM

P = pj.Params()
ST = pj.Settings()
LAW = flow.flow_law(P, ST.flow, ST.pr_lam)


def _hold(u1, u2, n, z0, p10, p20, xv=None, p=P):
    u1 = jnp.full(n + 1, u1)
    u2 = jnp.full(n + 1, u2)
    xv10 = xv20 = None if xv is None else xv
    return as_np(pj.open_loop(p, u1, u2, 1e-3, z0, p10, p20, ST, xv10, xv20))


def test_null_valves_and_stuck_piston_hold_pressure():
    """Both valves at null (spools at 0, ports closed) and |F_app| < F_s: nothing moves."""
    a = _hold(P.u0, P.u0, 500, 0.1, 0.25e6, 0.26e6)
    assert a["stuck"].all()
    assert np.all(a["z"] == 0.1)
    assert np.all(a["p1"] == 0.25e6) and np.all(a["p2"] == 0.26e6)


def test_closed_chambers_follow_adiabat():
    """Ports closed, the piston pushed up by a pressure difference: each chamber's p V^k stays
    constant (no flow, adiabatic) while it moves, bounces against its own gas and comes to rest."""
    a = _hold(P.u0, P.u0, 300, 0.1, 0.1e6, 0.3e6)
    assert np.ptp(a["z"]) > 0.01  # it really moved
    V1, V2 = chamber.volumes(a["z"], P)
    for p_g, V in ((a["p1"], V1), (a["p2"], V2)):
        invariant = (p_g + P_ATM) * np.asarray(V) ** P.k
        np.testing.assert_allclose(invariant, invariant[0], rtol=1e-6)


def _chamber_mass(p_abs, V):
    T = P.Ts * (p_abs / (P.ps + P_ATM)) ** ((P.k - 1) / P.k)  # eq. 5
    return p_abs * V / (P.R * T)


@pytest.mark.parametrize("x_v", [-2e-3, -0.3e-3])
def test_exhaust_mass_flow_equals_change_of_gas_mass(x_v):
    """With the port open to the atmosphere and the piston moving, the outflow equals
    -d(pV/(RT))/dt, T from eq. 5. (For inflow eq. 5's temperature makes the mass balance
    d(pV/(RT))/dt = q_in T_s/T_i: the paper's closure, kept as MODEL.md states it.)"""
    x = plant.Continuous(*map(jnp.asarray, (0.1, 0.05, 3.5e5, 4.2e5, x_v, x_v)))
    f = plant.rhs(x, jnp.asarray(False), jnp.asarray(1.0), 5.0, 5.0, P, LAW, ST)
    for p_key, side in (("p1", 0), ("p2", 1)):

        def mass(xx, p_key=p_key, side=side):
            V = chamber.volumes(xx.z, P)[side]
            return _chamber_mass(getattr(xx, p_key), V)

        _, dm = jax.jvp(mass, (x,), (f,))
        p_i = getattr(x, p_key)
        q_in, q_out = valve.port_flows(x_v, p_i, chamber.sqrt_temperature(p_i, P), P, LAW, ST.flow)
        assert float(q_in) == 0.0 and float(q_out) > 0.0
        np.testing.assert_allclose(float(dm), -float(q_out), rtol=1e-10)


@pytest.mark.parametrize("G", [1.7e-11, 2e-10])
def test_a_leaking_chamber_loses_its_gas_at_the_laminar_rate(G):
    """Ports closed, the piston moving: each chamber's gas mass pV/(RT) falls at exactly the
    leak's ``G (p - p_atm)``; sealed (the default), the chambers' pressures are those of
    MODEL.md's rate to the bit."""
    p = P._replace(G1=G, G2=2.0 * G)
    x = plant.Continuous(*map(jnp.asarray, (0.1, 0.05, 3.5e5, 4.2e5, 0.0, 0.0)))
    f = plant.rhs(x, jnp.asarray(False), jnp.asarray(1.0), 5.0, 5.0, p, LAW, ST)
    for p_key, side, G_i in (("p1", 0, G), ("p2", 1, 2.0 * G)):

        def mass(xx, p_key=p_key, side=side):
            return _chamber_mass(getattr(xx, p_key), chamber.volumes(xx.z, P)[side])

        _, dm = jax.jvp(mass, (x,), (f,))
        np.testing.assert_allclose(float(dm), -G_i * (float(getattr(x, p_key)) - P_ATM),
                                   rtol=1e-10)  # fmt: skip
    sealed = plant.rhs(x, jnp.asarray(False), jnp.asarray(1.0), 5.0, 5.0, P, LAW, ST)
    V1, V2 = chamber.volumes(x.z, P)
    assert float(sealed.p1) == float(-P.k * x.p1 * (-P.A * x.v) / V1)  # eq. 3, no flow
    assert float(sealed.p2) == float(-P.k * x.p2 * (P.A * x.v) / V2)


def test_flow_reverses_above_supply():
    """A chamber compressed above the supply with its port open to the supply discharges into
    the supply line; one drawn below the atmosphere with its port on exhaust draws air in."""
    sT = chamber.sqrt_temperature
    p_hi = jnp.asarray(P.ps + P_ATM + 5e4)
    q_in, q_out = valve.port_flows(1e-3, p_hi, sT(p_hi, P), P, LAW, ST.flow)
    assert float(q_in) == 0.0 and float(q_out) > 0.0
    p_lo = jnp.asarray(P_ATM - 2e4)
    q_in, q_out = valve.port_flows(-1e-3, p_lo, sT(p_lo, P), P, LAW, ST.flow)
    assert float(q_in) > 0.0 and float(q_out) == 0.0
    # and the flow is continuous through the reversal, zero at equal pressures
    ps_abs = P.ps + P_ATM
    for dp in (1e-3, 0.0, -1e-3):
        p_i = jnp.asarray(ps_abs + dp)
        q_in, q_out = valve.port_flows(1e-3, p_i, sT(p_i, P), P, LAW, ST.flow)
        assert abs(float(q_in - q_out)) < 1e-8


def test_stuck_piston_stays_stuck_below_breakaway(hard_case):
    """Between consecutive samples where the piston is stuck and |F_app| stays under F_s (the
    ramp is slow against a period), it does not move."""
    a = run_hard_case(hard_case)
    F = np.asarray(mechanics.applied_force(a["p1"], a["p2"], P))
    held = a["stuck"][:-1] & (np.abs(F[:-1]) < 0.9 * P.Fs) & (np.abs(F[1:]) < 0.9 * P.Fs)
    assert held.sum() > 50
    assert np.all(a["z"][1:][held] == a["z"][:-1][held])
    assert np.all(a["stuck"][1:][held])


def test_breakaway_needs_more_than_static_friction():
    """A slowly rising force: the piston leaves only once F_app has passed F_s."""
    # p2 rises slowly through a barely open supply port; p1 sealed.
    u2 = P.u0 + 0.02
    a = _hold(P.u0, u2, 800, 0.1, 0.25e6, 0.2576e6, xv=None)
    F = np.asarray(mechanics.applied_force(a["p1"], a["p2"], P))
    moving = ~a["stuck"]
    assert moving.any() and a["stuck"][0]
    first = np.argmax(moving)
    assert F[first - 1] <= P.Fs < F[first] + 1.0  # left within a period of crossing F_s
    assert np.all(a["z"][:first] == 0.1)


def test_piston_at_stop_stays_while_pressed():
    """Pressed against the bottom stop (p1 > p2), it stays at z = 0 exactly."""
    a = _hold(7.0, 3.0, 400, 0.0, 0.2e6, 0.1e6)
    assert np.all(a["z"] == 0.0) and a["stuck"].all()
