"""Tuning a hop: the thrust ``(a_T, T_T)`` for a target apex height with the least air per hop,
no bottoming, by gradient through the hybrid rollout (issue 15, "Tuning a hop").

For a measured hop (:class:`HopMeasure`: the foot's apex height, the air used and the piston's
highest position in stance, of the hop the caller's ``measure`` picks, e.g. the last of a
settled cycle), over the plant samples ``i`` (the nominal plant alone, or robustly ``n``
plants with ``F_c F_s B_v p_s`` within +-20 %, :func:`plant_samples`; their measures one
``vmap``, their Jacobians under ``lax.map``):

    minimise    mean_i air_i
    subject to  mean_i apex_i = target,   z_max_i <= s - margin,   A_MIN <= a_T <= 1

The problem is solved reduced to one dimension, because with two free variables the apex
condition is a narrow curved valley in which a general solver (an augmented Lagrangian on
L-BFGS, :mod:`tune.optimize`, tried first) stalls far from the optimum:

- *on target*: for a given ``a_T``, Newton's method in ``ln T_T`` on ``mean apex - target``
  (the derivative by ``jax`` through the rollout) to :data:`APEX_TOL`;
- *least air*: along that curve the reduced gradient ``dJ/da = J_a - J_T apex_a / apex_T``
  (implicit function theorem, every partial by ``jax``); its zero is bracketed and bisected
  in ``[A_MIN, 1]``; where the end ``a_T = 1`` still descends, it is the optimum;
- *no bottoming*: if the least-air point bottoms out in any sample, ``a_T`` is raised (a
  shorter thrust) by bisection to the lowest value whose hops keep the margin.

The thrust must be the continuous one of :mod:`pneuleg_jax.hop_controller`
(``whole_periods=False``) inside ``measure``, or the gradient in ``T_T`` is zero almost
everywhere (HOPPING.md); the caller re-measures the result with whole periods.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pneuleg_jax.hop_params import Body, Hop, HopShape
from pneuleg_jax.hopping import hop_rollout
from pneuleg_jax.params import Gains, Params
from pneuleg_jax.settings import DEFAULT_SETTINGS, Settings

VARY = ("Fc", "Fs", "Bv", "ps")
"""What the robust tuning varies (friction and supply pressure)."""
SPREAD = 0.2
"""Half-width of the robust samples' uniform spread, relative."""
A_MIN = 0.02
"""The smallest thrust amplitude the tuning may choose."""
APEX_TOL = 1e-5
"""[m] How close to the target Newton's method brings the (mean) apex."""


class HopMeasure(NamedTuple):
    """What the tuning needs of one hop (SI)."""

    apex: jnp.ndarray  # foot apex height [m]
    air: jnp.ndarray  # air used by the hop (any fixed unit: only compared)
    z_max: jnp.ndarray  # highest piston position in stance [m] (bottoming at s)


MeasureFn = Callable[[Hop, Params], HopMeasure]
"""``measure(hop, p) -> HopMeasure``: JAX-traceable in both (``vmap`` over ``p``)."""


def plant_samples(
    p: Params, n: int, seed: int, spread: float = SPREAD, vary: Sequence[str] = VARY
) -> Params:
    """``n`` plants (a batched :class:`Params`, leading axis ``n``) with each field of ``vary``
    drawn uniformly in ``[1 - spread, 1 + spread]`` times its nominal value, independently."""
    rng = np.random.default_rng(seed)
    fields = {}
    for name in Params._fields:
        base = float(getattr(p, name))
        if name in vary:
            fields[name] = base * rng.uniform(1.0 - spread, 1.0 + spread, n)
        else:
            fields[name] = np.full(n, base)
    return Params(**{k: jnp.asarray(v) for k, v in fields.items()})


def batched(measure: MeasureFn, samples: Params | None, p: Params) -> Callable[[Hop], HopMeasure]:
    """``hop -> HopMeasure`` with a leading sample axis: the nominal plant alone (one sample)
    when ``samples`` is None, else ``measure`` vmapped over the plants."""
    if samples is None:
        return lambda hop: jax.tree.map(lambda a: jnp.asarray(a)[None], measure(hop, p))
    return lambda hop: jax.vmap(lambda q: measure(hop, q))(samples)


