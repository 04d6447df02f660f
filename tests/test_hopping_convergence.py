"""Convergence of the hopping rig's apex height and hop period as the substep shrinks, against
an independent reference written here: SciPy's ``solve_ivp`` (DOP853, rtol 1e-12) with terminal
events for every mode change of HOPPING.md, nothing shared with ``pneuleg_jax``.

The case: the valves shut (spools at 0, commands at the null, so the chambers are adiabatic
gas springs, ``p_i V_i^k`` constant), the paper's friction, the 5 cm drop; the rig lands, bounces
on the trapped air, lifts off by force, flies (the piston sliding, then sticking relative to the
cylinder) and lands again."""

import math

import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from pneuleg_jax import hopping, hopping_measures, loop
from pneuleg_jax.controller import Controller
from pneuleg_jax.hop_params import Body, hop_from_dict
from pneuleg_jax.params import Params
from pneuleg_jax.settings import Settings

# The reference's own numbers (MODEL.md, HOPPING.md defaults), written out again.
m, A, s, z10, z20 = 1.277, 1649.34e-6, 0.25, 0.004, 0.004
Fc, Bv, Fs, k, g = 10.0, 100.0, 12.0, 1.4, 9.81
M, l_r = 10.0, 0.35
PATM = 101325.0
h0, z0 = 0.05, 0.05
p10 = 0.25e6 + PATM
p20 = 0.25e6 + Fc / A + PATM
mu = m * M / (m + M)


def pressures(z):
    """Adiabatic chambers with the valves shut: ``p_i V_i^k`` as at the release."""
    V1, V2 = A * (s - z + z10), A * (z + z20)
    return p10 * (A * (s - z0 + z10) / V1) ** k, p20 * (A * (z0 + z20) / V2) ** k


def F_pressure(z):
    p1, p2 = pressures(z)
    return (p2 - p1) * A


def at_rest(F_app, z):
    """``(stuck, d)`` of a piston at rest under ``F_app`` (MODEL.md)."""
    fb = max(Fs, Fc)
    if F_app > fb and z < s:
        return False, 1.0
    if F_app < -fb and z > 0:
        return False, -1.0
    return True, 0.0


def rates(stance, stuck, d):
    def f(t, q):
        y, w, z, v = q
        if stuck:
            return [w, 0.0 if stance else -g, 0.0, 0.0]
        Ff = Fc * d + Bv * v
        Fp = F_pressure(z)
        if stance:
            dv = (Fp + M * g - Ff) / M
            return [w, -dv, v, dv]
        return [w, (-Fp + Ff - M * g) / M, v, (Fp - Ff) / mu]

    return f


def reference(t_end=0.6):
    """Event times and apexes of the bouncing rig: ``(touchdowns, lift-offs, apexes)``."""
    q = np.array([h0 + l_r - z0, 0.0, z0, 0.0])
    stance = False
    stuck, d = at_rest(F_pressure(z0), z0)
    t = 0.0
    touchdowns, liftoffs, apexes = [], [], []
    while t < t_end:
        events = []  # (function, kind)

        def ev(fun, direction, kind, events=events):
            fun.terminal, fun.direction = kind != "apex", direction
            events.append((fun, kind))

        if not stance:
            ev(lambda t, q: q[0] + q[2] - l_r, -1, "touchdown")
            ev(lambda t, q: q[1] + q[3], -1, "apex")
        if not stuck:
            ev(lambda t, q: q[3], -d, "rest")
            if d > 0:
                ev(lambda t, q: q[2] - s, 1, "top")
            else:
                ev(lambda t, q: q[2], -1, "bottom")
            if stance:
                ev(lambda t, q, d=d: m * g + Fc * d + Bv * q[3] - F_pressure(q[2]), -1, "lift")
        elif stance:
            break  # the rig rests on the ground
        sol = solve_ivp(
            rates(stance, stuck, d), (t, t_end), q, method="DOP853", rtol=1e-12, atol=1e-14,
            events=[e for e, _ in events], dense_output=True,
        )  # fmt: skip
        for (_, kind), qe in zip(events, sol.y_events, strict=True):
            if kind == "apex":
                apexes += [qq[0] + qq[2] - l_r for qq in qe]
        fired = [(te[0], kind, qe[0]) for (_, kind), te, qe in
                 zip(events, sol.t_events, sol.y_events, strict=True)
                 if kind != "apex" and len(te)]  # fmt: skip
        if not fired:
            break
        t, kind, q = min(fired, key=lambda f: f[0])
        q = np.array(q)
        y, w, z, v = q
        if kind == "touchdown":
            touchdowns.append(t)
            stance, q[3] = True, -w
            stuck, d = False, math.copysign(1.0, -w)
        elif kind == "lift":
            liftoffs.append(t)
            stance = False
        elif kind == "rest":
            q[3] = 0.0
            F = F_pressure(z) + (M * g if stance else 0.0)
            stuck, d = at_rest(F, z)
            if stance:
                q[1] = 0.0
        elif kind in ("top", "bottom"):
            q[2] = s if kind == "top" else 0.0
            if not stance:
                q[1], q[3] = w + m * v / (M + m), 0.0
            elif kind == "top":
                q[1] = q[3] = 0.0
            else:  # lift-off at full extension
                liftoffs.append(t)
                q[1], q[3], stance = M * w / (M + m), 0.0, False
            F = F_pressure(q[2]) + (M * g if stance else 0.0)
            stuck, d = at_rest(F, q[2])
    return np.array(touchdowns), np.array(liftoffs), np.array(apexes)


