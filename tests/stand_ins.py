"""Stand-ins the identification's unit tests build their problems from (not the identifier's
own types, which hold more than the code under test reads)."""

import numpy as np


class SegmentFields:
    """The fields of ``identify.segments.Segments`` that ``identify.lag`` and ``identify.leak``
    read: the segments' measured ``z p1 p2`` (S, L), ``mask`` (S, L), ``weight`` (S, 3), and a
    ``log_index`` (every segment real)."""

    def __init__(self, z, p1, p2, mask, weight):
        self.z, self.p1, self.p2, self.mask, self.weight = z, p1, p2, mask, weight
        self.log_index = np.zeros(len(z), int)


def sinusoids(rng, t, f_hz, amplitude, n=4):
    """A random smooth signal at the times ``t``: ``n`` sinusoids of frequencies drawn in
    ``f_hz`` (lo, hi), amplitudes in ``amplitude`` (lo, hi), random phases."""
    f = rng.uniform(*f_hz, n)
    a = rng.uniform(*amplitude, n)
    ph = rng.uniform(0, 2 * np.pi, n)
    return np.sum(a[:, None] * np.sin(2 * np.pi * f[:, None] * t[None] + ph[:, None]), 0)


def dense_fit(r0, Jg, Jl):
    """The linear least-squares fit of globals and every segment's locals to the residuals
    ``r0`` (S, R) of Jacobians ``Jg`` (S, R, n) and ``Jl`` (S, R, N_LOCAL), as one dense
    problem (numpy, not the identifier's Schur complement): ``(residuals (S, R), globals (n,),
    the dense Jacobian (S R, n + S N_LOCAL))``."""
    S, R, n = Jg.shape
    k = Jl.shape[-1]
    A = np.zeros((S * R, n + S * k))
    A[:, :n] = Jg.reshape(S * R, n)
    for s in range(S):
        A[s * R : (s + 1) * R, n + s * k : n + (s + 1) * k] = Jl[s]
    x, *_ = np.linalg.lstsq(A, -r0.ravel(), rcond=None)
    return (r0.ravel() + A @ x).reshape(S, R), x[:n], A
