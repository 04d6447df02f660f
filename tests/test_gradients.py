"""Reverse-mode gradients of trajectory losses against central finite differences, with respect
to every plant parameter (and every gain in closed loop), at ordinary and awkward points.

Compared as log-sensitivities ``x_i dL/dx_i`` (``dL/dx_i`` times 1 J for the offsets ``dE``,
which are 0): ``|ad - fd| <= 1e-5 max_j |fd_j|``. The finite differences use a relative step
of 1e-6, whose truncation and round-off error are both about 1e-8 of the largest sensitivity
here; the tolerance leaves two decades for the integrator's own non-smoothness (the event
locations are smooth in the parameters; the rare repaired missed events are not)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pneuleg_jax as pj

P, G, SC = pj.Params(), pj.PAPER_GAINS, pj.PAPER_SCENARIO
RTOL = 1e-5


def _scales(tree):
    return type(tree)(*[abs(float(v)) if float(v) != 0.0 else 1.0 for v in tree])


def _check(loss, tree):
    """Compare jax.grad(loss)(tree) with central differences on every leaf."""
    grad = jax.grad(loss)(tree)
    f = loss
    scales = _scales(tree)
    ad, fd = [], []
    for i, name in enumerate(tree._fields):
        h = 1e-6 * scales[i]
        up = tree._replace(**{name: tree[i] + h})
        dn = tree._replace(**{name: tree[i] - h})
        fd.append(float(f(up) - f(dn)) / (2 * h) * scales[i])
        ad.append(float(grad[i]) * scales[i])
    ad, fd = np.array(ad), np.array(fd)
    assert np.all(np.isfinite(ad))
    bound = RTOL * np.max(np.abs(fd))
    bad = {n: (a, d) for n, a, d in zip(tree._fields, ad, fd, strict=True) if abs(a - d) > bound}
    assert not bad, f"ad vs fd beyond {bound:.3g}: {bad}"
    return ad


@jax.jit
def _closed_loss(p, g):
    tr = pj.closed_loop(p, g, SC, 150)
    return (
        jnp.mean((tr.z - SC.zd) ** 2) * 1e6
        + jnp.mean((tr.p1 - SC.p1d) ** 2 + (tr.p2 - SC.p2d) ** 2) * 1e-10
    )


N_OPEN = 200


@jax.jit
def _open_loss(p, u1, u2, z0, p10, p20):
    tr = pj.open_loop(p, u1, u2, 1e-3, z0, p10, p20)
    return jnp.mean(tr.z**2) * 1e4 + jnp.mean(tr.p1**2 + tr.p2**2) * 1e-11


def _check_open(u1, u2, z0, p10, p20):
    """One compiled loss (and gradient) for every open-loop case: the data are arguments."""
    args = (jnp.full(N_OPEN + 1, u1), jnp.full(N_OPEN + 1, u2), z0, p10, p20)
    tr = pj.open_loop(P, *args[:2], 1e-3, *args[2:])
    _check(lambda p: _open_loss(p, *args), P)
    return tr


@pytest.mark.parametrize(
    "kp_scale",
    # saturated: 86 s of the suite's 16 min on 2 cores (2026-12-25), kept for `make test-slow`
    [pytest.param(1.0, id="ordinary"), pytest.param(3.0, id="saturated", marks=pytest.mark.slow)],
)
def test_closed_loop_gradients(kp_scale):
    """The paper's move (0.15 s) with the paper's gains, and with 3x Kp so that valve 2
    saturates at 10 V for the first periods."""
    g = G._replace(Kp1=G.Kp1 * kp_scale, Kp2=G.Kp2 * kp_scale)
    if kp_scale > 1:
        assert float(pj.closed_loop(P, g, SC, 150).u2.max()) == 10.0
    _check(lambda p: _closed_loss(p, g), P)
    grads_g = _check(lambda gg: _closed_loss(P, gg), g)
    assert np.all(np.abs(grads_g) > 0)  # every gain (and Tc) acts on this loss


def test_gradients_at_a_stop():
    """Driven down into the bottom stop and pressed there for most of the run."""
    tr = _check_open(6.5, 3.5, 0.02, 0.2e6, 0.2e6)
    assert np.sum(np.asarray(tr.z) == 0.0) > 50


def test_gradients_while_stuck():
    """Both chambers filled slowly, in proportion to their volumes: the force stays under F_s
    and the piston never moves while the pressures rise by 60 kPa."""
    tr = _check_open(5.1, 5.0675, 0.1, 0.25e6, 0.2576e6)
    assert bool(tr.stuck.all()) and float(tr.p1[-1] - tr.p1[0]) > 5e4


def test_gradients_at_supply_pressure():
    """Lower chamber filled to the supply at the bottom stop, held there by the upper chamber at
    supply pressure with its valve slightly open to the supply: p_d/p_u -> 1 in both for most of
    the run, through the laminar end of the flow law. (Not exactly at the null: there the port
    switches between supply and exhaust, a true kink of the plant in u0.)"""
    tr = _check_open(P.u0 + 0.05, 8.0, 0.0, P.ps, 0.1e6)
    assert bool(tr.stuck.all()) and float(tr.z.max()) == 0.0
    assert abs(float(tr.p2[-1]) - P.ps) < 0.001 * (P.ps + 101325.0)  # inside the laminar band
