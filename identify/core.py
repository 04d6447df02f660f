"""Fitting plant parameters to rig logs by multiple shooting (the numerical core of `identify`).

Objective. Each log is cut into segments of ``L`` periods (default 50 ms). Every segment is
simulated from its own initial state with the log's voltages held per period (the plant of
``pneuleg_jax.plant.period``, the step ``pneuleg_jax.open_loop`` scans), so a long log cannot
make the fit diverge. The states no sensor measures are estimated:

- the spools, from the voltages before the segment through the valve lag (eq. 6, with the
  free ``tau_v``). No log says where the spools were at its first row (CONTRACT): a step
  recorded from its first sample starts with them at null, a log cut from a longer run wherever
  the last commands left them. The first segment of each log therefore carries two more locals,
  the spools' initial positions (as voltage equivalents ``K_v (u_eq - u_0)``, from rest for
  the first voltage, held there by a weak prior of ``SIGMA_SPOOL_PRIOR``); its starting value
  is the better by cost of "at rest for the first voltage" and "at null" (:func:`spool_starts`).
  Later segments start ``PRE_WINDOW`` periods of voltage after it, where the initial spool has
  decayed by ``exp(-PRE_WINDOW Tc / tau_v)``;
- the friction mode: a segment starts at rest (``plant.initial_state``: held by static friction
  unless the applied force exceeds the break-away force) or sliding at ``v0``. The first guess
  is the encoder's (at rest where it reads the same count over the +-5 samples around the
  segment's first row); :func:`reseat_locals` then chooses per segment by cost. A resting piston
  whose force lies between ``Fc`` and ``Fs`` (common after a closed-loop move) stays put in the
  rig, but a start sliding at ``v0 ~ 0`` would accelerate it;
- the velocity ``v0`` of a sliding start, a free variable per segment, started from the
  encoder's least-squares slope over +-5 samples and held to it by a weak prior (sigma
  ``SIGMA_V_PRIOR``) that keeps it defined where it has no effect (a start at rest);
- ``z0 p10 p20`` are free variables per segment too (the measured values are noisy).

Residuals are the measurement errors over every sample of every segment divided by the
channel's noise (``Segments.weight``: per log and channel, estimated from the log itself by
:mod:`identify.noise`; ``SIGMA_Z`` and ``SIGMA_P``, the assumed sensor figures, only where a
log cannot tell), so the cost is a chi-square and its curvature gives the intervals.

Free parameters live in a bounded space: ``eta = lo + (hi - lo) sigmoid(w)``, with ``eta`` the
logarithm of a positive parameter (``Fs Fc Bv tau_v Cd``) or the value of a valve null
(``u0_1 u0_2``, realised as a shift of that valve's logged voltages); ``Fs`` beside ``Fc`` is
fitted as ``log(Fs / Fc)`` (``FS_RATIO``). ``xi = T eta`` are the parameters' own coordinates
(log ``Fs`` and so on) in which intervals and correlations are reported. ``Cd`` stands for the flow
gain: ``Cd``, ``Kv`` and ``Kva`` enter the model only as the product ``Cd Kv Kva`` (MODEL.md),
so ``Kv`` and ``Kva`` stay at their given values and ``Cd`` carries the product.

Derivatives. The Jacobian of every residual with respect to the global parameters and to each
segment's four local variables is built from forward differences of batched (vmapped)
rollouts: on this (shared, loaded) 2-core CPU a reverse-mode gradient of 90 segments x 100
periods took 400 ms against 12 ms for the forward pass, after 175 s of compilation, and
``jax.jacfwd`` of the same had not finished compiling after 8 minutes; a batched forward pass
compiles in ~7 s. Each segment's locals touch only that
segment's residuals, so the 4 local columns cost 4 rollouts for all segments together. The
curvature at the optimum, computed once, uses forward-mode AD instead (:func:`_jacobian_ad`).

Solvers: ``search`` runs several starts under ``vmap`` with ``optax.adam`` on the globals (the
gradient ``J^T r`` exact from the Jacobian) and a Gauss-Newton step on each segment's locals per
iteration; :func:`refine` finishes the best starts together: Levenberg-Marquardt with the block
(Schur complement) normal equations, the locals re-seated between its rounds; :func:`polish`
then scans each parameter in turn across the cost's steps, Levenberg-Marquardt again from any
lower point; ``curvature`` gives the covariance of the globals with the locals eliminated,
``s^2 (J^T J)^-1`` with the residual variance ``s^2`` (and a cluster-robust one). The
stick-slip events make the cost rugged: Levenberg-Marquardt from a start far from the optimum,
or even from one a few per cent off in ``F_c``, stops in another local optimum (measured), so
the fit starts from the logs' own equation-error estimate (:mod:`identify.initial`) beside the
guess and the search's best, and the scans carry it across the steps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from data import sensors
from data.logs import RigLog
from pneuleg_jax import Params, Settings, plant, valve
from pneuleg_jax.flow import flow_law

# Measurement noise [SI], 1 sigma: encoder quantisation; PSE520 noise and ADC quantisation.
SIGMA_Z = sensors.ENCODER_RESOLUTION_M / math.sqrt(12.0)  # m
SIGMA_P = math.sqrt(sensors.PSE520_NOISE_PA**2 + sensors.PRESSURE_LSB_PA**2 / 12.0)  # Pa
SIGMA_V_PRIOR = 0.05  # m/s: weak prior of a segment's v0 on the encoder's slope
SIGMA_SPOOL_PRIOR = 3.0  # V: weak prior of a log's initial spools on rest for its first voltage
# Units of the local variables (their scale in the optimiser): z0 [m], v0 [m/s], p10 p20 [Pa],
# then the initial spools of a log's first segment as voltage equivalents [V] (no effect on
# the other segments: their columns are zero and the damping keeps them at 0).
LOCAL_SCALE = np.array([1e-5, 1e-2, 1e3, 1e3, 1.0, 1.0])
N_LOCAL = 6
N_SEGMENT_LOCAL = 4  # locals every segment has; the last two only on a log's first segment
PRE_WINDOW = 100  # periods of voltage history run through the valve lag before a segment
SLOPE_HALF = 5  # half-width [samples] of the encoder's slope window (and of the rest test)


@dataclass(frozen=True)
class Bound:
    """A free parameter's range; ``log``: fitted as its logarithm (positive quantities)."""

    lo: float
    hi: float
    log: bool
    unit: str


BOUNDS: dict[str, Bound] = {
    "Fs": Bound(0.5, 80.0, True, "N"),
    "Fc": Bound(0.5, 60.0, True, "N"),
    "Bv": Bound(1.0, 1000.0, True, "N s/m"),
    "tau_v": Bound(0.5e-3, 30e-3, True, "s"),
    "Cd": Bound(0.05, 1.0, True, "-"),
    "u0_1": Bound(4.0, 6.0, False, "V"),
    "u0_2": Bound(4.0, 6.0, False, "V"),
}
DEFAULT_FREE = ("Fs", "Fc", "Bv", "tau_v", "Cd")
FS_RATIO = Bound(1.0, 5.0, True, "-")
"""Range of ``Fs / Fc``, the coordinate of ``Fs`` when ``Fc`` is free too. The break-away force
is ``max(Fs, Fc)`` (MODEL.md), so below ``Fc`` the cost does not depend on ``Fs`` at all: a fit
that strayed there would find no gradient back. Static friction at least as large as Coulomb
friction is what every friction model assumes; the bound 1 means no excess."""
AT_BOUND = 1e-3  # a parameter whose sigmoid is within this of 0 or 1 sits at its bound


