"""A parameter the model lacks, estimated at the fit by one Gauss-Newton step.

The adequacy tests that name an effect (:mod:`identify.lag`, :mod:`identify.leak`) add the
parameters their alternative needs, as Jacobian columns ``cols`` (S, 3 L + 3, m) at the optimum
and at zero, beside the fitted globals and every segment's locals (all eliminated as in
:mod:`identify.curvature`). One Gauss-Newton step from zero estimates the added parameters
with everything else refitted; the cluster-robust variance over segments (at least the
Gauss-Newton one) gives their covariance. At the optimum of the model without them the step
is a score (Lagrange multiplier) test: whatever the columns, without the effect the estimate
is noise of that covariance; the columns' accuracy only decides how much of an effect it sees.
That holds where the columns do not depend on the noise. Under a controller they do (it feeds
the readings back into the voltages the segments replay), and where a controller holds the
chambers the leak test sees a leak that is not there (:mod:`identify.leak`, "Where it is
wrong").
"""

from __future__ import annotations

import numpy as np

from .curvature import Curvature, schur
from .normal import local_gn_step
from .segments import Segments, n_real_segments


def fitted(cv: Curvature, segs: Segments) -> list[np.ndarray]:
    """The fitted segments' ``z p1 p2`` (S, L) each [m, Pa gauge] at the optimum of ``cv``:
    measured plus residual over weight (the measured values on padded rows)."""
    assert cv.r is not None
    L = segs.z.shape[1]
    weight = np.asarray(segs.weight)
    return [np.asarray(getattr(segs, c)) + cv.r[:, k * L : (k + 1) * L] / weight[:, k : k + 1]
            for k, c in enumerate(("z", "p1", "p2"))]  # fmt: skip


def after_step(r, Jg, Jl, step: np.ndarray) -> np.ndarray:
    """The linearised residuals (S, R) after the globals' step ``step`` (n,), each segment's
    locals refitted to it (:func:`identify.normal.local_gn_step` with the globals held)."""
    r1 = r + np.einsum("sri,i->sr", Jg, step)
    return r1 + np.einsum("sri,si->sr", Jl, np.asarray(local_gn_step(r1, Jl)))


def step(
    cv: Curvature, segs: Segments, cols: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The Gauss-Newton step ``(n + m,)`` from the fit ``cv`` with the ``m`` added parameters'
    columns ``cols`` (S, R, m), the fitted globals first, the added parameters' covariance
    (m, m) (module docstring), and the globals' step ``(n,)`` without them (not quite zero
    where the fit stopped short of the optimum or the cost is not smooth: the added
    parameters' own share of the globals' step is the difference)."""
    r, Jg, Jl = cv.r, cv.Jg, cv.Jl
    assert r is not None and Jg is not None and Jl is not None
    m = cols.shape[-1]
    J = np.concatenate([Jg, cols], axis=-1)
    n_seg = n_real_segments(segs)
    S, g, _ = schur(r, J, Jl, n_seg)
    S_inv = np.linalg.pinv(S)
    g_sum = g.sum(axis=0)
    dx = -S_inv @ g_sum
    n = Jg.shape[-1]
    dx0 = -np.linalg.pinv(S[:n, :n]) @ g_sum[:n]
    # The robust variance from the scores after the step: at zero a real effect gives every
    # segment's score a share of the signal, and the variance would grow with the effect.
    _, _, meat = schur(after_step(r, J, Jl, dx), J, Jl, n_seg)
    robust = (S_inv @ meat @ S_inv)[-m:, -m:]
    gn = cv.s2 * S_inv[-m:, -m:]
    return dx, _at_least(robust, gn), dx0


def _at_least(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """A covariance at least ``a`` and at least ``b`` in every direction: ``a`` with its
    eigenvalues relative to ``b`` raised to 1 (for one parameter, the larger variance)."""
    ev, V = np.linalg.eigh(b)
    ev = np.maximum(ev, 1e-300)
    W = V / np.sqrt(ev)  # W^T b W = I
    A = W.T @ a @ W
    f, U = np.linalg.eigh(0.5 * (A + A.T))
    Wi = V * np.sqrt(ev)  # W^-T
    M = Wi @ U
    return M @ np.diag(np.maximum(f, 1.0)) @ M.T
