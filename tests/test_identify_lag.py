"""The pressure-lag test of the adequacy verdict (``identify.lag``) on problems built here.

The fixture is not the identifier's model: each segment's pressures are random sums of
sinusoids, read through a first-order sensor lag (the test's alternative is a pure delay),
with white noise; the "fit" is a dense least-squares projection (numpy, not the Schur
complement the module uses) onto per-segment offsets and a gain per channel.
"""

import numpy as np
import pytest
from stand_ins import SegmentFields, dense_fit, sinusoids

from identify import added, lag
from identify.curvature import Curvature
from identify.segments import N_LOCAL

TC = 1e-3
S, L = 40, 50
SIGMA_P = 1e3  # Pa


def _signal(rng, t):
    """A random smooth pressure [Pa]: four sinusoids of 2..40 Hz about 0.3 MPa."""
    return 3e5 + sinusoids(rng, t, (2.0, 40.0), (2e3, 2e4))


def _lagged(p_fine, dt, tau):
    """``p_fine`` read through a first-order lag of time constant ``tau`` (exact per step)."""
    if tau == 0:
        return p_fine
    a = np.exp(-dt / tau)
    out = np.empty_like(p_fine)
    out[0] = p_fine[0]
    for k in range(1, len(p_fine)):
        out[k] = a * out[k - 1] + (1 - a) * p_fine[k]
    return out


def _closed_loop(rng, ref, gain):
    """A pressure held on the smooth ``ref`` (L,) by a loop that answers each row's reading,
    noise included: ``p_(k+1) = ref_(k+1) + (1 - gain) (p_k - ref_k) - gain e_k``. Returns
    ``(p, its readings p + e)``: the model given the recorded commands is ``p`` exactly."""
    e = rng.normal(0.0, SIGMA_P, len(ref))
    p = ref.copy()
    for k in range(len(ref) - 1):
        p[k + 1] = ref[k + 1] + (1 - gain) * (p[k] - ref[k]) - gain * e[k]
    return p, p + e


