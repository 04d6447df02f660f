"""The fit's traces: the multiple-shooting prediction per log, the free run (the whole log open
loop from its first row) and their NRMSE against the log (``identify.fit``'s figures and fit
quality)."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from data.logs import RigLog
from pneuleg_jax import Params, Settings, open_loop, valve
from pneuleg_jax.summary import nrmse

from . import core


def _segment_traces(w, deltas, segs: core.Segments, base, cfg, n_logs, lengths):
    """Per log: the multiple-shooting prediction (each segment from its fitted start), from the
    residuals (the same compiled function as the fit)."""
    r = np.asarray(core.residuals_b(*core._one(w, deltas, segs), core._arrays(segs), base, cfg)[0])
    L = segs.z.shape[1]
    weight = np.asarray(segs.weight)
    out = []
    for i in range(n_logs):
        n = lengths[i]
        cols = {}
        for k, name in enumerate(("z", "p1", "p2")):
            a = np.full(n, np.nan)
            meas = np.asarray(getattr(segs, name))
            for s in np.flatnonzero(segs.log_index == i):
                k0 = int(segs.start[s])
                m = min(n - k0, L)
                a[k0 : k0 + m] = r[s, k * L : k * L + m] / weight[s, k] + meas[s, :m]
            cols[name] = a
        out.append(cols)
    return out, r


def _initial_spools(log: RigLog, p: Params, du1: float, du2: float, spools: str):
    """The spools [m] at a log's first row: at rest for its first voltages, at null, or (a
    pair of voltage equivalents [V]) as the fit estimated them."""
    if isinstance(spools, str) and spools == "null":
        return 0.0, 0.0
    xv = [float(valve.spool_rest(u[0] - du, p)) for u, du in ((log.u1, du1), (log.u2, du2))]
    if not isinstance(spools, str):
        xv = [x + p.Kv * float(e) for x, e in zip(xv, spools, strict=True)]
    return tuple(xv)


def commands(log: RigLog, du1: float, du2: float, n_max: int):
    """A log's voltages less the nulls' offsets ``du1 du2`` [V], padded with the last to
    ``n_max`` rows (every free run of an identification shares one compilation)."""
    pad = n_max - len(log)
    u1 = np.concatenate([log.u1, np.full(pad, log.u1[-1])]) - du1
    u2 = np.concatenate([log.u2, np.full(pad, log.u2[-1])]) - du2
    return jnp.asarray(u1), jnp.asarray(u2)


def free_run(log: RigLog, p: Params, du1: float, du2: float, st: Settings, n_max: int,
             spools="rest"):  # fmt: skip
    """The whole log replayed open loop (``pneuleg_jax.open_loop``), from its first row at rest,
    spools at rest for the first voltages (CONTRACT's ``simulate --open-loop``), at null
    (``spools="null"``) or offset by the fit's estimate (``spools``: two voltage equivalents).
    Padded to ``n_max`` rows so every log shares one compilation."""
    n = len(log)
    u1, u2 = commands(log, du1, du2, n_max)
    xv1, xv2 = _initial_spools(log, p, du1, du2, spools)
    tr = open_loop(
        p, u1, u2, log.Tc, log.z[0], log.p1[0], log.p2[0], st, jnp.asarray(xv1),
        jnp.asarray(xv2),
    )  # fmt: skip
    return {k: np.asarray(getattr(tr, k))[:n] for k in ("z", "p1", "p2")}


def fitted(fr: core.FitResult, segs: core.Segments, base: Params, cfg: core.Config,
           logs: list[RigLog], p: Params, du1: float, du2: float, st: Settings,
           n_max: int):  # fmt: skip
    """Per fitted log: the multiple-shooting prediction of the fit ``fr``, the free run of the
    plant ``p`` from the initial spools the fit estimated, and those spools (two voltage
    equivalents, from the log's first segment); and the weighted residuals. Returns
    ``(segment traces, free runs, spools, residuals)``."""
    lengths = [len(log) for log in logs]
    seg_tr, r = _segment_traces(fr.w, fr.deltas, segs, base, cfg, len(logs), lengths)
    first = [int(np.flatnonzero(segs.log_index == i)[0]) for i in range(len(logs))]
    spool_eq = [np.asarray(fr.deltas)[k, 4:6] * core.LOCAL_SCALE[4:6] for k in first]
    free_tr = [
        free_run(log, p, du1, du2, st, n_max, e) for log, e in zip(logs, spool_eq, strict=True)
    ]
    return seg_tr, free_tr, spool_eq, r


def _fit_quality(names, logs, seg_traces, free_traces):
    out = {}
    for name, log, seg, fr in zip(names, logs, seg_traces, free_traces, strict=True):
        q = {"free_run": {c: nrmse(fr[c], np.asarray(getattr(log, c))) for c in ("z", "p1", "p2")}}
        if seg is not None:
            q["multiple_shooting"] = {
                c: nrmse(seg[c], np.asarray(getattr(log, c))) for c in ("z", "p1", "p2")
            }
        out[name] = q
    return out
