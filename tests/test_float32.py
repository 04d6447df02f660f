"""A float32 smoke test of the rollout and its gradient: the library sets no dtype of its own,
so under ``jax.enable_x64(False)`` the whole closed loop (plant, events, controller) and its
reverse-mode gradient run in float32, finite and close to float64.

Measured (``pytest tests/test_float32.py``, default settings, the paper's scenario): 300
periods, float32 against float64, position within 6.6e-8 m, pressures within 0.18 Pa, the
gradient of the tracking loss with respect to Kp within 7.2e-7 relative. The tolerances below
are about 15 times those."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from pneuleg_jax import PAPER_GAINS, Params, Scenario, closed_loop

N = 300  # the move and most of its settling (0.3 s)
TOL_Z_M = 1e-6
TOL_P_PA = 3.0
TOL_GRAD_REL = 1e-5


def _rollout(kp):
    return closed_loop(Params(), PAPER_GAINS._replace(Kp1=kp, Kp2=kp), Scenario(), N)


def _loss(kp):
    """Mean squared distance to z_d [mm^2] over the run, and the run."""
    tr = _rollout(kp)
    return jnp.mean(((tr.z - Scenario().zd) * 1e3) ** 2), tr


def _run(dtype):
    kp = jnp.asarray(PAPER_GAINS.Kp1, dtype=dtype)
    (loss, tr), grad = jax.jit(jax.value_and_grad(_loss, has_aux=True))(kp)
    return tr, loss, grad


def test_float32_rollout_and_gradient_are_finite_and_close_to_float64():
    tr64, loss64, g64 = _run(jnp.float64)
    with jax.enable_x64(False):
        tr32, loss32, g32 = _run(jnp.float32)
    assert tr32.z.dtype == jnp.float32 and g32.dtype == jnp.float32
    for name, tol in (("z", TOL_Z_M), ("p1", TOL_P_PA), ("p2", TOL_P_PA)):
        a32 = np.asarray(getattr(tr32, name), dtype=np.float64)
        a64 = np.asarray(getattr(tr64, name))
        assert np.all(np.isfinite(a32)), name
        assert np.max(np.abs(a32 - a64)) <= tol, (name, np.max(np.abs(a32 - a64)))
    assert np.isfinite(float(g32)) and float(g64) < 0.0  # a stiffer Kp reaches z_d sooner
    assert abs(float(g32) / float(g64) - 1.0) <= TOL_GRAD_REL, (float(g32), float(g64))
    assert abs(float(loss32) / float(loss64) - 1.0) <= TOL_GRAD_REL