def _problem(seed: int, tau: float, gain: float = 0.0):
    """Segments, residuals and Jacobians at the least-squares fit of the no-lag model; ``gain``
    > 0: no lag, the pressures held in a closed loop on noisy readings (:func:`_closed_loop`)."""
    rng = np.random.default_rng(seed)
    sub = 20  # the sensor's filter runs on a finer grid than the samples
    model = np.zeros((2, S, L))
    meas = np.zeros((2, S, L))
    for c in range(2):
        for s in range(S):
            t_fine = np.arange(-200 * sub, L * sub) * TC / sub  # a settled filter at row 0
            p = _signal(rng, t_fine)
            model[c, s] = p[200 * sub :: sub]
            meas[c, s] = _lagged(p, TC / sub, tau)[200 * sub :: sub]
            if gain > 0:
                model[c, s], meas[c, s] = _closed_loop(rng, model[c, s], gain)
    if gain == 0:
        meas += rng.normal(0.0, SIGMA_P, meas.shape)
    mask = np.ones((S, L))
    mask[-1, L // 2 :] = 0.0  # one padded tail
    w = np.full((S, 3), 1.0 / SIGMA_P)
    w[:, 0] = 1e5
    R = 3 * L + 3
    # Globals: a gain on each channel; locals: an offset of each channel per segment.
    Jg = np.zeros((S, R, 2))
    Jl = np.zeros((S, R, N_LOCAL))
    r0 = np.zeros((S, R))
    for c in range(2):
        rows = slice((c + 1) * L, (c + 2) * L)
        Jg[:, rows, c] = model[c] * w[:, c + 1 : c + 2] * mask * 1e-3
        Jl[:, rows, 2 + c] = w[:, c + 1 : c + 2] * mask
        r0[:, rows] = (model[c] - meas[c]) * w[:, c + 1 : c + 2] * mask
    # The fit of the no-lag model: a dense least-squares projection.
    r, _, _ = dense_fit(r0, Jg, Jl)
    fitted = model.copy()  # the fitted model's pressures: measured + residual / weight
    fitted[0] = meas[0] + r[:, L : 2 * L] / w[:, 1:2]
    fitted[1] = meas[1] + r[:, 2 * L : 3 * L] / w[:, 2:3]
    segs = SegmentFields(np.zeros((S, L)), meas[0], meas[1], mask, w)
    dof = int(2 * mask.sum()) - 2 - 2 * S
    cv = Curvature(np.eye(2), np.eye(2), float(np.sum(r**2)) / dof, dof, 0, r, Jg, Jl)
    return cv, segs


def test_pressure_rate_is_exact_for_a_parabola_causal_and_zero_on_padding():
    mask = np.ones((2, 6))
    mask[1, 4:] = 0
    t = np.arange(6) * TC
    p = np.tile(3.0 + 2.0 * t + 500.0 * t**2, (2, 1))
    d = lag.pressure_rate(p, mask, TC)
    np.testing.assert_allclose(d[0, 2:], 2.0 + 1000.0 * t[2:])
    np.testing.assert_allclose(d[0, 1], 2.0 + 500.0 * TC)  # first order: the interval's middle
    assert d[0, 0] == 0.0 and np.all(d[1, 4:] == 0.0)
    later = p.copy()
    later[:, 3:] += 1.0  # a row's rate does not see the rows after it
    np.testing.assert_array_equal(lag.pressure_rate(later, mask, TC)[:, :3], d[:, :3])


def test_the_step_leaves_residuals_orthogonal_to_every_column():
    cv, segs = _problem(0, 2e-3)
    step = np.array([0.3, -0.2])
    r1 = added.after_step(cv.r, cv.Jg, cv.Jl, step)
    # the locals refitted: each segment's residuals orthogonal to its locals' columns, to the
    # 1e-9 ridge on their normal matrix (a relative 2e-5 of its diagonal here)
    scale = np.linalg.norm(cv.Jl, axis=1) * np.linalg.norm(r1, axis=1)[:, None] + 1e-300
    assert np.max(np.abs(np.einsum("sri,sr->si", cv.Jl, r1)) / scale) < 1e-5
    # and the residuals no larger than those of a dense least-squares refit of the locals
    for s in range(0, S, 7):
        a = cv.Jl[s][:, 2:4]
        b = cv.r[s] + cv.Jg[s] @ step
        best = b - a @ np.linalg.lstsq(a, b, rcond=None)[0]
        assert np.linalg.norm(r1[s]) <= np.linalg.norm(best) * (1 + 1e-9)


@pytest.mark.parametrize("tau", [1e-3, 2e-3, 3e-3])
def test_a_first_order_sensor_lag_is_shown_and_estimated(tau):
    cv, segs = _problem(1, tau)
    q = lag.test(cv, segs, TC)
    assert q["shown"], q
    # a first-order lag reads as a delay of its time constant for signals slower than it
    assert abs(q["lag_s"] - tau) < 0.15 * tau, q
    assert q["standard_error_s"] < 0.1 * tau


def test_no_lag_is_shown_where_there_is_none_and_the_errors_are_honest():
    ts = [lag.test(*_problem(seed, 0.0), TC)["t"] for seed in range(40)]
    assert not any(abs(t) > lag.T_LAG for t in ts), ts
    # about 95 % within +-1.96 if the standard error is right (binomial: 34..40 of 40)
    assert 34 <= sum(abs(t) <= 1.96 for t in ts) <= 40, ts


@pytest.mark.parametrize("gain", [0.3, 0.7])
def test_no_lag_is_shown_in_a_closed_loop_whose_commands_answer_the_noise(gain):
    # Each row's noise moves the model's next pressures: central differences read it as a lag
    # (t of 1.9 to 5.1 at gain 0.3, 4.8 to 8.5 at 0.7 on these problems); a causal rate does not.
    ts = [lag.test(*_problem(seed, 0.0, gain), TC)["t"] for seed in range(20)]
    assert not any(abs(t) > lag.T_LAG for t in ts), ts
    assert abs(np.mean(ts)) < 3.0 / np.sqrt(len(ts)), ts  # unbiased: mean of N(0, 1) draws


def test_a_lag_too_large_for_a_sensor_is_said_to_be_more_likely_the_fit():
    q = {"lag_s": 2e-3, "standard_error_s": 1e-4, "t": 20.0}
    assert "sensor or filter lag" in lag.line(q) and "fit that is off" not in lag.line(q)
    big = q | {"lag_s": 2.0 * lag.LAG_LARGE}
    assert "more likely a fit that is off" in lag.line(big)
