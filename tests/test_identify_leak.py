"""The leak test of the adequacy verdict (``identify.leak``) on problems built here.

The fixture is not the identifier's model: each segment holds the piston still and fills each
chamber through a random smooth mass flow (sums of sinusoids), the pressures integrated here
(eq. 3 written out again, RK4 on a finer grid) with a laminar leak to the atmosphere; the "fit"
is a dense least-squares projection (numpy) onto one flow gain per chamber (the globals) and
each segment's initial pressures (its locals), and the leak's columns are that model's own
derivative. The identifier's columns (AD through its segments) are checked against its own
segments' difference quotients at the end.
"""

import numpy as np
import pytest
from stand_ins import SegmentFields, dense_fit, sinusoids

from identify import leak
from identify.curvature import Curvature
from identify.segments import N_LOCAL
from pneuleg_jax import Params

TC = 1e-3
S, L = 40, 50
SIGMA_P = 1e3  # Pa
P_ATM = 101325.0  # Pa, as MODEL.md
PAR = Params()


def _flow(rng, t):
    """A random smooth mass flow [kg/s]: four sinusoids of 2..40 Hz, about +-0.3 g/s."""
    return sinusoids(rng, t, (2.0, 40.0), (0.3e-4, 1.5e-4))


def _temperature(p):
    return PAR.Ts * (p / (PAR.ps + P_ATM)) ** ((PAR.k - 1.0) / PAR.k)


def _chamber(p0, V, q, dt, G):
    """Absolute pressure of a chamber of volume ``V`` filled by ``q`` (at the supply
    temperature; per fine step, held over it) and leaking ``G (p - p_atm)`` at the adiabatic
    temperature of its pressure: eq. 3, RK4 per step ``dt``."""

    def rate(p, qk):
        return PAR.k * PAR.R * (PAR.Ts * qk - _temperature(p) * G * (p - P_ATM)) / V

    p = np.empty(len(q) + 1)
    p[0] = p0
    for j, qk in enumerate(q):
        k1 = rate(p[j], qk)
        k2 = rate(p[j] + 0.5 * dt * k1, qk)
        k3 = rate(p[j] + 0.5 * dt * k2, qk)
        k4 = rate(p[j] + dt * k3, qk)
        p[j + 1] = p[j] + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return p


def _segment(rng, G, sub=10):
    """One segment's piston position [m] and, per chamber, its inflow integral [kg], the
    measured gauge pressure [Pa] (no noise) and the model's derivative in a leak [Pa per
    kg/(s Pa)], sampled every ``TC``. The model (a prescribed inflow) has no pressure in its
    rate but the leak's, so along a path that derivative is the leak's rate per ``G``
    integrated (trapezoids on the fine grid)."""
    z = rng.uniform(0.03, 0.22)
    V = (PAR.A * (PAR.s - z + PAR.z10), PAR.A * (z + PAR.z20))
    t_fine = (np.arange(L * sub) + 0.5) * TC / sub
    mass, meas, sens = [], [], []
    for i in range(2):
        q = _flow(rng, t_fine)
        p = _chamber(rng.uniform(2.5e5, 4.5e5) + P_ATM, V[i], q, TC / sub, G)
        per_G = -PAR.k * PAR.R * _temperature(p) * (p - P_ATM) / V[i]
        d = np.concatenate([[0.0], np.cumsum(0.5 * (per_G[1:] + per_G[:-1])) * TC / sub])
        m = np.concatenate([[0.0], np.cumsum(q) * TC / sub])[::sub][:L]
        mass.append(m)
        meas.append(p[::sub][:L] - P_ATM)
        sens.append(d[::sub][:L])
    return z, V, mass, meas, sens


