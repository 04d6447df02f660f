"""Residuals and Jacobians of every segment, batched over starts and spread over the devices."""

from __future__ import annotations

from collections import OrderedDict

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from pneuleg_jax import Params

from .coords import LEAKS
from .model import _SEG_AXES, _residuals, segment_residuals
from .segments import N_LOCAL, N_SEGMENT_LOCAL, Config, Segments

FD_STEP_W = 1e-6  # forward-difference step in the bounded coordinates w
FD_STEP_LOCAL = 1e-4  # ... in the local variables' units (1 nm, 1 um/s, 0.1 Pa)


def _jacobian(w, deltas, segs: Segments, base: Params, cfg: Config, firsts):
    """``(r, Jg, Jl)``: residuals (S, R), their Jacobian w.r.t. ``w`` (S, R, n) and each
    segment's w.r.t. its own locals (S, R, 6), by forward differences of batched rollouts
    (:func:`_rollouts`): ``1 + n + 4`` of every segment, and 3 of each of the segments
    ``firsts`` for the initial spools' columns (:func:`_spool_columns`)."""
    n = w.shape[0]
    eg = FD_STEP_W * jnp.eye(n)
    el = FD_STEP_LOCAL * jnp.eye(N_SEGMENT_LOCAL, N_LOCAL)
    ws = jnp.concatenate([w[None], w + eg, jnp.tile(w, (N_SEGMENT_LOCAL, 1))])
    ds = jnp.concatenate([jnp.tile(deltas[None], (1 + n, 1, 1)), deltas[None] + el[:, None, :]])
    res, res_f = _rollouts(ws, ds, segs, base, cfg, firsts, _spool_deltas(deltas, firsts))
    r = res[0]
    Jg = (res[1 : 1 + n] - r) / FD_STEP_W
    Jl = (res[1 + n :] - r) / FD_STEP_LOCAL
    Jl = jnp.concatenate([Jl, _spool_columns(res_f, firsts, deltas.shape[0])])
    return r, jnp.moveaxis(Jg, 0, -1), jnp.moveaxis(Jl, 0, -1)


def _local_jacobian(w, deltas, segs: Segments, base: Params, cfg: Config, firsts):
    """``(r, Jl)``: as :func:`_jacobian` without the globals' columns (``1 + 4`` rollouts of
    every segment, 3 of each of ``firsts``)."""
    el = FD_STEP_LOCAL * jnp.eye(N_SEGMENT_LOCAL, N_LOCAL)
    ws = jnp.tile(w, (1 + N_SEGMENT_LOCAL, 1))
    ds = jnp.concatenate([deltas[None], deltas[None] + el[:, None, :]])
    res, res_f = _rollouts(ws, ds, segs, base, cfg, firsts, _spool_deltas(deltas, firsts))
    r = res[0]
    Jl = jnp.concatenate([(res[1:] - r) / FD_STEP_LOCAL,
                          _spool_columns(res_f, firsts, deltas.shape[0])])  # fmt: skip
    return r, jnp.moveaxis(Jl, 0, -1)


def _rollouts(ws, ds, segs: Segments, base: Params, cfg: Config, firsts, d_first):
    """The residuals (K, S, R) of every segment at each of ``K`` globals ``ws`` (K, n) with
    its locals ``ds`` (K, S, 6), and (J, F, R) of the segments ``firsts`` (F,) at ``ws[0]``
    with their locals ``d_first`` (J, F, 6): every rollout a lane of one vmapped call, so
    that the integration passes' loop runs once (a second loop for the few ``firsts`` would
    pay the loop's cost per pass, most of it independent of the lanes, again)."""
    K, S = ds.shape[:2]
    J, F = d_first.shape[:2]
    lane_w = jnp.concatenate([jnp.repeat(ws, S, axis=0), jnp.tile(ws[0], (J * F, 1))])
    lane_d = jnp.concatenate([ds.reshape(K * S, -1), d_first.reshape(J * F, -1)])
    lane_seg = jnp.concatenate([jnp.tile(jnp.arange(S), K), jnp.tile(firsts, J)])
    lanes = jax.tree.map(lambda a: a[lane_seg], segs)
    res = jax.vmap(segment_residuals, (0, 0, _SEG_AXES, None, None))(lane_w, lane_d, lanes,
                                                                     base, cfg)  # fmt: skip
    return res[: K * S].reshape(K, S, -1), res[K * S :].reshape(J, F, -1)