HOP_K = 2
"""The hop the tuning measures by default: the second after the drop (the first starts from
the release's state, not the cycle's)."""


def hop_measure(traj, k: int, g: float) -> HopMeasure:
    """Hop ``k`` (1-based: touchdown ``k`` to touchdown ``k + 1``, HOPPING.md) of a
    :class:`pneuleg_jax.hopping.HopTrajectory`, traceable (``jit``, ``vmap``, ``grad``): the
    foot's apex of flight ``k`` as :mod:`pneuleg_jax.hopping_measures` locates it (from the last
    rising sample, ``h + u^2 / 2 g``), the air let in from touchdown ``k`` to touchdown
    ``k + 1`` and the highest ``z`` of stance ``k``. NaN where the horizon ends before
    touchdown ``k + 1``."""
    n = jnp.arange(traj.t.shape[-1])
    c = traj.contact
    td = jnp.concatenate([c[:1], c[1:] & ~c[:-1]])  # first stance sample of each touchdown
    n_td = jnp.cumsum(td)  # touchdowns so far
    stance = c & (n_td == k)
    flight = ~c & (n_td == k)
    complete = jnp.any(n_td == k + 1)
    vf = traj.w + traj.v
    first = jnp.min(jnp.where(flight, n, n.size - 1))
    idx = jnp.max(jnp.where(flight & (vf >= 0.0), n, first))
    up = jnp.maximum(vf[idx], 0.0)
    apex = traj.h_f[idx] + up * up / (2.0 * g)
    i0 = jnp.argmax(n_td == k)
    i1 = jnp.argmax(n_td == k + 1)
    air = traj.air[i1] - traj.air[i0]
    z_max = jnp.max(jnp.where(stance, traj.z, -jnp.inf))
    nan = jnp.nan
    return HopMeasure(*(jnp.where(complete, q, nan) for q in (apex, air, z_max)))


def rollout_measure(
    body: Body,
    g: Gains,
    shape: HopShape,
    n_periods: int,
    k: int = HOP_K,
    st: Settings = DEFAULT_SETTINGS,
) -> MeasureFn:
    """``measure(hop, p)``: hop ``k`` (:func:`hop_measure`) of the hybrid rollout
    (:func:`pneuleg_jax.hopping.hop_rollout`, the continuous thrust) of ``n_periods`` periods
    from the release. ``hop.p2f`` must be a number."""

    def measure(hop: Hop, p: Params) -> HopMeasure:
        traj = hop_rollout(p, body, g, hop, shape, n_periods, st, False)
        return hop_measure(traj, k, p.g)

    return measure


def horizon(target: float, Tc: float, g: float = 9.81) -> int:
    """Periods that hold the fall from ``target`` [m] and one hop to the next touchdown with
    room to spare: the fall, a generous 0.2 s stance and a flight of twice the fall, times 1.3."""
    fall = float(np.sqrt(2.0 * target / g))
    return int(np.ceil((fall + 0.2 + 2.0 * fall) * 1.3 / Tc))


def cycle_measure(
    body: Body, g: Gains, shape: HopShape, target: float, st: Settings = DEFAULT_SETTINGS
) -> MeasureFn:
    """``measure(hop, p)``: the first hop after a release from ``h0 = target``. The release
    state (HOPPING.md: at rest, the piston at ``z_f``, the chambers at the set points) is the
    state the flight controller brings the rig to by the apex, so a hop that returns to its
    release height is a period-1 cycle at that height: ``apex = target`` is the cycle's fixed
    point. Unlike a later hop of a drop, the first hop is smooth in the tunables (a later one
    inherits the earlier hops' whole-sample decisions, the switch's and the trigger's, and its
    apex jumps by about 1 mm where one of them moves by a sample)."""
    n = horizon(target, float(g.Tc))

    def measure(hop: Hop, p: Params) -> HopMeasure:
        traj = hop_rollout(p, body, g, hop._replace(h0=target), shape, n, st, False)
        return hop_measure(traj, 1, p.g)

    return measure