class Segments(NamedTuple):
    """The logs cut into ``S`` segments of ``L`` rows (SI; padded rows have ``mask`` 0)."""

    u1: jnp.ndarray  # (S, L) V, held over each row's period
    u2: jnp.ndarray  # (S, L) V
    u1_pre: jnp.ndarray  # (S, PRE_WINDOW) V, the voltages before the segment
    u2_pre: jnp.ndarray  # (S, PRE_WINDOW) V
    z: jnp.ndarray  # (S, L) m, measured
    p1: jnp.ndarray  # (S, L) Pa gauge, measured
    p2: jnp.ndarray  # (S, L) Pa gauge, measured
    mask: jnp.ndarray  # (S, L) 1.0 for a log row, 0.0 for padding
    v_fd: jnp.ndarray  # (S,) m/s, encoder slope (+-5 samples) at the segment's first row
    rest: jnp.ndarray  # (S,) bool: the encoder shows no motion there (the start is at rest)
    first: jnp.ndarray  # (S,) 1.0 for a log's first segment (its spools are unknowns), else 0
    weight: jnp.ndarray  # (S, 3) 1/m, 1/Pa, 1/Pa: one over the noise of z, p1, p2 of its log
    log_index: np.ndarray  # (S,) int: which log (-1: a padding segment)
    start: np.ndarray  # (S,) int: the segment's first row in its log


@dataclass(frozen=True)
class Config:
    """Static choices of a fit (hashable: a jit static argument)."""

    free: tuple[str, ...] = DEFAULT_FREE
    st: Settings = Settings()
    Tc: float = 1e-3


def make_segments(
    logs: list[RigLog], L: int, sigmas: np.ndarray | None = None, pad_to: int = 1
) -> Segments:
    """Cut every log into segments of ``L`` rows (the last one of each log padded, masked).

    ``sigmas`` (n_logs, 3): the noise of z [m], p1, p2 [Pa] of each log (default: the assumed
    ``SIGMA_Z SIGMA_P``). The segment count is padded with empty (fully masked) segments to a
    multiple of ``pad_to``, so that fits of log sets of similar length share one compilation."""
    if L < 2:
        raise ValueError(f"segment length {L} rows: must be >= 2")
    if pad_to < 1:
        raise ValueError(f"pad_to {pad_to}: must be >= 1")
    if sigmas is None:
        sigmas = np.tile([SIGMA_Z, SIGMA_P, SIGMA_P], (len(logs), 1))
    cols: dict[str, list] = {k: [] for k in Segments._fields}
    for i, log in enumerate(logs):
        n = len(log)
        z = np.asarray(log.z)
        v = _slope(z, log.Tc, SLOPE_HALF)
        for k in range(0, n, L):
            idx = np.minimum(np.arange(k, k + L), n - 1)
            pre = np.maximum(np.arange(k - PRE_WINDOW, k), 0)
            cols["u1"].append(log.u1[idx])
            cols["u2"].append(log.u2[idx])
            cols["u1_pre"].append(log.u1[pre])
            cols["u2_pre"].append(log.u2[pre])
            cols["z"].append(z[idx])
            cols["p1"].append(log.p1[idx])
            cols["p2"].append(log.p2[idx])
            cols["mask"].append((np.arange(k, k + L) < n).astype(float))
            cols["v_fd"].append(v[k])
            win = z[max(0, k - SLOPE_HALF) : k + SLOPE_HALF + 1]
            cols["rest"].append(bool(np.all(win == win[0])))
            cols["first"].append(1.0 if k == 0 else 0.0)
            cols["weight"].append(1.0 / np.asarray(sigmas[i], float))
            cols["log_index"].append(i)
            cols["start"].append(k)
    for _ in range(-len(cols["start"]) % pad_to):
        for key in cols:
            cols[key].append(cols[key][-1])
        cols["mask"][-1] = np.zeros(L)
        cols["first"][-1] = 0.0
        cols["log_index"][-1] = -1
        cols["start"][-1] = -1
    out = {k: np.asarray(v) for k, v in cols.items()}
    return Segments(
        **{k: (v if k in ("log_index", "start") else jnp.asarray(v)) for k, v in out.items()}
    )


def n_real_segments(segs: Segments) -> int:
    """Segments that hold log rows (not padding)."""
    return int(np.sum(np.asarray(segs.log_index) >= 0))


def _slope(z: np.ndarray, Tc: float, half: int = 5) -> np.ndarray:
    """Velocity [m/s] from the encoder: the least-squares slope over +-``half`` samples (the
    window shrinks at the ends). A 1 ms difference of a 10 um encoder jumps by 5 mm/s at
    every count; the slope over 11 samples is ten times finer."""
    n = len(z)
    v = np.zeros(n)
    for k in range(n):
        lo, hi = max(0, k - half), min(n, k + half + 1)
        if hi - lo >= 2:
            j = np.arange(lo, hi) - k
            jc = j - j.mean()
            v[k] = float(np.sum(jc * z[lo:hi]) / np.sum(jc**2)) / Tc
    return v


# --------------------------------------------------------------------------------------------
# Parameter spaces


def coordinate_bound(n: str, free: tuple[str, ...]) -> Bound:
    """The range of ``n``'s fitted coordinate: its :data:`BOUNDS`, or :data:`FS_RATIO` for
    ``Fs`` fitted beside ``Fc``."""
    return FS_RATIO if n == "Fs" and "Fc" in free else BOUNDS[n]


def _linear_map(free: tuple[str, ...]) -> np.ndarray:
    """``T`` with ``xi = T eta``: the identity, but ``log Fs = log Fc + log(Fs / Fc)`` when
    both are free."""
    T = np.eye(len(free))
    if "Fs" in free and "Fc" in free:
        T[free.index("Fs"), free.index("Fc")] = 1.0
    return T


