"""One segment simulated from its local variables, and its weighted residuals."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from pneuleg_jax import Params, loop, plant, valve
from pneuleg_jax.flow import flow_law

from .coords import model_of
from .segments import LOCAL_SCALE, SIGMA_SPOOL_PRIOR, SIGMA_V_PRIOR, Config, Segments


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

    # The recorded voltages replayed one integration pass at a time (loop.run_lanes): under the
    # vmap over segments and trial points each lane runs its own passes, and a lane without a
    # friction or stop event in a substep does not pay for the substep's second segment. The
    # readings at each period's start are those of plant.period's scan to rounding
    # (tests/test_lanes.py); on the bundled logs the Jacobians took 0.6 times as long. No
    # derivative rule of Settings.ad applies: the curvature's forward-mode Jacobian goes
    # through the passes themselves.
    rows = jnp.arange(u1.shape[0])

    def record(acc, k, y, u, measured):
        return tuple(jnp.where(rows == k, o, a) for o, a in zip(plant.observe(y), acc, strict=True))

    zero = jnp.zeros(rows.shape, jnp.result_type(u1, float))
    rig = plant.clamped_passes(y, cfg.Tc, p, cfg.st, law)
    (z, p1, p2), _ = loop.run_lanes(rig, loop.REPLAY, rows.shape[0] - 1, record, (zero,) * 3,
                                    sensor=loop.COMMANDS, xs=(u1, u2))  # fmt: skip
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