SCALES = {"a_T": 1.0, "p1f": 1e5, "z_f": 0.01, "t_d": 1e-3}
"""The tunables the reduction may free beside ``T_T``, and the unit of each step [SI]."""
BOUNDS = {"a_T": (A_MIN, 1.0), "p1f": (0.05e6, 0.45e6), "z_f": (0.01, 0.2), "t_d": (0.0, 0.05)}
"""Their box [SI] (``p1f`` gauge, below the default supply; ``z_f`` inside the stroke)."""


def with_values(hop0: Hop, p: Params, free: Sequence[str], theta, T) -> Hop:
    """``hop0`` with the free tunables ``theta`` [SI] and ``T_T = T``; ``p2f`` keeps its
    offset from ``p1f`` (the flight equilibrium ``F_c / A`` by default)."""
    kw = dict(zip(free, (theta[i] for i in range(len(free))), strict=True))
    if "p1f" in kw:
        kw["p2f"] = kw["p1f"] + (hop0.p2f - hop0.p1f)
    return hop0._replace(T_T=T, **kw)


class Point(NamedTuple):
    """One evaluation on (or near) the target curve."""

    theta: np.ndarray  # the free tunables [SI]
    T: float  # T_T [s]
    apex: float  # mean apex [m]
    air: float  # mean air
    z_max: float  # largest z_max over the samples [m]
    d_apex: np.ndarray  # d mean apex / d (theta / scale, ln T_T)
    d_air: np.ndarray  # d mean air / d (theta / scale, ln T_T)

    def reduced_gradient(self) -> np.ndarray:
        """d mean air / d (theta / scale) along the surface of constant mean apex."""
        return self.d_air[:-1] - self.d_air[-1] * self.d_apex[:-1] / self.d_apex[-1]


class HopTuning(NamedTuple):
    """What :func:`tune_hop` found."""

    hop: Hop  # the tuned hop (floats)
    start: HopMeasure  # the start's measures (per sample)
    tuned: HopMeasure  # the tuned hop's measures (per sample)
    feasible: bool  # on target and no bottoming
    evaluations: int  # value-and-Jacobian evaluations of the batched rollout
    wall_s: float  # compilation included
    history: list  # (theta, T_T, mean apex, mean air, largest z_max) of every evaluation
    on_target_start: Point | None  # the start's free tunables brought onto the target (T_T only)


