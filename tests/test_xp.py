"""The shared physics on both array backends (:mod:`pneuleg_jax.xp`): ``jax.numpy`` and CasADi.

The exact plant and the smoothed plant of the cross-check call the same functions; these tests
evaluate each of them with ``jnp`` and with CasADi (SX symbols through a ``Function``, and DM
numbers directly) at the same points, chosen to visit every branch: sonic, subsonic and laminar
flow, ``pr = 1`` exactly, ports open to the supply and to the atmosphere, reverse flow, and
saturated and unsaturated commands."""

from __future__ import annotations

import casadi as ca
import jax.numpy as jnp
import numpy as np
import pytest

from pneuleg_jax import Gains, Params, Scenario, chamber, controller, flow, mechanics, valve
from pneuleg_jax.constants import P_ATM
from pneuleg_jax.xp import NAMES, casadi_namespace

P = Params()
CA = casadi_namespace()
RTOL = 1e-12


def _on_casadi(fn, *points: np.ndarray) -> tuple[np.ndarray, ...]:
    """``fn`` built once on SX symbols and evaluated at each row of ``points`` (one array per
    argument), and ``fn`` evaluated on DM numbers; both ``(n, outputs)``."""
    syms = [ca.SX.sym(f"a{i}") for i in range(len(points))]
    out = fn(*syms)
    outs = out if isinstance(out, tuple) else (out,)
    f = ca.Function("f", syms, [ca.vertcat(*outs)])
    sx = np.array([np.asarray(f(*row)).ravel() for row in zip(*points, strict=True)])
    dm = []
    for row in zip(*points, strict=True):
        o = fn(*(ca.DM(float(v)) for v in row))
        o = o if isinstance(o, tuple) else (o,)
        dm.append([float(v) for v in o])
    return sx, np.array(dm)


def _on_jnp(fn, *points: np.ndarray) -> np.ndarray:
    out = fn(*(jnp.asarray(a) for a in points))
    outs = out if isinstance(out, tuple) else (out,)
    return np.column_stack([np.broadcast_to(np.asarray(o), points[0].shape) for o in outs])


def _agree(fn_jnp, fn_ca, *points: np.ndarray) -> None:
    ref = _on_jnp(fn_jnp, *points)
    sx, dm = _on_casadi(fn_ca, *points)
    assert np.all(np.isfinite(ref))
    np.testing.assert_allclose(sx, ref, rtol=RTOL, atol=0.0)
    np.testing.assert_allclose(dm, ref, rtol=RTOL, atol=0.0)


def test_the_casadi_namespace_has_every_name():
    assert all(callable(getattr(CA, name)) for name in NAMES)


@pytest.mark.parametrize("form", ["iso6358", "isentropic"])
def test_flow_law_constants_agree(form):
    a = flow.flow_law(P, form, 0.999)
    b = flow.flow_law(P, form, 0.999, CA)
    np.testing.assert_allclose([float(v) for v in b], [float(v) for v in a], rtol=RTOL, atol=0.0)


@pytest.mark.parametrize("form", ["iso6358", "isentropic"])
def test_flow_function_agrees(form):
    # sonic, at both branch points, subsonic, the laminar sliver above pr_lam = 0.999, and 1
    pr = np.array([1e-3, 0.1, 0.23, 0.3, 0.528, 0.6, 0.9, 0.998, 0.9995, 0.99999, 1.0])
    law_j = flow.flow_law(P, form, 0.999)
    law_c = flow.flow_law(P, form, 0.999, CA)
    _agree(lambda r: flow.phi(r, law_j, form), lambda r: flow.phi(r, law_c, form, CA), pr)


@pytest.mark.parametrize("form", ["iso6358", "isentropic"])
def test_port_flows_agree(form):
    # ports to the supply (x_v > 0) and the atmosphere (x_v < 0), closed, and reverse flow: a
    # chamber above the supply, and one below the atmosphere
    ps = P.ps + P_ATM
    xv = np.array([4e-4, 4e-4, 4e-4, -4e-4, -4e-4, -4e-4, 0.0, 1e-7, -1e-7])
    pi = np.array([2e5, ps * 0.9999, 1.2 * ps, 3e5, 1.0001 * P_ATM, 0.7 * P_ATM, 3e5, 4e5, 2e5])
    law_j = flow.flow_law(P, form, 0.999)
    law_c = flow.flow_law(P, form, 0.999, CA)

    def fj(x, p_i):
        return valve.port_flows(x, p_i, chamber.sqrt_temperature(p_i, P), P, law_j, form)

    def fc(x, p_i):
        return valve.port_flows(x, p_i, chamber.sqrt_temperature(p_i, P, CA), P, law_c, form, CA)

    _agree(fj, fc, xv, pi)


