"""The leak test of the adequacy verdict (``identify.leak``) on problems built here.

The fixture is not the identifier's model: each segment holds the piston still and fills each
chamber through a random smooth mass flow (sums of sinusoids), the pressures integrated here
(eq. 3 written out again, RK4 on a finer grid) with a laminar leak to the atmosphere; the "fit"
is a dense least-squares projection (numpy) onto one flow gain per chamber (the globals) and
each segment's initial pressures (its locals).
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


def _chamber(p0, V, q, dt, G):
    """Absolute pressure of a chamber of volume ``V`` filled by ``q`` (at the supply
    temperature; per fine step, held over it) and leaking ``G (p - p_atm)`` at the adiabatic
    temperature of its pressure: eq. 3, RK4 per step ``dt``."""

    def rate(p, qk):
        T = PAR.Ts * (p / (PAR.ps + P_ATM)) ** ((PAR.k - 1.0) / PAR.k)
        return PAR.k * PAR.R * (PAR.Ts * qk - T * G * (p - P_ATM)) / V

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
    """One segment's piston position [m] and, per chamber, its inflow integral [kg] and the
    measured gauge pressure [Pa] (no noise), sampled every ``TC``."""
    z = rng.uniform(0.03, 0.22)
    V = (PAR.A * (PAR.s - z + PAR.z10), PAR.A * (z + PAR.z20))
    t_fine = (np.arange(L * sub) + 0.5) * TC / sub
    mass, meas = [], []
    for i in range(2):
        q = _flow(rng, t_fine)
        p = _chamber(rng.uniform(2.5e5, 4.5e5) + P_ATM, V[i], q, TC / sub, G)[::sub][:L]
        m = np.concatenate([[0.0], np.cumsum(q) * TC / sub])[::sub][:L]
        mass.append(m)
        meas.append(p - P_ATM)
    return z, V, mass, meas


def _problem(seed: int, G: float):
    """Segments, residuals and Jacobians at the least-squares fit of the model without leak:
    ``p_i = p_i0 + c_i k R T_s m_i(t) / V_i`` (``m_i`` the inflow's integral, ``c_i`` the
    chamber's flow gain, 1 in truth)."""
    rng = np.random.default_rng(seed)
    R = 3 * L + 3
    Jg = np.zeros((S, R, 2))
    Jl = np.zeros((S, R, N_LOCAL))
    r0 = np.zeros((S, R))
    zs = np.zeros((S, L))
    meas = np.zeros((2, S, L))
    mask = np.ones((S, L))
    mask[-1, L // 2 :] = 0.0  # one padded tail
    w = np.full((S, 3), 1.0 / SIGMA_P)
    w[:, 0] = 1e5
    for s in range(S):
        z, V, mass, clean = _segment(rng, G)
        zs[s] = z
        for i in range(2):
            rows = slice((i + 1) * L, (i + 2) * L)
            meas[i, s] = clean[i] + rng.normal(0.0, SIGMA_P, L)
            gain = PAR.k * PAR.R * PAR.Ts * mass[i] / V[i]  # the model at c_i = 1, p_i0 = 0
            Jg[s, rows, i] = gain * w[s, i + 1] * mask[s]
            Jl[s, rows, 2 + i] = w[s, i + 1] * mask[s]
            r0[s, rows] = -meas[i, s] * w[s, i + 1] * mask[s]  # the model at c = 0, p0 = 0
    r, c, A = dense_fit(r0, Jg, Jl)
    segs = SegmentFields(zs, meas[0], meas[1], mask, w)
    dof = int(2 * mask.sum()) - 2 - 2 * S
    s2 = float(np.sum(r**2)) / dof
    # the globals' covariance: Gauss-Newton's, from the dense normal matrix
    cov = s2 * np.linalg.pinv(A.T @ A)[:2, :2]
    return Curvature(cov, cov, s2, dof, 0, r, Jg, Jl), segs, c


def test_the_columns_are_the_leak_s_pressure_change_from_the_segment_s_start():
    G = 1e-13  # small: the change is linear in G
    z, V, mass, clean = _segment(np.random.default_rng(4), 0.0)
    _, _, _, leaky = _segment(np.random.default_rng(4), G)
    w = np.full((1, 3), 1.0 / SIGMA_P)
    segs = SegmentFields(np.full((1, L), z), clean[0][None], clean[1][None], np.ones((1, L)), w)
    r = np.zeros((1, 3 * L + 3))  # the model's pressures are the measured ones
    cv = Curvature(np.eye(1), np.eye(1), 1.0, 1, 0, r, np.zeros((1, 3 * L + 3, 1)), None)
    cols = leak.columns(cv, segs, PAR, TC)
    for i in range(2):
        rows = slice((i + 1) * L, (i + 2) * L)
        want = (leaky[i] - clean[i]) / G * w[0, i + 1] * leak.G_UNIT
        atol = 1e-3 * np.abs(want).max()
        np.testing.assert_allclose(cols[0, rows, i], want, rtol=2e-3, atol=atol)
        other = slice((2 - i) * L, (3 - i) * L)  # chamber i's leak leaves the other alone
        assert np.all(cols[0, other, i] == 0.0) and np.all(cols[0, :L, i] == 0.0)


@pytest.mark.parametrize("G", [1e-10, 3e-10])
def test_a_leak_is_shown_and_estimated(G):
    cv, segs, _ = _problem(1, G)
    q = leak.test(cv, segs, PAR, TC, ("c1", "c2"))
    assert q["shown"], q
    for est, se in zip(q["G_kg_per_s_Pa"], q["standard_error_kg_per_s_Pa"], strict=True):
        assert abs(est - G) < 3.5 * se, q
        assert se < 0.25 * G, q
    assert q["largest_move"]["standard_errors"] > leak.MOVE_MIN


def test_no_leak_is_shown_where_there_is_none_and_the_errors_are_honest():
    free = ("c1", "c2")
    chi2 = [leak.test(*_problem(seed, 0.0)[:2], PAR, TC, free)["chi2"] for seed in range(40)]
    assert not any(c > leak.CHI2_LEAK for c in chi2), chi2
    # chi^2 with 2 degrees of freedom: 95 % below 5.99 if the covariance is right (34..40 of 40)
    assert 34 <= sum(c <= 5.99 for c in chi2) <= 40, chi2


def test_a_leak_that_moves_no_parameter_is_not_shown():
    # a leak the data see, against globals it cannot bias: the flow gains held (no columns)
    cv, segs, _ = _problem(2, 1e-10)
    cv = cv._replace(Jg=cv.Jg[..., :0], cov_xi=np.zeros((0, 0)))
    q = leak.test(cv, segs, PAR, TC, ())
    assert q["chi2"] > leak.CHI2_LEAK, q
    assert not q["shown"], q


def test_the_report_says_what_the_leak_test_found():
    from identify.report import value_lines

    shown = leak.test(*_problem(1, 1e-10)[:2], PAR, TC, ("c1", "c2"))
    assert shown["shown"] and "a leak the model does not have" in leak.summary(shown, ())
    stands = shown | {"shown": False}  # significant, but moving nothing past MOVE_MIN
    text = leak.summary(stands, ("Cd",))
    assert "the result stands" in text and "nulls" not in text
    lines = value_lines({"parameters": {}, "adequacy": {"leak": stands}, "free": ["Cd"]})
    assert lines == ["  " + text]
    none = leak.test(*_problem(0, 0.0)[:2], PAR, TC, ("c1", "c2"))
    assert leak.summary(none, ("Cd", "u0_1")).startswith("Leak: none seen")
    assert "nulls" in leak.summary(none, ("Cd", "u0_1"))
    assert value_lines({"parameters": {}, "adequacy": {"leak": none}, "free": ["Cd"]}) == []


def test_a_chamber_at_the_atmosphere_gets_no_estimate():
    cv, segs, _ = _problem(1, 1e-10)
    segs.p2 = np.zeros_like(segs.p2)  # chamber 2 never pressurised: its leak has no effect
    r = cv.r.copy()
    r[:, 2 * L : 3 * L] = 0.0
    q = leak.test(cv._replace(r=r), segs, PAR, TC, ("c1", "c2"))
    assert q["standard_error_kg_per_s_Pa"][1] == np.inf and q["t"][1] == 0.0
    se = q["standard_error_kg_per_s_Pa"][0]
    assert q["shown"] and abs(q["G_kg_per_s_Pa"][0] - 1e-10) < 3.5 * se
    assert "G_2 not seen" in leak.line(q)
    q["standard_error_kg_per_s_Pa"][1] = None  # as identification.json holds it
    assert "G_2 not seen" in leak.summary(q, ())