def eta_bounds(free: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of the fitted coordinates ``eta`` (log for positive quantities)."""
    bs = [coordinate_bound(n, free) for n in free]
    lo = np.array([math.log(b.lo) if b.log else b.lo for b in bs])
    hi = np.array([math.log(b.hi) if b.log else b.hi for b in bs])
    return lo, hi


def w_to_xi(w: jnp.ndarray, free: tuple[str, ...]) -> jnp.ndarray:
    """The parameters' coordinates ``xi`` (log of positive ones) of the unbounded ``w``
    (any leading batch axes)."""
    lo, hi = eta_bounds(free)
    return (lo + (hi - lo) * jax.nn.sigmoid(w)) @ _linear_map(free).T


def xi_to_w(xi: np.ndarray, free: tuple[str, ...]) -> np.ndarray:
    lo, hi = eta_bounds(free)
    eta = np.linalg.solve(_linear_map(free), np.asarray(xi))
    s = np.clip((eta - lo) / (hi - lo), 1e-9, 1 - 1e-9)
    return np.log(s) - np.log1p(-s)


def random_w(rng: np.random.Generator, size) -> np.ndarray:
    """Bounded coordinates ``w`` of shape ``size`` (..., n) drawn uniformly across the middle
    70 % of each fitted coordinate's range (:func:`eta_bounds`): random starts and guesses."""
    u = rng.uniform(0.15, 0.85, size=size)
    return np.log(u) - np.log1p(-u)


def dxi_dw(w: jnp.ndarray, free: tuple[str, ...]) -> np.ndarray:
    """The Jacobian ``d xi / d w`` (n, n) at ``w`` (n,). The sigmoid's slope is floored at
    ``AT_BOUND**2`` so that the matrix stays invertible for a coordinate pinned at its bound
    (whose interval is then meaningless; the fit reports it at the bound)."""
    lo, hi = eta_bounds(free)
    s = np.asarray(jax.nn.sigmoid(jnp.asarray(w)))
    return _linear_map(free) * ((hi - lo) * np.maximum(s * (1.0 - s), AT_BOUND**2))[None, :]


def xi_to_values(xi, free: tuple[str, ...]):
    """Physical values (SI) of the coordinates ``xi``."""
    return [jnp.exp(x) if BOUNDS[n].log else x for x, n in zip(xi, free, strict=True)]


def values_to_xi(values: dict[str, float], free: tuple[str, ...]) -> np.ndarray:
    return np.array([math.log(values[n]) if BOUNDS[n].log else values[n] for n in free])


def values_of(w, free: tuple[str, ...]) -> dict[str, float]:
    """The free parameters' physical values (SI) at the bounded coordinates ``w`` (n,)."""
    xi = w_to_xi(jnp.asarray(w), free)
    return dict(zip(free, [float(v) for v in xi_to_values(xi, free)], strict=True))


def w_of(values: dict[str, float], free: tuple[str, ...]) -> np.ndarray:
    """The bounded coordinates ``w`` (n,) of physical values (the inverse of :func:`values_of`)."""
    return xi_to_w(values_to_xi(values, free), free)


def initial_values(base: Params, free: tuple[str, ...]) -> dict[str, float]:
    """The starting values of the free parameters from ``base`` (``u0_i``: ``base.u0``)."""
    return {n: float(base.u0 if n.startswith("u0_") else getattr(base, n)) for n in free}


def model_of(w: jnp.ndarray, base: Params, free: tuple[str, ...]):
    """``(params, du1, du2)``: the plant with the free values in ``w``, and the valve-null
    offsets [V] (logged voltage minus offset drives a valve whose null is ``base.u0``)."""
    vals = dict(zip(free, xi_to_values(w_to_xi(w, free), free), strict=True))
    p = base._replace(**{k: v for k, v in vals.items() if k in Params._fields})
    du1 = vals.get("u0_1", base.u0) - base.u0
    du2 = vals.get("u0_2", base.u0) - base.u0
    return p, du1, du2


# --------------------------------------------------------------------------------------------
# The segment model


def _spool_after(u_pre: jnp.ndarray, p: Params, cfg: Config) -> jnp.ndarray:
    """Spool position [m] after the voltage history ``u_pre`` [V], from rest for ``u_pre[0]``,
    each period solved exactly (:func:`valve.spool_held`; the plant's integrator agrees to
    ~1e-7 of the spool travel)."""

    def body(xv, u):
        return valve.spool_held(xv, u, cfg.Tc, p), None

    xv, _ = jax.lax.scan(body, valve.spool_rest(u_pre[0], p), u_pre)
    return xv


def simulate_segment(w, delta, seg: Segments, base: Params, cfg: Config):
    """``(z, p1, p2)`` [m, Pa gauge], shape (L,), of one segment (one row of ``Segments``)
    from the local variables ``delta`` (4,) in units of ``LOCAL_SCALE``."""
    p, du1, du2 = model_of(w, base, cfg.free)
    law = flow_law(p, cfg.st.flow, cfg.st.pr_lam)
    u1, u2 = seg.u1 - du1, seg.u2 - du2
    loc = jnp.asarray(LOCAL_SCALE) * delta
    # A log's first segment: its pre-window is its first voltage held, so the spools sit at
    # rest for it, moved by the segment's spool locals (voltage equivalents).
    xv1 = _spool_after(seg.u1_pre - du1, p, cfg) + seg.first * p.Kv * loc[4]
    xv2 = _spool_after(seg.u2_pre - du2, p, cfg) + seg.first * p.Kv * loc[5]
    z0 = jnp.clip(seg.z[0] + loc[0], 0.0, p.s)
    v0 = seg.v_fd + loc[1]
    at_rest = plant.initial_state(z0, seg.p1[0] + loc[2], seg.p2[0] + loc[3], xv1, xv2, p)
    # A moving start slides at v0 (the integrator brings a piston that cannot keep moving to
    # rest in its first substep).
    sliding = plant.PlantState(
        at_rest.x._replace(v=v0), jnp.zeros((), bool), jnp.where(v0 >= 0, 1.0, -1.0)
    )
    y = jax.tree.map(lambda a, b: jnp.where(seg.rest, a, b), at_rest, sliding)

    def body(y, u):
        out = (y.x.z, plant.gauge(y.x.p1), plant.gauge(y.x.p2))
        return plant.period(y, u[0], u[1], cfg.Tc, p, cfg.st, law), out

    _, (z, p1, p2) = jax.lax.scan(body, y, (u1, u2))
    return z, p1, p2


def segment_residuals(w, delta, seg: Segments, base: Params, cfg: Config) -> jnp.ndarray:
    """Weighted residuals (3 L + 3,) of one segment: z, p1, p2 (simulated - measured, over the
    noise), then the priors of the velocity and (a log's first segment) the initial spools."""
    z, p1, p2 = simulate_segment(w, delta, seg, base, cfg)
    m = seg.mask
    return jnp.concatenate(
        [
            (z - seg.z) * seg.weight[0] * m,
            (p1 - seg.p1) * seg.weight[1] * m,
            (p2 - seg.p2) * seg.weight[2] * m,
            (LOCAL_SCALE[1] / SIGMA_V_PRIOR) * delta[1:2],
            (LOCAL_SCALE[4] / SIGMA_SPOOL_PRIOR) * seg.first * delta[4:6],
        ]
    )


_SEG_AXES = Segments(0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, None, None)
N_PRIOR = 3  # prior residuals after the 3 L measured ones


def _arrays(segs: Segments) -> Segments:
    """The segments with the bookkeeping (numpy int) columns blanked, for jit."""
    return segs._replace(log_index=None, start=None)


def _residuals(w, deltas, segs: Segments, base: Params, cfg: Config) -> jnp.ndarray:
    """All residuals (S, 3 L + 3) for globals ``w`` (n,) and locals ``deltas`` (S, 6)."""
    return jax.vmap(segment_residuals, (None, 0, _SEG_AXES, None, None))(w, deltas, segs, base, cfg)


LAM0 = 1.0
"""Starting damping (relative to the scaled diagonal). Measured on the bundled logs from the
default start (100-period segments, the encoder's modes): 1e-3 lets the first steps (the cost
falling from 1e8 to 1e5) throw stick-slip segments' locals into poor basins, and the fit ends
at 4.8e4; 1 reaches 7.9e3."""
LAM_UP = 4.0  # damping factor after a failed trial step
LAM_MAX = 1e10  # largest damping (relative to the diagonal)
LAM_FLAT = 1e2  # a decrease below ftol at a damping above this is not convergence
CHI2_TOL = 0.01
"""Least decrease of the cost (half chi-square) over ``CHI2_WINDOW`` accepted steps that is
still progress. Measured on the bundled logs: a Levenberg-Marquardt run at a kink spent the
last 20 of its 55 iterations on decreases below 1e-4 each, with the damping too high for
``ftol``'s test; with this test it stopped after 32, at the same cost to 3e-7 relative (its
time only fell from 14.9 s to 13.2 s: the late iterations are the cheap ones)."""
CHI2_WINDOW = 5
SWITCH_GAIN = 1.0
"""Least decrease of a segment's cost (half chi-square) for which its friction mode is switched."""

FD_STEP_W = 1e-6  # forward-difference step in the bounded coordinates w
FD_STEP_LOCAL = 1e-4  # ... in the local variables' units (1 nm, 1 um/s, 0.1 Pa)


def _jacobian(w, deltas, segs: Segments, base: Params, cfg: Config):
    """``(r, Jg, Jl)``: residuals (S, R), their Jacobian w.r.t. ``w`` (S, R, n) and each
    segment's w.r.t. its own locals (S, R, 6), by forward differences of batched rollouts
    (``1 + n + 4`` rollouts of every segment, one vmapped call)."""
    n = w.shape[0]
    eg = FD_STEP_W * jnp.eye(n)
    el = FD_STEP_LOCAL * jnp.eye(N_LOCAL)
    ws = jnp.concatenate([w[None], w + eg, jnp.tile(w, (N_LOCAL, 1))])
    ds = jnp.concatenate([jnp.tile(deltas[None], (1 + n, 1, 1)), deltas[None] + el[:, None, :]])
    res = jax.vmap(_residuals, (0, 0, None, None, None))(ws, ds, segs, base, cfg)
    r = res[0]
    Jg = (res[1 : 1 + n] - r) / FD_STEP_W
    Jl = (res[1 + n :] - r) / FD_STEP_LOCAL
    return r, jnp.moveaxis(Jg, 0, -1), jnp.moveaxis(Jl, 0, -1)


def _local_jacobian(w, deltas, segs: Segments, base: Params, cfg: Config):
    """``(r, Jl)``: as :func:`_jacobian` without the globals' columns (``1 + 4`` rollouts)."""
    el = FD_STEP_LOCAL * jnp.eye(N_LOCAL)
    ds = jnp.concatenate([deltas[None], deltas[None] + el[:, None, :]])
    res = jax.vmap(_residuals, (None, 0, None, None, None))(w, ds, segs, base, cfg)
    r = res[0]
    return r, jnp.moveaxis((res[1:] - r) / FD_STEP_LOCAL, 0, -1)


def _over_devices(segs: Segments, deltas, rest):
    """The segments (and the starts' locals (B, S, 6) and modes (B, S)) laid out
    over every device JAX sees: given the globals the segments are independent rollouts, so
    each device runs its share (XLA pads an uneven split). One device: unchanged. Measured on
    the bundled logs (125 segments, 2 CPU devices on 2 cores, against 1): 9 starts' local
    Jacobians 172 -> 123 ms, one start's Jacobian 52 -> 32 ms (one device already spreads the
    larger batches' loops over both cores in part)."""
    devices = jax.devices()
    if len(devices) == 1:
        return segs, deltas, rest
    mesh = Mesh(np.asarray(devices), ("segments",))

    def put(x, axis):
        spec = P(*([None] * axis), "segments")
        return jax.lax.with_sharding_constraint(x, NamedSharding(mesh, spec))

    segs = jax.tree.map(lambda a: put(a, 0) if a.ndim >= 1 else a, segs)
    return segs, put(deltas, 1), put(rest, 1)


def _batched(fn):
    """``fn(w, deltas, segs, base, cfg)`` for a batch of starts, each with its own friction
    modes: ``(w (B, n), deltas (B, S, 6), rest (B, S), segs, base, cfg)``."""

    def batch(w, deltas, rest, segs: Segments, base: Params, cfg: Config):
        segs, deltas, rest = _over_devices(segs, deltas, rest)
        one = lambda w, d, m: fn(w, d, segs._replace(rest=m), base, cfg)  # noqa: E731
        return jax.vmap(one)(w, deltas, rest)

    return jax.jit(batch, static_argnames=("cfg",))


def _jacobian_ad(w, deltas, segs: Segments, base: Params, cfg: Config):
    """``(r, Jg, Jl)`` as :func:`_jacobian`, by forward-mode AD (the derivative of the smooth
    piece the point lies on). For the curvature: a difference step can straddle a stick-slip
    event of one segment and put a spurious slope in a whole column (measured: the Cd column
    20 times too large at the bundled logs' optimum, its interval 500 times too narrow)."""

    def one(d, seg):
        f = lambda w, d: segment_residuals(w, d, seg, base, cfg)  # noqa: E731
        Jg, Jl = jax.jacfwd(f, argnums=(0, 1))(w, d)
        return f(w, d), Jg, Jl

    return jax.vmap(one, (0, _SEG_AXES))(deltas, segs)


jacobian_b = _batched(_jacobian)
jacobian_ad_b = _batched(_jacobian_ad)
local_jacobian_b = _batched(_local_jacobian)
residuals_b = _batched(_residuals)


# --------------------------------------------------------------------------------------------
# Normal equations with the locals eliminated (Schur complement)


def _blocks(r, Jg, Jl):
    Hgg = jnp.einsum("sri,srj->ij", Jg, Jg)
    bg = jnp.einsum("sri,sr->i", Jg, r)
    Hgl = jnp.einsum("sri,srj->sij", Jg, Jl)
    Hll = jnp.einsum("sri,srj->sij", Jl, Jl)
    bl = jnp.einsum("sri,sr->si", Jl, r)
    return Hgg, bg, Hgl, Hll, bl


def normal_diagonals(Jg, Jl):
    """The diagonals of ``J^T J``: globals (n,), each segment's locals (S, 6)."""
    return jnp.einsum("sri,sri->i", Jg, Jg), jnp.einsum("sri,sri->si", Jl, Jl)


@jax.jit
def lm_step(r, Jg, Jl, lam, dg, dl):
    """Levenberg-Marquardt step ``(dw (n,), ddelta (S, 6))`` with damping ``lam``, scaled by
    ``dg`` (n,) and ``dl`` (S, 6) (Marquardt's scaling: the diagonals of ``J^T J``), the locals
    eliminated by the Schur complement."""
    Hgg, bg, Hgl, Hll, bl = _blocks(r, Jg, Jl)
    dg_diag = dg + 1e-12 * jnp.max(dg)
    dl_diag = dl + 1e-9
    Hll_d = Hll + lam * jax.vmap(jnp.diag)(dl_diag) + 1e-9 * jnp.eye(N_LOCAL)
    Hll_inv = jnp.linalg.inv(Hll_d)
    S = Hgg + lam * jnp.diag(dg_diag) - jnp.einsum("sij,sjk,slk->il", Hgl, Hll_inv, Hgl)
    rhs = bg - jnp.einsum("sij,sjk,sk->i", Hgl, Hll_inv, bl)
    dw = -jnp.linalg.solve(S, rhs)
    ddelta = -jnp.einsum("sij,sj->si", Hll_inv, bl + jnp.einsum("sji,j->si", Hgl, dw))
    return dw, ddelta


@jax.jit
def local_gn_step(r, Jl):
    """Gauss-Newton step of each segment's locals with the globals held, (S, 6)."""
    Hll = jnp.einsum("sri,srj->sij", Jl, Jl) + 1e-9 * jnp.eye(N_LOCAL)
    bl = jnp.einsum("sri,sr->si", Jl, r)
    return -jnp.linalg.solve(Hll, bl[..., None])[..., 0]


@jax.jit
def predicted_cost(r, Jg, Jl, dw, ddelta):
    """Cost of the linearised residuals ``r + J dx`` (the Gauss-Newton model's prediction)."""
    lin = r + jnp.einsum("sri,i->sr", Jg, dw) + jnp.einsum("sri,si->sr", Jl, ddelta)
    return 0.5 * jnp.sum(lin**2)


def cost(r: jnp.ndarray) -> jnp.ndarray:
    """Half the sum of squared weighted residuals."""
    return 0.5 * jnp.sum(r**2)


# --------------------------------------------------------------------------------------------
# Solvers


class FitResult(NamedTuple):
    w: np.ndarray  # (n,) bounded coordinates of the globals
    deltas: np.ndarray  # (S, 6) locals
    rest: np.ndarray  # (S,) bool: the segments' starting friction modes (True: at rest)
    cost: float  # half chi-square at the optimum
    cost0: float  # at the start
    iterations: int
    converged: bool  # the step and the relative decrease fell below the tolerances
    history: list[float]  # cost per iteration
    at_limit: bool = False  # ran out of iterations (neither converged nor stalled)


def _progress(label: str, it: int, values, stream) -> None:
    if stream is not None:
        vals = np.atleast_1d(np.asarray(values))
        text = " ".join(f"{v:.6e}" for v in vals)
        print(f"[{label}] iter {it:3d} loss {text}", file=stream, flush=True)


def encoder_modes(segs: Segments, B: int) -> jnp.ndarray:
    """The friction modes (B, S) the encoder suggests: at rest where it shows no motion."""
    return jnp.tile(jnp.asarray(segs.rest, bool)[None], (B, 1))


def search(
    w_starts: np.ndarray,
    segs: Segments,
    base: Params,
    cfg: Config,
    *,
    iters: int = 40,
    lr: float = 0.15,
    stream=None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Several starts at once (vmapped): ``optax.adam`` on the globals (gradient ``J^T r``),
    a Gauss-Newton step on every segment's locals per iteration, the friction modes as the
    encoder suggests.

    Returns ``(w (B, n), deltas (B, S, 6), cost (B,), cost at the starts (B,))``: each
    start's best iterate over ``iters`` iterations (the start itself, its locals at the
    measurements, included). The loss of every start is printed
    to ``stream`` each iteration."""
    B = w_starts.shape[0]
    S = segs.z.shape[0]
    opt = optax.adam(optax.cosine_decay_schedule(lr, max(iters, 1), alpha=0.1))
    w = jnp.asarray(w_starts)
    rest = encoder_modes(segs, B)
    deltas = spool_starts(w, jnp.zeros((B, S, N_LOCAL)), rest, segs, base, cfg)
    state = jax.vmap(opt.init)(w)
    arrs = _arrays(segs)

    @jax.jit
    def update(w, deltas, state, r, Jg, Jl):
        grad = jnp.einsum("bsri,bsr->bi", Jg, r)
        upd, state = jax.vmap(opt.update)(grad, state, w)
        return optax.apply_updates(w, upd), deltas + jax.vmap(local_gn_step)(r, Jl), state

    # Each start's best iterate is kept: Adam's steps are not descent steps, and a start that
    # is already good (the equation-error one) can leave its basin (measured: the bundled logs'
    # equation-error start went from cost 4.3e5 at once to 1.2e6 after 8 steps).
    best_w, best_d = np.asarray(w).copy(), np.asarray(deltas).copy()
    best_c = np.full(B, np.inf)
    costs0 = None
    for it in range(iters + 1):
        if it < iters:
            r, Jg, Jl = jacobian_b(w, deltas, rest, arrs, base, cfg)
        else:
            r = residuals_b(w, deltas, rest, arrs, base, cfg)
        costs = np.asarray(jax.vmap(cost)(r))
        costs0 = costs if costs0 is None else costs0
        _progress("search", it, costs, stream)
        better = np.isfinite(costs) & (costs < best_c)
        best_w[better], best_d[better], best_c[better] = (
            np.asarray(w)[better],
            np.asarray(deltas)[better],
            costs[better],
        )
        if it < iters:
            w, deltas, state = update(w, deltas, state, r, Jg, Jl)
    return best_w, best_d, best_c, costs0


@jax.jit
def _local_lm_step(r, Jl, lam):
    """Each segment's damped Gauss-Newton step (B, S, 6), damping ``lam`` (B, S)."""
    H = jnp.einsum("bsri,bsrj->bsij", Jl, Jl)
    diag = jnp.diagonal(H, axis1=-2, axis2=-1) + 1e-9
    H = H + (lam[..., None] * diag)[..., None] * jnp.eye(N_LOCAL) + 1e-9 * jnp.eye(N_LOCAL)
    g = jnp.einsum("bsri,bsr->bsi", Jl, r)
    return -jnp.linalg.solve(H, g[..., None])[..., 0]


def segment_costs(r: jnp.ndarray) -> np.ndarray:
    """Half the sum of squares per segment, (..., S) of residuals (..., S, R)."""
    return np.asarray(0.5 * jnp.sum(r**2, axis=-1))


def fit_locals(w, deltas, rest, segs: Segments, base: Params, cfg: Config, iters: int = 8):
    """Every segment's locals for the globals held at ``w`` (B, n): Levenberg-Marquardt per
    segment, each with its own damping and its own acceptance (with the globals held the
    segments are independent problems). Returns ``(deltas (B, S, 6), costs (B, S))``."""
    arrs = _arrays(segs)
    w, d, rest = jnp.asarray(w), jnp.asarray(deltas), jnp.asarray(rest)
    r, Jl = local_jacobian_b(w, d, rest, arrs, base, cfg)
    c = segment_costs(r)
    lam = np.full(c.shape, 1e-3)
    for k in range(iters):
        step = _local_lm_step(r, Jl, jnp.asarray(lam))
        # The trial point's Jacobian comes with its residuals (a segment that takes the step
        # needs it next, one that does not keeps its own): 1 + 4 rollouts an iteration, not
        # 1 + (1 + 4); the last iteration needs only the residuals.
        if k == iters - 1:
            r_try, Jl_try = residuals_b(w, d + step, rest, arrs, base, cfg), Jl
        else:
            r_try, Jl_try = local_jacobian_b(w, d + step, rest, arrs, base, cfg)
        c_try = segment_costs(r_try)
        ok = np.isfinite(c_try) & (c_try < c)
        take = jnp.asarray(ok)
        d = jnp.where(take[..., None], d + step, d)
        r = jnp.where(take[..., None], r_try, r)
        Jl = jnp.where(take[..., None, None], Jl_try, Jl)
        c = np.where(ok, c_try, c)
        lam = np.where(ok, np.maximum(lam / 3.0, 1e-9), lam * 4.0)
    return d, c


def spool_starts(w, deltas, rest, segs: Segments, base: Params, cfg: Config) -> jnp.ndarray:
    """The locals ``deltas`` (B, S, 6) with each log's initial spools set, per valve, to the
    better by cost (at the globals ``w`` (B, n)) of their current value, at rest for the first
    voltage (0) and at null. The two cases of CONTRACT (a log cut from a longer run, a step
    recorded from its first sample) are both tried, so the fit of the spool locals starts in
    the right basin whichever it is."""
    arrs = _arrays(segs)
    w, deltas, rest = jnp.asarray(w), np.asarray(deltas).copy(), jnp.asarray(rest)
    first = np.asarray(segs.first) > 0
    if not first.any():
        return jnp.asarray(deltas)
    B = deltas.shape[0]
    best = segment_costs(residuals_b(w, jnp.asarray(deltas), rest, arrs, base, cfg))
    for j, (u_pre, name) in enumerate(((segs.u1_pre, "u0_1"), (segs.u2_pre, "u0_2"))):
        k = N_SEGMENT_LOCAL + j
        nulls = np.array([values_of(w[b], cfg.free).get(name, base.u0) for b in range(B)])
        shifted = np.asarray(u_pre)[None, :, 0] - (nulls - base.u0)[:, None]
        u_first = np.asarray(valve.saturate(shifted))
        for cand in (np.zeros((B, len(first))), (base.u0 - u_first) / LOCAL_SCALE[k]):
            trial = deltas.copy()
            trial[:, first, k] = cand[:, first]
            c = segment_costs(residuals_b(w, jnp.asarray(trial), rest, arrs, base, cfg))
            better = first[None] & (c < best)
            deltas[..., k] = np.where(better, cand, deltas[..., k])
            best = np.where(better, c, best)
    return jnp.asarray(deltas)


def reseat_locals(w, deltas, rest, segs: Segments, base: Params, cfg: Config, iters: int = 8):
    """Each segment's locals and starting friction mode re-chosen at the globals ``w`` (B, n).

    Whether a piston that the encoder shows still is stuck (static friction holds it) or
    creeping (sliding slower than one count per window) is not measured: a segment starts
    either at rest (``plant.initial_state``) or sliding at ``v0``. And a segment whose piston
    sticks and slips has several basins in its locals: a joint step that moved the globals far
    can leave it in a poor one. With the globals held the segments are independent, so each
    one's locals are fitted afresh (from the measurements, ``delta = 0``) in both modes, and
    from its current locals in the other mode; the lowest cost wins, by more than
    ``SWITCH_GAIN`` over the current one (so that equivalent fits, as a fast piston started
    either way, do not flip back and forth).

    Returns ``(rest (B, S), deltas (B, S, 6), changed count)``."""
    arrs = _arrays(segs)
    rest, deltas = jnp.asarray(rest), jnp.asarray(deltas)
    best_c = segment_costs(residuals_b(jnp.asarray(w), deltas, rest, arrs, base, cfg))
    limit = best_c - SWITCH_GAIN
    # Afresh: from the measurements, the initial spools as they are or at rest or null.
    zero = spool_starts(w, jnp.zeros_like(deltas).at[..., 4:].set(deltas[..., 4:]), rest,
                        segs, base, cfg)  # fmt: skip
    changed = np.zeros(best_c.shape, bool)
    for mode, d_start in ((rest, zero), (~rest, zero), (~rest, deltas.at[..., 1].set(0.0))):
        d, c = fit_locals(w, d_start, mode, segs, base, cfg, iters)
        better = (c < limit) & (c < best_c)
        rest = jnp.where(jnp.asarray(better), mode, rest)
        deltas = jnp.where(jnp.asarray(better)[..., None], d, deltas)
        best_c = np.where(better, c, best_c)
        changed |= better
    return rest, deltas, int(changed.sum())


def levenberg_marquardt(
    w0: np.ndarray,
    deltas0: np.ndarray,
    rest: np.ndarray,
    segs: Segments,
    base: Params,
    cfg: Config,
    *,
    max_iter: int = 50,
    rtol: float = 1e-9,
    ftol: float = 1e-7,
    xtol: float = 1e-8,
    stream=None,
    label: str = "fit",
) -> list[FitResult]:
    """Levenberg-Marquardt on globals and locals together (block normal equations), for a
    batch of starts at once (vmapped; ``w0`` (B, n), ``deltas0`` (B, S, 6), friction modes
    ``rest`` (B, S) held).

    A start has converged when the undamped Gauss-Newton model predicts less than ``rtol``
    relative decrease of the cost (a stationary point to the model's accuracy), or when three
    accepted steps in a row, at a damping below ``LAM_FLAT``, each lowered the cost by less than
    ``ftol`` relative (the stick-slip
    events make the cost only piecewise smooth, and the model's prediction then stays above
    what any step realises), or when the last ``CHI2_WINDOW`` accepted steps together lowered
    it by less than ``CHI2_TOL`` (half chi-square), or when no damping up to ``LAM_MAX``
    reduces the cost and the last step tried was below ``xtol`` relative to the point (a kink).
    It has stalled when no damping reduces the cost and the steps tried stayed larger."""
    arrs = _arrays(segs)
    rest = jnp.asarray(rest)
    step_b = jax.vmap(lm_step)
    diag_b = jax.vmap(normal_diagonals)
    pred_b = jax.vmap(predicted_cost)
    w, deltas = jnp.asarray(w0), jnp.asarray(deltas0)
    B = w.shape[0]
    lam = np.full(B, LAM0)
    active = np.ones(B, bool)
    converged = np.zeros(B, bool)
    iterations = np.zeros(B, int)
    flat = np.zeros(B, int)  # consecutive accepted steps with a relative decrease below ftol
    r, Jg, Jl = jacobian_b(w, deltas, rest, arrs, base, cfg)
    # The scaling: the largest diagonals of J^T J met so far (More's choice in MINPACK): a
    # column that flattens (a segment's locals where the piston sticks, a parameter whose
    # effect vanishes) then does not make its steps unbounded.
    dg, dl = diag_b(Jg, Jl)
    c = np.asarray(jax.vmap(cost)(r))
    c0 = c.copy()
    history = [[float(x)] for x in c]
    for it in range(1, max_iter + 1):
        _progress(label, it - 1, c, stream)
        # Stationarity: what the undamped Gauss-Newton step would still gain.
        dw0, dd0 = step_b(r, Jg, Jl, jnp.full(B, 1e-12), dg, dl)
        gain = c - np.asarray(pred_b(r, Jg, Jl, dw0, dd0))
        newly = active & (gain < rtol * c)
        converged |= newly
        active &= ~newly
        if not active.any():
            break
        pending = active.copy()
        w_new, d_new, c_new = np.asarray(w).copy(), np.asarray(deltas).copy(), c.copy()
        rel_step = np.full(B, np.inf)  # the last trial's step relative to the point
        while True:
            dw, dd = step_b(r, Jg, Jl, jnp.asarray(lam), dg, dl)
            rel_step = np.maximum(
                np.max(np.abs(np.asarray(dw)), axis=-1) / (1.0 + np.max(np.abs(w), axis=-1)),
                np.max(np.abs(np.asarray(dd)), axis=(-2, -1))
                / (1.0 + np.max(np.abs(deltas), axis=(-2, -1))),
            )
            c_pred = np.asarray(pred_b(r, Jg, Jl, dw, dd))
            # At the stepped globals each segment keeps the better of its stepped and its old
            # locals (the segments are independent given the globals): one segment whose
            # linear model fails at a stick-slip event then no longer blocks the others' steps.
            cs_step = segment_costs(residuals_b(w + dw, deltas + dd, rest, arrs, base, cfg))
            cs_keep = segment_costs(residuals_b(w + dw, deltas, rest, arrs, base, cfg))
            take = ~(cs_keep < cs_step)
            d_try = np.where(take[..., None], np.asarray(deltas + dd), np.asarray(deltas))
            c_try = np.sum(np.where(take, cs_step, cs_keep), axis=-1)
            ok = pending & np.isfinite(c_try) & (c_try < c)
            rho = (c - c_try) / np.maximum(c - c_pred, 1e-300)
            # Nielsen's damping update from the gain ratio (actual / predicted decrease) on a
            # success, a fixed factor on a failure: a damping that grew without limit over a
            # few failed trials at a stick-slip kink would never come down again.
            lam = np.where(
                ok,
                np.maximum(lam * np.maximum(1 / 3, 1 - (2 * np.clip(rho, 0, 1) - 1) ** 3), 1e-12),
                lam,
            )
            w_new[ok] = np.asarray(w + dw)[ok]
            d_new[ok] = d_try[ok]
            c_new[ok] = c_try[ok]
            bad = pending & ~ok
            lam = np.where(bad, np.minimum(lam * LAM_UP, LAM_MAX), lam)
            pending &= ~ok
            if not pending.any() or np.all(lam[pending] >= LAM_MAX):
                break
        # A start no damping could improve has ended: converged where the last trial step was
        # below ``xtol`` of the point (a local optimum at a stick-slip kink, where the
        # Gauss-Newton model never turns stationary), stalled otherwise.
        at_kink = pending & (rel_step < xtol)
        converged |= at_kink
        active &= ~pending
        iterations[active] = it
        # Small decreases count towards convergence only while the damping does not make the
        # steps small.
        flat = np.where(active & (c - c_new < ftol * c) & (lam < LAM_FLAT), flat + 1, 0)
        for b in np.flatnonzero(active):
            history[b].append(float(c_new[b]))
        w, deltas, c = jnp.asarray(w_new), jnp.asarray(d_new), c_new
        # The cost is half a chi-square: a decrease below CHI2_TOL over CHI2_WINDOW accepted
        # steps moves no parameter by a meaningful fraction of its interval, whatever the
        # damping (at a stick-slip kink the damping stays high and the steps creep on).
        stalled = np.array(
            [len(h) > CHI2_WINDOW and h[-CHI2_WINDOW - 1] - h[-1] < CHI2_TOL for h in history]
        )
        done = active & ((flat >= 3) | stalled)
        converged |= done
        active &= ~done
        if not active.any():
            break
        r, Jg, Jl = jacobian_b(w, deltas, rest, arrs, base, cfg)
        dg_new, dl_new = diag_b(Jg, Jl)
        dg, dl = jnp.maximum(dg, dg_new), jnp.maximum(dl, dl_new)
    _progress(label, int(iterations.max()), c, stream)
    w_np, d_np, m_np = np.asarray(w), np.asarray(deltas), np.asarray(rest)
    return [
        FitResult(
            w_np[b],
            d_np[b],
            m_np[b],
            float(c[b]),
            float(c0[b]),
            int(iterations[b]),
            bool(converged[b]),
            history[b],
            bool(active[b]),
        )
        for b in range(B)
    ]


def refine(
    w0: np.ndarray,
    segs: Segments,
    base: Params,
    cfg: Config,
    *,
    max_iter: int = 50,
    rounds: int = 4,
    stream=None,
) -> list[FitResult]:
    """The final fit of a batch of starts ``w0`` (B, n): the locals fitted afresh from the
    measurements and the friction modes chosen per segment (:func:`reseat_locals`; a search's
    locals, fitted under wrong globals, can sit in a poor basin of a stick-slip segment), then
    Levenberg-Marquardt; the locals re-seated at its optimum and the fit repeated while any
    segment changes (at most ``rounds`` fits; the last is not re-seated). Iterations add up
    over the rounds."""
    B = w0.shape[0]
    S = segs.z.shape[0]
    w = jnp.asarray(w0)
    # The first round starts from the measurements (delta = 0) with the encoder's modes:
    # locals or modes fitted to poor starting globals hold the fit near them (measured from
    # the default start: modes re-seated first, the fit ended with Fs = Fc at 1.6 times the
    # cost; locals fitted first, at 60 times).
    rest = encoder_modes(segs, B)
    deltas = spool_starts(w, jnp.zeros((B, S, N_LOCAL)), rest, segs, base, cfg)
    fits: list[FitResult] = []
    total = np.zeros(B, int)
    for k in range(rounds):
        fits = levenberg_marquardt(
            w, deltas, rest, segs, base, cfg, max_iter=max_iter, stream=stream
        )
        total += np.array([f.iterations for f in fits])
        w = jnp.asarray(np.stack([f.w for f in fits]))
        deltas = jnp.asarray(np.stack([f.deltas for f in fits]))
        rest = jnp.asarray(np.stack([f.rest for f in fits]))
        if k == rounds - 1:
            # The result is always a Levenberg-Marquardt one, its convergence that of the fit
            # with these modes (re-seating after it and discarding that marked a fit at its
            # optimum "not converged").
            break
        rest, deltas, changed = reseat_locals(w, deltas, rest, segs, base, cfg)
        _progress("reseat", k + 1, np.array([changed]), stream)
        if changed == 0:
            break
    return [f._replace(iterations=int(t)) for f, t in zip(fits, total, strict=True)]


SCAN_COARSE = (0.9, 0.94, 0.97, 0.985, 1.0, 1.015, 1.03, 1.06, 1.1)
SCAN_FINE = (0.99, 0.995, 0.998, 0.999, 1.0, 1.001, 1.002, 1.005, 1.01)
SCAN_VOLTS = (-0.01, -0.005, -0.002, -0.001, 0.0, 0.001, 0.002, 0.005, 0.01)
SCAN: dict[str, tuple[float, ...]] = {
    "Fs": SCAN_COARSE,
    "Fc": SCAN_COARSE,
    "Bv": SCAN_COARSE,
    "tau_v": SCAN_FINE,
    "Cd": SCAN_FINE,
    "u0_1": SCAN_VOLTS,
    "u0_2": SCAN_VOLTS,
}
"""What :func:`scan` tries per parameter: factors on a positive one, offsets [V] on a valve
null (1.0 and 0.0: the locals refitted at the fit's own globals, the reference). The friction
terms act through stick-slip events and get the coarse factors; ``tau_v`` and ``Cd`` shape
every pressure trace and are known to 0.1 %, so they get the fine ones. Every list has the
same length: one compiled batch for all. Measured on the bundled logs: eleven entries (0.85
to 1.15, 0.98 to 1.02) cost 2.1 s a scan; seven (0.9 0.95 0.98 ... 1.1) 1.3 s, but without the
steps 0.97 and 0.985 the fit from the equation-error start ended at cost 7732 instead of 7365;
nine (these) give the eleven's results on all ten random guesses of bench.identify_starts."""


def scan(fr: FitResult, name: str, segs: Segments, base: Params, cfg: Config, iters: int = 8):
    """The free parameter ``name`` scanned about a fit's optimum: the globals of ``fr`` with
    ``name`` moved by each of :data:`SCAN`, every segment's locals refitted (friction modes
    held), all in one batch.

    Why: the stick-slip events make the cost piecewise smooth with steps between the pieces.
    ``F_s`` acts only through break-away events: a segment whose piston stays stuck at the
    fitted ``F_s`` but would break away at a slightly lower one has a cost that is flat in
    ``F_s`` on one side and steps down on the other; a sticking event that flips with ``F_c``
    does the same. No derivative sees the step, so Levenberg-Marquardt stops at its edge.
    Measured on the bundled logs (50 ms segments, scans with factors 0.85 to 1.15): the fit
    from the equation-error start (:mod:`identify.initial`) stopped at cost 9.6e3 with ``F_c``
    13.39 N; the ``F_c`` scan found 7.69e3 at 0.97 times that and an ``F_s`` scan then 7.45e3
    (the best optimum known, 7.26e3). A fit that a poor random start ended in, ``F_s`` =
    16.41 N at cost 1.09e4 (one segment holding 3.5e3 of it), scanned to 7.5e3 at 0.97 times
    that.

    Returns ``(shift, w (n,), deltas (S, 6), cost)`` of the lowest total cost."""
    values = values_of(fr.w, cfg.free)
    log = BOUNDS[name].log
    steps = SCAN[name]
    ws = [
        w_of(dict(values, **{name: values[name] * f if log else values[name] + f}), cfg.free)
        for f in steps
    ]
    B = len(steps)
    d0 = jnp.asarray(np.repeat(np.asarray(fr.deltas)[None], B, 0))
    m0 = jnp.asarray(np.repeat(np.asarray(fr.rest)[None], B, 0))
    d, c = fit_locals(np.stack(ws), d0, m0, segs, base, cfg, iters)
    total = np.sum(c, axis=-1)
    k = int(np.argmin(np.where(np.isfinite(total), total, np.inf)))
    return steps[k], ws[k], np.asarray(d[k]), float(total[k])


def polish(
    fr: FitResult,
    segs: Segments,
    base: Params,
    cfg: Config,
    *,
    max_iter: int = 50,
    sweeps: int = 3,
    stream=None,
) -> tuple[FitResult, list[dict]]:
    """The fit ``fr`` continued across the cost's steps (a pattern search at the kinks,
    Levenberg-Marquardt on the smooth pieces): every free parameter in turn is scanned
    (:func:`scan`), and where a move lowers the cost by more than ``SWITCH_GAIN``,
    Levenberg-Marquardt goes on from there (modes held). Sweeps over the parameters repeat
    while one helps (at most ``sweeps``). Returns the final fit and one record per scan."""
    records: list[dict] = []
    reference = {n: 1.0 if BOUNDS[n].log else 0.0 for n in cfg.free}
    for _ in range(sweeps):
        improved = False
        for name in cfg.free:
            shift, w, d, c = scan(fr, name, segs, base, cfg)
            rec = {"parameter": name, "shift": shift, "cost_scanned": c, "cost_before": fr.cost}
            records.append(rec)
            _progress(f"scan {name}", len(records), np.array([shift, c]), stream)
            if shift == reference[name] or c > fr.cost - SWITCH_GAIN:
                continue
            new = levenberg_marquardt(
                w[None], d[None], np.asarray(fr.rest)[None], segs, base, cfg,
                max_iter=max_iter, stream=stream,
            )[0]  # fmt: skip
            rec["cost_after"] = new.cost
            if new.cost < fr.cost - SWITCH_GAIN:
                fr = new._replace(iterations=fr.iterations + new.iterations, cost0=fr.cost0)
                improved = True
        if not improved:
            break
    return fr, records


NULL_EIG = 1e-13
"""Eigenvalues of the Schur complement below this fraction of the largest count as unseen."""


class Curvature(NamedTuple):
    cov_xi: np.ndarray  # (n, n) covariance of xi (log of positive parameters), robust
    cov_gn: np.ndarray  # (n, n) the plain Gauss-Newton covariance s^2 S^-1
    s2: float  # residual variance (chi-square per degree of freedom)
    dof: int
    n_data: int


def _one(w, deltas, segs: Segments):
    """A batch of one start: ``(w (1, n), deltas (1, S, 4), rest (1, S))``, the modes those
    of ``segs``."""
    return jnp.asarray(w)[None], jnp.asarray(deltas)[None], jnp.asarray(segs.rest)[None]


def curvature(w, deltas, segs: Segments, base: Params, cfg: Config) -> Curvature:
    """Covariance of the globals' coordinates ``xi`` at the optimum, locals eliminated: the
    Gauss-Newton one ``s^2 S^-1`` (``S`` the Schur complement of ``J^T J``, ``s^2 = chi^2 /
    dof``) and the cluster-robust one ``S^-1 (sum_s g_s g_s^T) S^-1`` over segments."""
    # Forward mode through the plain period (ad="native": the same values; the default
    # "jacobian" rule is built for reverse mode and compiles far slower under jacfwd).
    cfg_ad = replace(cfg, st=replace(cfg.st, ad="native"))
    r, Jg, Jl = (x[0] for x in jacobian_ad_b(*_one(w, deltas, segs), _arrays(segs), base, cfg_ad))
    Jg = Jg @ jnp.asarray(np.linalg.inv(dxi_dw(w, cfg.free)))  # chain rule to xi
    Hgg, _, Hgl, Hll, _ = _blocks(r, Jg, Jl)
    Hll_inv = jnp.linalg.inv(Hll + 1e-9 * jnp.eye(N_LOCAL))
    S = Hgg - jnp.einsum("sij,sjk,slk->il", Hgl, Hll_inv, Hgl)
    S = 0.5 * (S + S.T)
    # Data: the measured samples (the priors' residuals are counted with the locals they hold).
    n_data = int(np.sum(np.asarray(segs.mask))) * 3
    n_seg = n_real_segments(segs)
    dof = n_data - len(cfg.free) - N_SEGMENT_LOCAL * n_seg - 2 * int(np.sum(segs.first))
    s2 = float(jnp.sum(r**2)) / dof
    # A direction the data do not see (a parameter without effect, as Fs pinned at Fs = Fc
    # where only max(Fs, Fc) matters) makes S singular: those directions are dropped from the
    # inverse and every parameter that loads on them gets an infinite variance.
    ev, V = np.linalg.eigh(np.asarray(S))
    seen = ev > NULL_EIG * max(ev.max(), 1e-300)
    S_inv = (V[:, seen] / ev[seen]) @ V[:, seen].T
    blind = np.any(np.abs(V[:, ~seen]) > 1e-6, axis=1)
    # Cluster-robust ("sandwich") covariance, one cluster per segment: the residuals of a
    # segment are correlated (encoder quantisation of a slowly moving piston is nearly
    # constant for many samples), those of different segments are not. Scores with the
    # locals eliminated: g_s = Jg_s^T r_s - Hgl_s Hll_s^-1 Jl_s^T r_s.
    bl = jnp.einsum("sri,sr->si", Jl, r)
    g = jnp.einsum("sri,sr->si", Jg, r) - jnp.einsum("sij,sjk,sk->si", Hgl, Hll_inv, bl)
    meat = np.asarray(jnp.einsum("si,sj->ij", g, g)) * n_seg / max(n_seg - len(cfg.free), 1)
    cov_robust, cov_gn = S_inv @ meat @ S_inv, s2 * S_inv
    for cov in (cov_robust, cov_gn):
        cov[blind, :] = cov[:, blind] = 0.0
        cov[blind, blind] = np.inf
    return Curvature(cov_robust, cov_gn, s2, dof, n_data)


def second_opinion(
    w0: np.ndarray,
    segs: Segments,
    base: Params,
    cfg: Config,
    *,
    deltas0: np.ndarray | None = None,
    max_nfev: int = 200,
):
    """The same objective by ``scipy.optimize.least_squares`` (trust-region reflective with LSMR
    on the same Jacobian, sparse), started from ``w0`` with the locals ``deltas0`` (default:
    at their measurements, ``delta = 0``) and the friction modes of ``segs`` (the primary
    fit's).

    Returns ``(w, deltas, cost, scipy_result)``."""
    import scipy.optimize

    arrs = _arrays(segs)
    n = len(cfg.free)
    S, R = segs.z.shape[0], 3 * segs.z.shape[1] + N_PRIOR

    def split(x):
        return jnp.asarray(x[:n]), jnp.asarray(x[n:].reshape(S, N_LOCAL))

    def fun(x):
        return np.asarray(residuals_b(*_one(*split(x), segs), arrs, base, cfg)).ravel()

    import scipy.sparse

    # Sparsity: every residual depends on the globals and on its own segment's locals.
    rows_g = np.repeat(np.arange(S * R), n)
    cols_g = np.tile(np.arange(n), S * R)
    rows_l = np.repeat(np.arange(S * R), N_LOCAL)
    cols_l = (n + np.repeat(np.arange(S), R)[:, None] * N_LOCAL + np.arange(N_LOCAL)).ravel()
    rows = np.concatenate([rows_g, rows_l])
    cols = np.concatenate([cols_g, cols_l])

    def jac(x):
        _, Jg, Jl = jacobian_b(*_one(*split(x), segs), arrs, base, cfg)
        vals = np.concatenate([np.asarray(Jg).ravel(), np.asarray(Jl).ravel()])
        return scipy.sparse.csr_matrix((vals, (rows, cols)), shape=(S * R, n + S * N_LOCAL))

    d0 = np.zeros((S, N_LOCAL)) if deltas0 is None else np.asarray(deltas0)
    x0 = np.concatenate([np.asarray(w0), d0.ravel()])
    res = scipy.optimize.least_squares(
        fun,
        x0,
        jac=jac,
        method="trf",
        x_scale="jac",
        tr_solver="lsmr",
        ftol=1e-12,
        xtol=1e-10,
        gtol=1e-10,
        max_nfev=max_nfev,
    )
    w, d = split(res.x)
    return np.asarray(w), np.asarray(d), float(res.cost), res