P, BODY = Params(), Body()
HOP, _ = hop_from_dict({"h0": h0, "z_f": z0}, P)
SHUT = Controller(
    lambda: jnp.zeros(()), lambda c, *m_: ((jnp.asarray(5.0), jnp.asarray(5.0), jnp.asarray(0)), c)
)
GROUND = loop.Sensor(lambda: (), lambda st, o, x: ((o[0], o[1], o[2], o[3] <= 0.0), st))


def model(n_sub: int, n: int = 600):
    """``(touchdowns, lift-offs, apex of the first hop)`` of the model."""
    st = Settings(n_sub=n_sub)
    rig = hopping.hopping_rig(P, BODY, HOP, 1e-3, st)
    tr = hopping.rig_rollout(rig, SHUT, n, BODY, 1e-3, GROUND)
    c = np.asarray(tr.contact).astype(int)
    td = np.flatnonzero(np.diff(c) == 1) + 1
    lo = np.flatnonzero(np.diff(c) == -1) + 1
    T_td = np.asarray(tr.t)[td] - np.asarray(tr.t_td)[td]
    T_lo = np.asarray(tr.t)[lo] - np.asarray(tr.t_lo)[lo]
    windows = hopping_measures.flight_windows(c)
    feet, _ = hopping_measures.apex_heights(tr, P.g, windows[:1])
    return T_td, T_lo, float(feet[0])


@pytest.fixture(scope="module")
def ref():
    return reference()


def test_reference_bounces_once_and_lands_again(ref):
    """The reference's case: two touchdowns, a lift-off by force between, a centimetre-scale
    apex after it (measured: touchdowns 0.10096 s and 0.29014 s, apex 8.9 mm)."""
    td, lo, apex = ref
    assert len(td) >= 2 and len(lo) >= 1 and td[0] < lo[0] < td[1]
    np.testing.assert_allclose(td[0], math.sqrt(2 * h0 / g), rtol=1e-9)
    assert 0.002 < apex[1] < 0.05


@pytest.mark.slow  # 81 s of the suite's 16 min on 2 cores (2026-12-25): `make test-slow`
def test_apex_and_hop_period_converge_to_the_reference_as_the_substep_shrinks(ref):
    td_r, lo_r, apex_r = ref
    period_r, apex1_r = td_r[1] - td_r[0], apex_r[1]
    errors = {}
    subs = (1, 2, 4, 20)  # 20: the substeps run as a loop (quick to compile)
    for n_sub in subs:
        td, lo, apex = model(n_sub)
        errors[n_sub] = (abs(td[1] - td[0] - period_r), abs(apex - apex1_r), abs(lo[0] - lo_r[0]))
    print(errors)
    for i, what in enumerate(("period", "apex", "lift-off")):
        e = [errors[n][i] for n in subs]
        assert e[-1] < e[0] / 20, (what, e)
    assert errors[20][0] < 1e-6 and errors[20][1] < 1e-7, errors[20]