def _spool_deltas(deltas, firsts):
    """The locals (3, F, 6) of the segments ``firsts``: as they are, then each initial spool
    moved by the difference step (:func:`_spool_columns`)."""
    d = deltas[firsts]
    el = FD_STEP_LOCAL * jnp.eye(N_LOCAL)[N_SEGMENT_LOCAL:]
    return jnp.concatenate([d[None], d[None] + el[:, None, :]])


def _spool_columns(res_f, firsts, S: int):
    """The residuals' forward differences (2, S, R) in the last two locals, a log's initial
    spools, from the rollouts ``res_f`` (3, F, R) of :func:`_spool_deltas` on ``firsts``.

    Only a log's first segment has them (``identify.model.simulate_segment`` multiplies them by
    ``seg.first``): every other segment's columns are zero, and its two rollouts would repeat
    its base one exactly. Skipping them saves 2 of the local Jacobian's 7 rollouts a segment
    and 2 of the full one's ``n + 7``. ``firsts`` may repeat an index or name a segment that is
    not a log's first (the padding of :func:`_firsts`): the same inputs give the same columns,
    zero for the latter, so the scatter keeps what it should."""
    cols = (res_f[1:] - res_f[0]) / FD_STEP_LOCAL
    return jnp.zeros((cols.shape[0], S, cols.shape[2]), cols.dtype).at[:, firsts].set(cols)


FIRSTS_ROUND = 4
""":func:`_firsts` pads each device's list of a log's first segments to a multiple of this, so
that log sets of nearly the same count share one compilation."""


