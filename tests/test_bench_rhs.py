"""The three right-hand sides the benchmark (``bench/compare.py``) races agree at random states.

- JAX's exact plant (:func:`pneuleg_jax.plant.rhs`) against the independent NumPy reference
  (``tests/reference.py``, the SciPy contender's right-hand side), sliding states: the same
  equations written twice, so they agree to rounding.
- The smoothed plant of :mod:`tune.smooth` evaluated by JAX and by CasADi (the CasADi contender):
  one source through the :mod:`tune.xp` shim, so they agree to rounding.
- How smooth relates to exact: the smoothed plant replaces the Coulomb term ``F_c d`` by
  ``F_c tanh(v / v_eps)`` and the stops by springs acting only past them; everything else is the
  same equation. Inside the stroke and sliding with ``|v| >> v_eps`` the two differ only in
  ``dv/dt``, by ``F_c (1 - tanh(|v| / v_eps)) / m <= 2 F_c exp(-2 |v| / v_eps) / m`` (from
  ``1 - tanh x = 2 / (exp(2x) + 1)``), which the test asserts. Near ``v = 0`` (sticking) and at
  the stops they are different models; the benchmark reports the accuracy that costs.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference

import pneuleg_jax as pj
from pneuleg_jax import plant
from pneuleg_jax.constants import P_ATM
from pneuleg_jax.flow import flow_law
from tune import smooth
from tune.crosscheck import casadi_rhs

P = pj.Params()
ST = pj.Settings()
PS_ABS = P.ps + P_ATM
N_STATES = 200


def _random_states(rng: np.random.Generator, n: int, v_min: float) -> np.ndarray:
    """``(n, 8)`` rows ``z v p1 p2 xv1 xv2 u1 u2`` inside the stroke, sliding (``|v| >= v_min``),
    absolute pressures from below the atmosphere to above the supply, spools open either way."""
    z = rng.uniform(0.005, P.s - 0.005, n)
    v = rng.choice([-1.0, 1.0], n) * rng.uniform(v_min, 1.0, n)
    p1, p2 = rng.uniform(0.5 * P_ATM, 1.1 * PS_ABS, (2, n))
    xv = rng.choice([-1.0, 1.0], (2, n)) * rng.uniform(1e-5, 4e-3, (2, n))
    u = rng.uniform(0.0, 10.0, (2, n))
    return np.column_stack([z, v, p1, p2, xv[0], xv[1], u[0], u[1]])


@jax.jit
def _jax_exact_batch(rows):
    x = plant.Continuous(*(rows[:, i] for i in range(6)))
    law = flow_law(P, ST.flow, ST.pr_lam)
    stuck = jnp.zeros(rows.shape[0], bool)
    dx = plant.rhs(x, stuck, jnp.sign(rows[:, 1]), rows[:, 6], rows[:, 7], P, law, ST)
    return jnp.stack(dx, axis=1)


def _jax_exact(rows: np.ndarray) -> np.ndarray:
    """``(n, 6)`` rates of JAX's exact plant, sliding in the direction of ``v``."""
    return np.asarray(_jax_exact_batch(jnp.asarray(rows)))


def _reference_rhs(row: np.ndarray) -> np.ndarray:
    """The reference's ``[dz, dv, dp1, dp2]`` at ``t = t_ref`` of a valve segment whose spools
    are at ``xv`` heading to ``Kv (u - u0)``, and the spool rates of its exact solution."""
    ref_p = reference._full_params({})
    rp = reference._Plant(ref_p, "iso6358", ST.pr_lam, 1e-10, 1e-10, "Radau")
    xss = tuple(P.Kv * (u - P.u0) for u in row[6:8])
    side = tuple(int(np.sign(xv)) for xv in row[4:6])
    seg = reference._ValveSegment(t_ref=0.0, xv0=(row[4], row[5]), xss=xss, side=side)
    f = rp.rhs(reference._Mode(int(np.sign(row[1]))), seg)
    dy = f(0.0, row[:4])
    dxv = [(xss[i] - row[4 + i]) / P.tau_v for i in (0, 1)]
    return np.concatenate([dy, dxv])


# Rate scales: 1 m/s, 1000 m/s^2, 1e9 Pa/s, 1 m/s for the spools (rounding is relative to these).
SCALES = np.array([1.0, 1e3, 1e9, 1e9, 1.0, 1.0])


def test_exact_jax_rhs_matches_numpy_reference():
    rng = np.random.default_rng(7)
    rows = _random_states(rng, N_STATES, v_min=1e-4)
    a = _jax_exact(rows)
    b = np.array([_reference_rhs(row) for row in rows])
    worst = float(np.max(np.abs(a - b) / (np.abs(b) + 1e-6 * SCALES)))
    assert worst < 1e-12, worst


def _casadi_smooth(f, row: np.ndarray) -> np.ndarray:
    return np.asarray(f(row[:6], row[6:8])).ravel()


def _jax_smooth(rows: np.ndarray, sm: smooth.Smoothing) -> np.ndarray:
    """``(n, 6)`` rates of the smoothed plant, JAX backend."""
    f = jax.jit(
        lambda r: jnp.stack(
            smooth.rhs(tuple(r[:, i] for i in range(6)), r[:, 6], r[:, 7], P, sm), axis=1
        )
    )
    return np.asarray(f(jnp.asarray(rows)))


def test_smoothed_rhs_jax_matches_casadi():
    """Same source, two backends: including slow pistons and positions past the stops."""
    sm = smooth.Smoothing()
    f = casadi_rhs(P, sm)
    rng = np.random.default_rng(8)
    rows = _random_states(rng, N_STATES, v_min=0.0)
    rows[: N_STATES // 4, 1] *= 1e-2  # |v| ~ v_eps: the tanh's steep part
    rows[N_STATES // 4 : N_STATES // 2, 0] = rng.choice([-1e-4, P.s + 1e-4], N_STATES // 4)
    a = _jax_smooth(rows, sm)
    b = np.array([_casadi_smooth(f, row) for row in rows])
    worst = float(np.max(np.abs(a - b) / (np.abs(b) + 1e-9 * SCALES)))
    assert worst < 1e-12, worst


@pytest.mark.parametrize("v_min", [0.03, 0.1])
def test_smoothed_matches_exact_away_from_rest_and_stops(v_min):
    """At ``|v| >= v_min >> v_eps`` inside the stroke: equal except ``dv/dt``, which differs by
    at most ``2 F_c exp(-2 |v| / v_eps) / m`` (module docstring) plus rounding."""
    sm = smooth.Smoothing()
    rng = np.random.default_rng(9)
    rows = _random_states(rng, N_STATES, v_min=v_min)
    a, b = _jax_smooth(rows, sm), _jax_exact(rows)
    others = [0, 2, 3, 4, 5]
    np.testing.assert_allclose(a[:, others], b[:, others], rtol=1e-11, atol=1e-6)
    bound = 2.0 * P.Fc * np.exp(-2.0 * np.abs(rows[:, 1]) / sm.v_eps) / P.m
    assert np.all(np.abs(a[:, 1] - b[:, 1]) <= bound + 1e-9 * np.maximum(np.abs(b[:, 1]), 1.0))