def _problem(seed: int, G: float):
    """Segments, residuals and Jacobians at the least-squares fit of the model without leak:
    ``p_i = p_i0 + c_i k R T_s m_i(t) / V_i`` (``m_i`` the inflow's integral, ``c_i`` the
    chamber's flow gain, 1 in truth)."""
    rng = np.random.default_rng(seed)
    R = 3 * L + 3
    Jg = np.zeros((S, R, 2))
    Jl = np.zeros((S, R, N_LOCAL))
    Ja = np.zeros((S, R, 2))
    r0 = np.zeros((S, R))
    zs = np.zeros((S, L))
    meas = np.zeros((2, S, L))
    mask = np.ones((S, L))
    mask[-1, L // 2 :] = 0.0  # one padded tail
    w = np.full((S, 3), 1.0 / SIGMA_P)
    w[:, 0] = 1e5
    for s in range(S):
        z, V, mass, clean, sens = _segment(rng, G)
        zs[s] = z
        for i in range(2):
            rows = slice((i + 1) * L, (i + 2) * L)
            meas[i, s] = clean[i] + rng.normal(0.0, SIGMA_P, L)
            gain = PAR.k * PAR.R * PAR.Ts * mass[i] / V[i]  # the model at c_i = 1, p_i0 = 0
            Jg[s, rows, i] = gain * w[s, i + 1] * mask[s]
            Jl[s, rows, 2 + i] = w[s, i + 1] * mask[s]
            Ja[s, rows, i] = sens[i] * w[s, i + 1] * mask[s]
            r0[s, rows] = -meas[i, s] * w[s, i + 1] * mask[s]  # the model at c = 0, p0 = 0
    r, c, A = dense_fit(r0, Jg, Jl)
    segs = SegmentFields(zs, meas[0], meas[1], mask, w)
    dof = int(2 * mask.sum()) - 2 - 2 * S
    s2 = float(np.sum(r**2)) / dof
    # the globals' covariance: Gauss-Newton's, from the dense normal matrix
    cov = s2 * np.linalg.pinv(A.T @ A)[:2, :2]
    return Curvature(cov, cov, s2, dof, 0, r, Jg, Jl, Ja), segs, c


def test_the_fixture_s_columns_are_its_leak_s_pressure_change():
    G = 1e-13  # small: the change is linear in G
    _, _, _, clean, sens = _segment(np.random.default_rng(4), 0.0)
    _, _, _, leaky, _ = _segment(np.random.default_rng(4), G)
    for i in range(2):
        want = (leaky[i] - clean[i]) / G
        np.testing.assert_allclose(sens[i], want, rtol=2e-3, atol=1e-3 * np.abs(want).max())


@pytest.mark.parametrize("G", [1e-10, 3e-10])
def test_a_leak_is_shown_and_estimated(G):
    cv, segs, _ = _problem(1, G)
    q = leak.test(cv, segs, ("c1", "c2"))
    assert q["shown"], q
    for est, se in zip(q["G_kg_per_s_Pa"], q["standard_error_kg_per_s_Pa"], strict=True):
        assert abs(est - G) < 3.5 * se, q
        assert se < 0.25 * G, q
    assert q["largest_move"]["standard_errors"] > leak.MOVE_MIN


def test_no_leak_is_shown_where_there_is_none_and_the_errors_are_honest():
    free = ("c1", "c2")
    chi2 = [leak.test(*_problem(seed, 0.0)[:2], free)["chi2"] for seed in range(40)]
    assert not any(c > leak.CHI2_LEAK for c in chi2), chi2
    # chi^2 with 2 degrees of freedom: 95 % below 5.99 if the covariance is right (34..40 of 40)
    assert 34 <= sum(c <= 5.99 for c in chi2) <= 40, chi2


def test_a_leak_that_moves_no_parameter_is_not_shown():
    # a leak the data see, against globals it cannot bias: the flow gains held (no columns)
    cv, segs, _ = _problem(2, 1e-10)
    cv = cv._replace(Jg=cv.Jg[..., :0], cov_xi=np.zeros((0, 0)))
    q = leak.test(cv, segs, ())
    assert q["chi2"] > leak.CHI2_LEAK, q
    assert not q["shown"], q


def test_the_report_says_what_the_leak_test_found():
    from identify.report import value_lines

    shown = leak.test(*_problem(1, 1e-10)[:2], ("c1", "c2"))
    assert shown["shown"] and "a leak the model does not have" in leak.summary(shown, ())
    stands = shown | {"shown": False}  # significant, but moving nothing past MOVE_MIN
    text = leak.summary(stands, ("Cd",))
    assert "the result stands" in text and "nulls" not in text
    lines = value_lines({"parameters": {}, "adequacy": {"leak": stands}, "free": ["Cd"]})
    assert lines == ["  " + text]
    none = leak.test(*_problem(0, 0.0)[:2], ("c1", "c2"))
    assert leak.summary(none, ("Cd", "u0_1")).startswith("Leak: none seen")
    assert "nulls" in leak.summary(none, ("Cd", "u0_1"))
    assert value_lines({"parameters": {}, "adequacy": {"leak": none}, "free": ["Cd"]}) == []


def test_a_chamber_at_the_atmosphere_gets_no_estimate():
    cv, segs, _ = _problem(1, 1e-10)
    segs.p2 = np.zeros_like(segs.p2)  # chamber 2 never pressurised: its leak has no effect
    r = cv.r.copy()
    r[:, 2 * L : 3 * L] = 0.0
    Ja = cv.Ja.copy()
    Ja[..., 1] = 0.0  # G (p - p_atm) is 0 at any G
    q = leak.test(cv._replace(r=r, Ja=Ja), segs, ("c1", "c2"))
    assert q["standard_error_kg_per_s_Pa"][1] == np.inf and q["t"][1] == 0.0
    se = q["standard_error_kg_per_s_Pa"][0]
    assert q["shown"] and abs(q["G_kg_per_s_Pa"][0] - 1e-10) < 3.5 * se
    assert "G_2 not seen" in leak.line(q)
    q["standard_error_kg_per_s_Pa"][1] = None  # as identification.json holds it
    assert "G_2 not seen" in leak.summary(q, ())


def test_the_identifier_s_columns_are_its_segments_derivatives_in_the_leaks():
    """The columns the fit hands the test (``Curvature.Ja``: AD through the segments'
    integration) against central differences of the same segments simulated with each leak
    (``Params.G1 G2``), on a bundled PRBS log whose valves move, the locals held."""
    from pathlib import Path

    import jax.numpy as jnp

    from data.logs import read_log
    from identify import core
    from identify.curvature import jacobians_xi
    from identify.model import _arrays, _residuals

    log = read_log(str(Path(__file__).resolve().parents[1] / "data/logs/prbs_open_loop.csv"))
    segs = core.make_segments([log], 50)
    segs = type(segs)(*(a[12:20] for a in segs))  # eight segments, valves moving
    cfg = core.Config()
    w = jnp.asarray(core.w_of(core.initial_values(PAR, cfg.free), cfg.free))
    deltas = jnp.zeros((8, N_LOCAL))
    _, _, _, Ja = jacobians_xi(w, deltas, segs, PAR, cfg)
    h = 2e-11  # kg/(s Pa): the pressures change by ~1 Pa, 1e5 times their rounding
    for i, name in enumerate(("G1", "G2")):
        up, down = (
            np.asarray(_residuals(w, deltas, _arrays(segs), PAR._replace(**{name: g}), cfg))
            for g in (h, -h)
        )
        want = (up - down) / (2 * h)
        assert np.abs(want).max() > 0.0
        np.testing.assert_allclose(np.asarray(Ja)[..., i], want, rtol=1e-4,
                                   atol=1e-5 * np.abs(want).max())  # fmt: skip
