"""The segments' local variables and friction modes fitted with the globals held."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from pneuleg_jax import Params, valve

from .coords import values_of
from .jacobian import local_jacobian_b, residuals_b
from .model import _arrays
from .normal import RIDGE
from .segments import LOCAL_SCALE, N_LOCAL, N_SEGMENT_LOCAL, Config, Segments

SWITCH_GAIN = 1.0
"""Least decrease of a segment's cost (half chi-square) for which its friction mode is switched."""
RESEAT_ITERS_STALLED = 30
"""Iterations of the locals, afresh, for segments still above :data:`STALLED_CHI2` after a
re-seating (:func:`refit_stalled`). A segment with several stick-slip events has kinks in its
locals' cost, and its locals crawl: on a random rig's PRBS (``bench.identify_long --rig 5``, 2
minutes) the segment at 14.05 s, where the piston sticks, breaks away and sticks again within
50 ms, stood at chi^2/dof 7938 at the true parameters after 6 iterations and at 0.8 after 30
(125 and 1.1 in a 14.3 s run of the same rig, ``tests/test_identify_stretches.py``)."""
STALLED_CHI2 = 3.0
"""Chi-square per degree of freedom of a segment above which its locals are taken as not
converged (noise alone: about 1, with a standard deviation of 0.12 on a segment of 50 rows)."""


def encoder_modes(segs: Segments, B: int) -> jnp.ndarray:
    """The friction modes (B, S) the encoder suggests: at rest where it shows no motion."""
    return jnp.tile(jnp.asarray(segs.rest, bool)[None], (B, 1))


@jax.jit
def _local_lm_step(r, Jl, lam):
    """Each segment's damped Gauss-Newton step (B, S, 6), damping ``lam`` (B, S)."""
    H = jnp.einsum("bsri,bsrj->bsij", Jl, Jl)
    diag = jnp.diagonal(H, axis1=-2, axis2=-1) + 1e-9
    H = H + (lam[..., None] * diag)[..., None] * jnp.eye(N_LOCAL) + RIDGE * jnp.eye(N_LOCAL)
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


def per_dof(chi2_seg: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Each segment's chi-square per degree of freedom: three samples a row, less its locals."""
    return chi2_seg / np.maximum(3 * rows - N_SEGMENT_LOCAL, 1)


def segment_chi2(
    w, deltas, rest, segs: Segments, base: Params, cfg: Config
) -> tuple[np.ndarray, np.ndarray]:
    """Every segment's chi-square (B, S) at globals ``w`` (B, n), and per degree of freedom."""
    r = residuals_b(jnp.asarray(w), jnp.asarray(deltas), jnp.asarray(rest), _arrays(segs), base,
                    cfg)  # fmt: skip
    c = 2.0 * segment_costs(r)
    return c, per_dof(c, np.asarray(jnp.sum(segs.mask, axis=1)))


def refit_stalled(w, rest, deltas, segs: Segments, base: Params, cfg: Config):
    """The locals and modes ``rest`` (B, S), ``deltas`` (B, S, 6) at the globals ``w`` (B, n),
    refitted afresh with :data:`RESEAT_ITERS_STALLED` iterations in both modes where a real
    segment's chi-square per degree of freedom is above :data:`STALLED_CHI2` (all segments of
    the batch then, each keeping the better fit: :func:`reseat_locals`). Returns ``(rest,
    deltas, changed count)``."""
    real = np.asarray(segs.log_index) >= 0
    if not np.any(real & (segment_chi2(w, deltas, rest, segs, base, cfg)[1] > STALLED_CHI2)):
        return rest, deltas, 0
    return reseat_locals(w, deltas, rest, segs, base, cfg, RESEAT_ITERS_STALLED,
                         from_current=False)  # fmt: skip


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


def reseat_locals(w, deltas, rest, segs: Segments, base: Params, cfg: Config, iters: int = 8,
                  from_current: bool = True):  # fmt: skip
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

    ``from_current`` False: ``deltas`` are the measurements themselves (zero, fresh
    segments), so the fit from the current locals in the other mode is the fresh one; it is
    not run twice.

    Returns ``(rest (B, S), deltas (B, S, 6), changed count)``."""
    arrs = _arrays(segs)
    rest, deltas = jnp.asarray(rest), jnp.asarray(deltas)
    best_c = segment_costs(residuals_b(jnp.asarray(w), deltas, rest, arrs, base, cfg))
    limit = best_c - SWITCH_GAIN
    # Afresh: from the measurements, the initial spools as they are or at rest or null.
    zero = spool_starts(w, jnp.zeros_like(deltas).at[..., 4:].set(deltas[..., 4:]), rest,
                        segs, base, cfg)  # fmt: skip
    changed = np.zeros(best_c.shape, bool)
    trials = [(rest, zero), (~rest, zero)]
    if from_current:
        trials.append((~rest, deltas.at[..., 1].set(0.0)))
    for mode, d_start in trials:
        d, c = fit_locals(w, d_start, mode, segs, base, cfg, iters)
        better = (c < limit) & (c < best_c)
        rest = jnp.where(jnp.asarray(better), mode, rest)
        deltas = jnp.where(jnp.asarray(better)[..., None], d, deltas)
        best_c = np.where(better, c, best_c)
        changed |= better
    return rest, deltas, int(changed.sum())