def tune_hop(
    measure: MeasureFn,
    hop0: Hop,
    p: Params,
    target: float,
    *,
    free: Sequence[str] = ("a_T",),
    samples: Params | None = None,
    margin: float = 0.005,
    max_evals: int = 80,
    step_tol: float = 1e-3,
    log: Callable[[str], None] | None = None,
) -> HopTuning:
    """Tune ``T_T`` and the ``free`` tunables (of :data:`SCALES`) of ``hop0`` for the (mean)
    apex ``target`` [m] with the least (mean) air and ``margin`` [m] of stroke left in stance;
    ``samples`` (:func:`plant_samples`) makes it robust.

    The reduction (module docstring): every iterate is brought onto the target by Newton in
    ``ln T_T``; the free tunables move along the reduced gradient (projected onto
    :data:`BOUNDS`) with a backtracking line search that accepts a step only where the air falls
    and no sample bottoms out; it stops when a step below ``step_tol`` (scaled units) finds no
    descent or after ``max_evals`` evaluations."""
    if not (np.isfinite(target) and target > 0.0):
        raise ValueError(f"target apex {target!r} m: must be a height > 0")
    unknown = [f for f in free if f not in SCALES]
    if unknown:
        raise ValueError(f"free tunables {unknown}: known are {', '.join(SCALES)}")
    if not (0.0 < float(hop0.a_T) <= 1.0 and float(hop0.T_T) > 0.0):
        raise ValueError(f"start a_T {hop0.a_T!r}, T_T {hop0.T_T!r}: need 0 < a_T <= 1, T_T > 0")
    t0 = time.perf_counter()
    run = batched(measure, samples, p)
    limit = float(p.s) - margin
    scale = np.array([SCALES[f] for f in free])
    lo_b, hi_b = (np.array([BOUNDS[f][i] for f in free]) for i in (0, 1))

    def one(x, q: Params):
        m = measure(with_values(hop0, p, free, x[:-1] * scale, jnp.exp(x[-1])), q)
        v = jnp.stack([m.apex, m.air])
        return v, (v, m.z_max)

    one_jac = jax.jacfwd(one, has_aux=True)  # forward mode: one pass per column

    def means_jac(x):
        """d (mean apex, mean air) / dx, the means and the largest z_max over the samples.
        Robustly each plant's Jacobian under ``lax.map`` (the mean of the Jacobians is the
        Jacobian of the mean): the ``jacfwd`` of a ``vmap`` of the hybrid rollout over 2 plants
        took 232 s to compile and 5.5 s an evaluation, per plant under ``lax.map`` 23 s and
        0.32 s (this 2-core CPU, ``python -m bench.hop_jacobian``)."""
        if samples is None:
            return one_jac(x, p)
        d, (v, zm) = jax.lax.map(lambda q: one_jac(x, q), samples)
        return jnp.mean(d, 0), (jnp.mean(v, 0), jnp.max(zm))

    jac = jax.jit(means_jac)
    history: list = []

    def evaluate(theta: np.ndarray, T: float) -> Point:
        x = jnp.asarray(np.append(theta / scale, np.log(T)))
        d, (v, zm) = jac(x)
        d = np.asarray(d)
        pt = Point(theta, T, float(v[0]), float(v[1]), float(zm), d[0], d[1])
        history.append((theta.tolist(), T, pt.apex, pt.air, pt.z_max))
        if log:
            vals = " ".join(f"{f} {t:.5g}" for f, t in zip(free, theta, strict=True))
            log(f"  {vals} T_T {T * 1e3:.3f} ms: apex {pt.apex * 1e3:.3f} mm, air {pt.air:.5g},"
                f" z_max {pt.z_max * 1e3:.2f} mm")  # fmt: skip
        return pt

    def on_target(theta: np.ndarray, T: float) -> Point:
        pt = evaluate(theta, T)
        for _ in range(12):
            slope = pt.d_apex[-1]
            if abs(pt.apex - target) <= APEX_TOL or len(history) >= max_evals:
                break
            if not (np.isfinite(slope) and slope > 0.0):
                break  # a longer thrust no longer lifts higher
            pt = evaluate(
                theta, pt.T * np.exp(float(np.clip((target - pt.apex) / slope, -0.7, 0.7)))
            )
        return pt

    def good(q: Point) -> bool:
        return abs(q.apex - target) <= 10 * APEX_TOL and q.z_max <= limit

    start_m = jax.tree.map(np.asarray, run(hop0))
    theta0 = np.clip(np.array([float(getattr(hop0, f)) for f in free]), lo_b, hi_b)
    pt = first = on_target(theta0, float(hop0.T_T))
    step = 0.1
    while len(history) < max_evals:
        g = pt.reduced_gradient()
        d = -g / max(float(np.max(np.abs(g))), 1e-300)  # steepest descent, largest component 1
        moved = False
        while step >= step_tol and len(history) < max_evals:
            theta = np.clip(pt.theta + step * d * scale, lo_b, hi_b)
            if np.max(np.abs(theta - pt.theta) / scale) < 0.5 * step_tol:
                break  # against the bounds: no room to descend
            # first guess of T_T: the linearised apex condition at the new tunables
            dln = -float(pt.d_apex[:-1] @ ((theta - pt.theta) / scale)) / pt.d_apex[-1]
            trial = on_target(theta, pt.T * float(np.exp(np.clip(dln, -1.0, 1.0))))
            if good(trial) and trial.air < pt.air:
                pt, moved, step = trial, True, min(2.0 * step, 0.5)
                break
            step *= 0.5
        if not moved:
            break
    best = pt
    hop = jax.tree.map(float, with_values(hop0, p, free, best.theta, best.T))
    tuned = jax.tree.map(np.asarray, run(hop))
    return HopTuning(hop, start_m, tuned, good(best), len(history), time.perf_counter() - t0,
                     history, first)  # fmt: skip


__all__ = [
    "A_MIN",
    "BOUNDS",
    "SCALES",
    "APEX_TOL",
    "HOP_K",
    "HopMeasure",
    "HopTuning",
    "MeasureFn",
    "Point",
    "SPREAD",
    "VARY",
    "batched",
    "cycle_measure",
    "horizon",
    "hop_measure",
    "rollout_measure",
    "plant_samples",
    "tune_hop",
    "with_values",
]