def test_chamber_equations_agree():
    rng = np.random.default_rng(3)
    n = 12
    z = rng.uniform(0.0, P.s, n)
    p_i = rng.uniform(0.5 * P_ATM, 1.3 * (P.ps + P_ATM), n)
    dV = rng.uniform(-2e-4, 2e-4, n)
    q_in = rng.uniform(0.0, 5e-3, n)
    q_out = rng.uniform(0.0, 5e-3, n)

    def f(zz, pp, dv, qi, qo, xp=None):
        V1, V2 = chamber.volumes(zz, P)
        sT = chamber.sqrt_temperature(pp, P) if xp is None else chamber.sqrt_temperature(pp, P, xp)
        return V1, V2, sT, chamber.pressure_rate(pp, V1, dv, qi, qo, sT, P)

    _agree(f, lambda *a: f(*a, xp=CA), z, p_i, dV, q_in, q_out)


def test_valve_and_force_agree():
    u = np.array([-3.0, 0.0, 2.5, 5.0, 7.5, 10.0, 12.0])
    xv = np.linspace(-8e-4, 8e-4, u.size)
    p1 = np.linspace(2e5, 6e5, u.size)
    p2 = p1[::-1].copy()

    def f(uu, x, a, b, xp=None):
        kw = {} if xp is None else {"xp": xp}
        return (
            valve.saturate(uu, **kw),
            valve.spool_rate(x, uu, P),
            valve.spool_held(x, uu, 1e-3, P, **kw),
            mechanics.applied_force(a, b, P),
        )

    _agree(f, lambda *a: f(*a, xp=CA), u, xv, p1, p2)


def test_controller_law_agrees():
    rng = np.random.default_rng(5)
    n = 10
    z = rng.uniform(0.0, P.s, n)
    p1 = rng.uniform(0.1e6, 0.5e6, n)
    p2 = rng.uniform(0.1e6, 0.5e6, n)
    e_prev = rng.uniform(-20.0, 20.0, n)
    g, sc = Gains(), Scenario()
    E_d = controller.setpoint_energies(P, g, sc)

    def f(zz, a, b, ep, xp=None):
        kw = {} if xp is None else {"xp": xp}
        e1, e2 = controller.energy_errors(E_d, zz, a, b, P)
        raw = controller.pd_command(e1, (e1 - ep) / g.Tc, g.Kp1, g.Kd1, P)
        return e1, e2, raw, valve.saturate(raw, **kw)

    _agree(f, lambda *a: f(*a, xp=CA), z, p1, p2, e_prev)


@pytest.mark.parametrize("saturated", [True, False])
def test_energy_pd_controller_steps_on_both_backends(saturated):
    # The controller itself (not only its pieces) on CasADi symbols: the step from a started
    # state (as the smoothed loop carries it), commands both inside and beyond 0..10 V.
    rng = np.random.default_rng(6)
    n = 12
    z = rng.uniform(0.0, P.s, n)
    p1 = rng.uniform(0.1e6, 0.5e6, n)
    p2 = rng.uniform(0.1e6, 0.5e6, n)
    e1p, e2p = rng.uniform(-20.0, 20.0, n), rng.uniform(-20.0, 20.0, n)
    g, sc = Gains(), Scenario()
    ctrl_j = controller.energy_pd(P, g, sc, saturated=saturated)
    ctrl_c = controller.energy_pd(P, g, sc, xp=CA, saturated=saturated)

    def step(ctrl, started):
        def f(zz, a, b, ep1, ep2):
            (u1, u2), st = ctrl.step(controller.ControllerState(ep1, ep2, started), zz, a, b)
            return u1, u2, st.e1, st.e2

        return f

    ref = _on_jnp(step(ctrl_j, jnp.ones(n, bool)), z, p1, p2, e1p, e2p)
    assert np.any((ref[:, :2] < 0.0) | (ref[:, :2] > 10.0)) != saturated  # both sides visited
    sx, dm = _on_casadi(step(ctrl_c, True), z, p1, p2, e1p, e2p)
    np.testing.assert_allclose(sx, ref, rtol=RTOL, atol=0.0)
    np.testing.assert_allclose(dm, ref, rtol=RTOL, atol=0.0)