def _firsts(first: np.ndarray, n_dev: int) -> np.ndarray:
    """Each device's indices (within its share of the ``len(first)`` segments, split evenly)
    of a log's first segments (``first`` > 0), padded by repeating its first entry (or 0) to
    the same multiple of :data:`FIRSTS_ROUND`: ``(n_dev * F,)`` int32, device ``d``'s at
    ``d * F``."""
    per = len(first) // n_dev
    idx = [np.flatnonzero(np.asarray(first[d * per : (d + 1) * per]) > 0) for d in range(n_dev)]
    F = -(-max(1, *map(len, idx)) // FIRSTS_ROUND) * FIRSTS_ROUND
    pad = [np.concatenate([i, np.full(F - len(i), i[0] if len(i) else 0)]) for i in idx]
    return np.concatenate(pad).astype(np.int32)


_PLACED: OrderedDict = OrderedDict()
"""The last :data:`_PLACED_MAX` segment sets and parameters laid out over the devices, keyed by
their arrays' identities (:func:`_over_devices`)."""
_PLACED_MAX = 4


def _over_devices(w, deltas, rest, segs: Segments, base: Params):
    """The arguments laid out over every device JAX sees: the segments (and the starts' locals
    (B, S, 6) and modes (B, S)) split along the segments, padded to a whole number per device
    by repeating the last (the caller drops the padding's results), the rest replicated. Given
    the globals the segments are independent rollouts, so each device runs its share. On 2 CPU
    devices the local Jacobians of the bundled logs take about two thirds of one device's
    time. Returns the arguments and the padded segment count.

    The segments and ``base`` are the same in every call of a stage, and laying them out took
    5 of a residual evaluation's 8.4 ms (the bundled logs, one start): they are laid out once
    and kept (:data:`_PLACED`) unless a NumPy array among them could change under the key."""
    devices = jax.devices()
    mesh = Mesh(np.asarray(devices), ("segments",))
    n_seg = int(np.shape(deltas)[1])
    keep = np.minimum(np.arange(-(-n_seg // len(devices)) * len(devices)), n_seg - 1)

    def put(x, axis):
        x = np.take(np.asarray(x), keep, axis=axis)
        return jax.device_put(x, NamedSharding(mesh, P(*([None] * axis), "segments")))

    def whole(x):
        return jax.device_put(np.asarray(x), NamedSharding(mesh, P()))

    leaves = jax.tree.leaves((segs, base))
    key = (tuple(map(id, leaves)), tuple(devices), len(keep))
    held = _PLACED.get(key)  # an entry holds its leaves, so a matching key means the same ones
    if held is not None:
        _PLACED.move_to_end(key)
        placed = held[1]
    else:
        placed = (jax.tree.map(lambda a: put(a, 0) if np.ndim(a) >= 1 else whole(a), segs),
                  jax.tree.map(whole, base))  # fmt: skip
        if not any(isinstance(a, np.ndarray) for a in leaves):  # NumPy arrays can change
            _PLACED[key] = (leaves, placed)  # the leaves held: their ids are not reused
            while len(_PLACED) > _PLACED_MAX:
                _PLACED.popitem(last=False)
    return (whole(w), put(deltas, 1), put(rest, 1), placed[0], placed[1]), len(keep)


ONE_AT_A_TIME = 4
"""Batches of up to this many starts go through the one-start program, one start at a time.
Every batch size is a program of its own to compile, about 5 s each on the bundled logs (11 of
them in a first identification: 3 starts in the search, 2 in Levenberg-Marquardt, 9 in the
scans, 1 after), and for so few starts batching pays little. The forward-difference Jacobian
batched and one start at a time, two devices: 2 starts 54 and 57 ms on the bundled logs' 128
segments, 136 and 143 ms on 376; 3 starts 228 and 288 ms on 376 (the search's few
iterations); 9 starts 216 and 258 ms on 128, so larger batches stay batched. On the bundled
logs the first run took 112 s instead of 158 s, later runs 50 s instead of 59 s (with
:func:`_over_devices`' kept layout). The batched and one-start programs agree to rounding, not
to the bit."""


def _batched(fn, compiler_options: dict | None = None, spools: bool = False):
    """``fn(w, deltas, segs, base, cfg)`` for a batch of starts, each with its own friction
    modes: ``(w (B, n), deltas (B, S, 6), rest (B, S), segs, base, cfg)``, spread over the
    devices (:func:`_over_devices`), compiled with XLA's ``compiler_options`` where given.
    ``spools``: ``fn`` takes the indices of a log's first segments among its share too
    (``firsts``, :func:`_firsts`).

    The results come back on the first device. Left sharded over the segments, every program
    that reduces them (the normal equations, the costs, the search's gradient) was partitioned
    by XLA with cross-device all-reduces, which XLA:CPU runs as in-process rendezvous of the
    devices' threads: the suspect in a 1-minute log's identification that stopped using CPU
    and never returned on a loaded machine (issue 13; not reproduced here). The transfer is a
    copy; the rollouts, the expensive part, stay spread over the devices, and no compiled
    program of an identification holds a collective (tests/test_identify_devices.py). The
    rollouts' loops end with their last lane (:func:`identify.model.simulate_segment`), a test
    over every segment that XLA would partition as an all-reduce per pass; so each device runs
    its share as its own program (``shard_map``), waiting for its own last lane only."""

    def batch(w, deltas, rest, segs: Segments, base: Params, cfg: Config, firsts):
        extra = (firsts,) if spools else ()
        one = lambda w, d, m: fn(w, d, segs._replace(rest=m), base, cfg, *extra)  # noqa: E731
        return jax.vmap(one)(w, deltas, rest)

    def per_device(w, deltas, rest, segs: Segments, base: Params, cfg: Config, firsts):
        mesh = Mesh(np.asarray(jax.devices()), ("segments",))
        along = P(None, "segments")
        specs = (P(), along, along, jax.tree.map(lambda a: P("segments") if np.ndim(a) else P(),
                 segs), jax.tree.map(lambda a: P(), base), P("segments"))  # fmt: skip
        f = jax.shard_map(lambda w, d, m, s, b, i: batch(w, d, m, s, b, cfg, i), mesh=mesh,
                          in_specs=specs, out_specs=along, check_vma=False)  # fmt: skip
        return f(w, deltas, rest, segs, base, firsts)

    def firsts_of(segs: Segments, n_pad: int, n_dev: int) -> np.ndarray:
        """The devices' ``firsts`` over the segments padded to ``n_pad`` as
        :func:`_over_devices` pads them (by repeating the last); a placeholder where ``fn``
        takes none."""
        if not spools:
            return np.zeros(n_dev, np.int32)
        first = np.asarray(segs.first)
        return _firsts(first[np.minimum(np.arange(n_pad), len(first) - 1)], n_dev)

    single = jax.jit(batch, static_argnames=("cfg",), compiler_options=compiler_options)
    sharded = jax.jit(per_device, static_argnames=("cfg",), compiler_options=compiler_options)

    def on_first_device(w, deltas, rest, segs: Segments, base: Params, cfg: Config):
        B = int(np.shape(w)[0])
        if 1 < B <= ONE_AT_A_TIME:
            outs = [on_first_device(w[k : k + 1], deltas[k : k + 1], rest[k : k + 1], segs,
                                    base, cfg) for k in range(B)]  # fmt: skip
            return jax.tree.map(lambda *a: jnp.concatenate(a), *outs)
        devices = jax.devices()
        n_seg = int(np.shape(deltas)[1])
        if len(devices) == 1:
            return single(w, deltas, rest, segs, base, cfg, firsts_of(segs, n_seg, 1))
        args, n_pad = _over_devices(w, deltas, rest, segs, base)
        mesh = Mesh(np.asarray(devices), ("segments",))
        firsts = jax.device_put(firsts_of(segs, n_pad, len(devices)),
                                NamedSharding(mesh, P("segments")))  # fmt: skip
        out = jax.device_put(sharded(*args, cfg, firsts), devices[0])
        return jax.tree.map(lambda a: a[:, :n_seg], out)  # the padding's results dropped

    return on_first_device


def _jacobian_ad(w, deltas, segs: Segments, base: Params, cfg: Config):
    """``(r, Jg, Jl, Ja)`` as :func:`_jacobian`'s ``(r, Jg, Jl)``, by forward-mode AD (the
    derivative of the smooth piece the point lies on), and ``Ja`` (S, R, 2) the residuals'
    derivative in the chambers' leaks ``Params.G1 G2`` [per kg/(s Pa)], the locals held, for
    the leak test (:mod:`identify.leak`; a fitted leak's column is 0, its value replacing the
    plant's): two more directions of the same pushes (on the bundled logs 13 to 15 of them).

    For the curvature: a difference step can straddle a stick-slip event of one segment and
    put a spurious slope in a whole column (measured: the Cd column 20 times too large at the
    bundled logs' optimum, its interval 500 times too narrow).

    The columns are pushed forward one direction at a time (``lax.map`` over the ``n + 8``
    directions, each vmapped over the segments), not all at once as ``jax.jacfwd`` does: the
    program batched over segments and directions together is the slower to compile. On the
    bundled logs' 128 segments, first call (tracing and compilation) against each later one:
    25.1 s and 0.07 s with ``jacfwd``, 18.6 s and 0.11 s so (two devices, medians of three
    runs); 48 s and 0.17 s against 24 s and 0.28 s on one device (both fused). Compiled
    without instruction fusion (:data:`UNFUSED`), which halves its compilation."""
    n = w.shape[0]
    m = n + N_LOCAL
    E = jnp.eye(m + len(LEAKS))
    G = jnp.stack([jnp.asarray(getattr(base, k), jnp.result_type(w)) for k in LEAKS])

    def one(d, seg):
        def f(w, d, G):
            leaky = base._replace(**dict(zip(LEAKS, G, strict=True)))
            return segment_residuals(w, d, seg, leaky, cfg)

        J = jax.lax.map(lambda e: jax.jvp(f, (w, d, G), (e[:n], e[n:m], e[m:]))[1], E)
        return f(w, d, G), J[:n].T, J[n:m].T, J[m:].T

    return jax.vmap(one, (0, _SEG_AXES))(deltas, segs)


UNFUSED = {"xla_disable_hlo_passes": "fusion"}
"""XLA options for :func:`_jacobian_ad`'s program: no instruction fusion. Its loop body, the
tangents' with the primal's, is about 8100 HLO instructions against the residuals' 2450, and
XLA:CPU's fusion pass grows faster than their count (7.6 s against 0.5 s); the fused kernels
then took LLVM another 13 s. Without fusion every elementwise operation is a kernel of its
own: quick to compile, slower to run where the arrays are small. ``python -m
bench.identify_compile`` (one device; tracing and compilation, then the median later call):
on 0.6 s of the bundled plant's PRBS (16 segments) 29.1 s and 0.081 s fused, 14.1 s and
0.18 s not; on 4.8 s (104 segments) 25.8 s and 0.11 s against 14.0 s and 0.31 s; the
Jacobians agree to 1.2e-13 relative. An identification calls it once: the end-to-end test
of tests/test_e2e.py took 158 and 110 s before, 84 and 82 s after. The 10-minute rig-5 log's
rest check calls it 39 times (two devices, at the truth): the first call 28.9 s against
14.8 s, the later ones 0.41 s against 0.61 s, 43.7 s against 38.6 s in all. The programs
called hundreds of times stay fused: without fusion they compile 0.6 to 2.8 s sooner and run 1.7
to 2.5 times longer (the same benchmark). Measured again with the segments replayed by passes
(2026-12-24, ``bench/identify_compile.json``): the margin has narrowed, 16.9 s fused against
14.6 s not on 16 segments (0.057 s against 0.11 s a later call), 16.8 s against 13.8 s on 104
(0.069 s against 0.21 s). One call in a bundled identification still favours no fusion by
about 3 s; a 10-minute log's rest check (39 calls on larger chunks) would now likely favour
fusion: not re-measured. On the Zen 5 machine (2026-12-24, 09:24, ``bench/identify_compile.json``):
8.1 s fused against 5.5 s not on 16 segments (0.009 s against 0.044 s a later call), 7.1 s
against 5.4 s on 104 (0.026 s against 0.068 s). Alternately, two runs each: the bundled
identification's first run (one call) 41.1 and 43.3 s fused against 38.7 and 39.1 s not; the
10-minute rig-5 log (``python -m bench.identify_long --minutes 10 --rig 5``) 78 and 80 s fused
against 82 and 87 s not, its rest check 20.6 and 21.3 s against 24.2 and 25.8 s; again at
09:42 to 09:50, as it is now against all unfused, on a noisier machine: 88 and 95 s against 88
and 102 s, the rest check 22.5 and 24.4 s against 25.5 and 29.1 s, the peak memory 1.9 GB
against 1.6 to 1.7 GB. So a fit on stretches, whose rest check calls the program once per
chunk of segments of the fit's own shape, takes it fused (:data:`jacobian_ad_fused_b`), the
curvature then too (one program); other fits take it without fusion."""

jacobian_b = _batched(_jacobian, spools=True)
jacobian_ad_b = _batched(_jacobian_ad, UNFUSED)
jacobian_ad_fused_b = _batched(_jacobian_ad)  # for many calls (:data:`UNFUSED`)
local_jacobian_b = _batched(_local_jacobian, spools=True)
residuals_b = _batched(_residuals)
