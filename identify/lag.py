"""The sensor-lag test of the adequacy verdict: do the pressure readings lag the model's?

A pressure sensor, or the filter in front of its converter, with a time constant of a few ms
delays every pressure reading against the encoder's. The model has no such lag, and the fit
absorbs most of one into the valve's lag ``tau_v`` and the flow gain ``Cd``: on the randomized
benchmark (plant 26 of ``bench/identify_random.json``) a 1.9 ms lag moved ``tau_v`` by +4.5 %
and put the 95 % interval of ``Cd`` off the truth, with residuals at the noise (chi^2/dof 0.89)
and a free run that passed its test. A regression of the residuals on the model's ``dp/dt``
alone cannot tell such a lag from an exact model: the fit's other directions absorb part of
``dp/dt``, and a segment's residuals are correlated in time.

So the test adds the one parameter the alternative needs, a delay ``tau_p`` of both pressure
readings: measured ``p(t - tau_p) ~ p(t) - tau_p dp/dt``, whose Jacobian column at the optimum
is ``-w dp/dt`` of the model's pressures (``w`` the channel's weight; ``dp/dt`` by causal
differences of the fitted segments' pressures, :func:`pressure_rate`). One Gauss-Newton step
from ``tau_p = 0`` (:func:`identify.added.step`) estimates the lag with everything else
refitted, and gives its standard error. The logs show a lag the model lacks when the estimate
is both significant (``|t| > T_LAG``) and large enough to matter (``|tau_p| > LAG_MIN``).
"""

from __future__ import annotations

import numpy as np

from . import added
from .curvature import Curvature
from .segments import Segments

T_LAG = 4.0
"""|estimate| / standard error above which the lag is significant. Without a lag the ratio is
about standard normal (``tests/test_identify_lag.py``: 95 % within +-1.96 on problems built
there, open and closed loop); 4 leaves room for the heavier tail of a fitted stick-slip model.
On the 30 plants of ``bench/identify_random.json`` (2026-12-24, causal rates): the three with a
1.2 to 1.9 ms lag at t = 11.8, 14.5, 17.2 (estimates 1.11, 0.75, 1.35 ms against 1.61, 1.16,
1.87), the 20 effect-free ones within -1.61 <= t <= 2.03, the dead bands and leaks within
|t| <= 2.84. On 20 fresh plants (``bench/identify_random_seed2013.json``): both lags (2.4, 2.7
ms) at t = 40.0 and 18.9 (estimates 1.90, 1.96 ms), one dead band read as a lead (t = -5.4),
the 14 effect-free plants within -1.79 <= t <= 1.57. (With central differences, before: seed
13's lags at t = 5.0, 14.5, 8.8 and three effect-free plants at t = 12 to 35, the closed
loop's answer to the noise; seed 2013's lags at 40.3 and 18.5.)"""
LAG_MIN = 0.5e-3  # s: a smaller lag is not flagged, however significant
LAG_LARGE = 5e-3
"""A lag above this [s] is said to be more likely a fit that is off than a sensor's: on the
randomized benchmarks the sensor lags of 1.2 to 2.7 ms read 0.75 to 2.1 ms, and the two
effect-free plants whose poor fits the test refused (seed 13's 7 and 12, until the rates were
made causal on 2026-12-24) read 11 and 8.8 ms."""


def pressure_rate(p: np.ndarray, mask: np.ndarray, Tc: float) -> np.ndarray:
    """``dp/dt`` (S, L) of the segments' pressures ``p`` (S, L) sampled every ``Tc``, from each
    row and the rows before it only: second-order backward differences ``(3 p_k - 4 p_(k-1) +
    p_(k-2)) / (2 Tc)``, first-order at a segment's second row, 0 at its first and on padded
    rows.

    Causal, because in a closed loop a row's command answers that row's pressure noise, and the
    model's next pressures answer the command: a difference that reaches forward (central ones,
    before 2026-12-24) correlates the column with the residuals' own noise and reads it as a
    lag. Seed 13's effect-free plants 7 and 12 of ``bench/identify_random.json`` (logs cut from
    closed-loop steps, valves chattering on the noise) read 10.8 and 8.8 ms at t = 31 and 14
    so; ``tests/test_identify_lag.py`` has such a loop."""
    m = np.asarray(mask) > 0
    one = m[:, 1:] & m[:, :-1]
    two = one[:, 1:] & m[:, :-2]
    d = np.zeros(p.shape)
    d[:, 1:] = np.where(one, p[:, 1:] - p[:, :-1], 0.0)
    d[:, 2:] = np.where(two, 1.5 * p[:, 2:] - 2.0 * p[:, 1:-1] + 0.5 * p[:, :-2], d[:, 2:])
    return d / Tc


def test(cv: Curvature, segs: Segments, Tc: float) -> dict:
    """The pressure readings' lag against the model at the fit ``cv`` (its residuals and
    Jacobians): estimate [s], standard error, ``t`` and whether the logs show it (module
    docstring)."""
    assert cv.r is not None
    L = segs.z.shape[1]
    mask = np.asarray(segs.mask)
    weight = np.asarray(segs.weight)
    model = added.fitted(cv, segs)  # the fitted z [m] and pressures [Pa]
    col = np.zeros(cv.r.shape)
    for k in (1, 2):
        w = weight[:, k : k + 1]
        col[:, k * L : (k + 1) * L] = -w * pressure_rate(model[k], mask, Tc) * mask
    dx, cov, _ = added.step(cv, segs, col[..., None])
    var = float(cov[0, 0])
    tau = float(dx[-1])
    se = float(np.sqrt(max(var, 0.0)))
    t = tau / se if se > 0 else 0.0
    shown = abs(t) > T_LAG and abs(tau) > LAG_MIN
    return {
        "lag_s": tau,
        "standard_error_s": se,
        "t": t,
        "shown": bool(shown),
        "thresholds": {"t": T_LAG, "lag_s": LAG_MIN},
    }


def line(q: dict) -> str:
    """The verdict's sentence for a lag the logs show."""
    how = "lag" if q["lag_s"] > 0 else "lead"
    text = (
        f"the pressure readings {how} the model's by {abs(q['lag_s']) * 1e3:.2g} ms"
        f" (+-{q['standard_error_s'] * 1e3:.2g} ms, t = {q['t']:.3g}): a sensor or filter lag"
        " the model does not have"
    )
    if abs(q["lag_s"]) > LAG_LARGE:
        text += (
            f", or, beyond {LAG_LARGE * 1e3:g} ms, more likely a fit that is off (the valve's lag"
            " or flow gain: compare them with the valve's datasheet)"
        )
    return text
