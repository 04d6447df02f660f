"""Long logs: the fit on their informative stretches, and what the rest would change.

The fit's cost grows with the rows it fits (a 1-minute log took about 5 minutes here on its
own). Beyond :data:`MAX_FIT_S` seconds of log in all, the logs are cut into windows of
:data:`WINDOW_S` and the fit takes the windows that hold the most of the events that determine
the free parameters, measured as equation error measures them (:mod:`identify.initial`):

- *sliding*: samples where the encoder shows the piston sliding (``F_c``, ``B_v``), and
  *speed*: their speed squared (``B_v`` needs a range of speeds);
- *break-aways*: a rest of ``REST_MIN`` samples that ends in motion (``F_s``);
- *valve transients*: the voltages' jumps (``tau_v``);
- *flow*: the measured pressures' rates, the flows (``C_d``, the flow gain);
- *near null*: samples with a voltage within :data:`NEAR_NULL_V` of the nominal null (the nulls).

Each measure is taken as a share of its total over the logs, and windows are added one at a
time, each the one that raises ``sum_f sqrt(share_f)`` the most: a concave score, so that the
next window is the one that adds what the chosen ones lack, not more of what they have. Windows
next to each other form one stretch, and each stretch is fitted as a log of its own: its
initial spools are unknowns, as any log's (:func:`identify.localfit.spool_starts`).

The rest is not ignored. :func:`check_rest` cuts every row left out into segments, fits their
locals at the fitted globals (:func:`identify.localfit.reseat_locals`; longer where a segment's
locals stalled far above the noise) and takes one Gauss-Newton step of the globals with the
rest's information added to the fit's. The step is
what fitting the rest too would change, to first order: it is reported per parameter as a
fraction of that parameter's 95 % half-width, and a step beyond what the intervals allow jointly
(:func:`rest_step`) is a problem: the stretches did not represent the logs. The rest's
chi-square per degree of freedom is reported beside the fit's.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from scipy.stats import chi2

from data.logs import RigLog, make_log
from pneuleg_jax import Params

from . import localfit
from .curvature import data_and_dof, jacobians_xi, schur_parts
from .initial import REST_MIN, V_SLIDE
from .localfit import refit_stalled, reseat_locals, segment_chi2
from .segments import N_LOCAL, Config, Segments, _slope, make_segments

MAX_FIT_S = 15.0
"""Seconds of log fitted at most (all logs together); longer logs are fitted on stretches."""
WINDOW_S = 1.0
"""Length [s] of the windows the stretches are made of."""
NEAR_NULL_V = 0.2
"""A voltage this close to the nominal null [V] counts as near null."""
JUMP_V = 0.02
"""A voltage change between two samples above this [V] counts as a valve transient."""
MEASURES = ("sliding", "speed", "break_aways", "valve_transients", "flow", "near_null")
RESEAT_ITERS = 6
"""Levenberg-Marquardt iterations of the rest's locals at the fitted globals. The step hardly
depends on them (its score has the locals eliminated to first order: on 105 s of a random
rig's rest T was 241.5, 242.1, 242.1 after 1, 4, 8), the rest's chi-square does: 1.75, 1.51,
1.30, 1.30 per degree of freedom after 1, 4, 6, 8 (a stick-slip segment's locals converge
slowly; those still far above the noise after them are refitted longer:
:func:`identify.localfit.refit_stalled`; in one fit of a random rig's 2-minute PRBS the segment
at 14.05 s alone had made the rest's chi^2/dof 4.8 against the fit's 0.84, an alarm that the
model did not explain the rows left out)."""
MAX_LEFT_OUT = 0.05
"""Largest share of the rest's segments left out of its step (far above the noise with their
locals refitted) for which the check can pass: 1.4 % in the 10-minute rig-5 log."""
N_WORST = 5
"""Segments of the rest named in the report, those the fitted model explains worst."""
ALPHA = 0.01
"""The rest's joint test's false-alarm rate (:func:`rest_step`)."""


class Stretch(NamedTuple):
    log: int  # which log
    a: int  # its first row
    b: int  # one past its last row


def measures(log: RigLog, u0: float, window: int) -> np.ndarray:
    """What each window of ``window`` rows of ``log`` holds of :data:`MEASURES`, (W, 6); the
    last window may be shorter."""
    z = np.asarray(log.z)
    v = _slope(z, log.Tc)
    sliding = np.abs(v) > V_SLIDE
    moving = np.r_[False, np.diff(z) != 0]
    # A break-away: the encoder still for REST_MIN samples, then a count.
    still = np.convolve(~moving, np.ones(REST_MIN), "full")[: len(z)] >= REST_MIN
    breaks = moving & np.r_[False, still[:-1]]
    u = np.stack([np.asarray(log.u1), np.asarray(log.u2)])
    du = np.abs(np.diff(u, axis=1, prepend=u[:, :1]))
    jumps = np.sum(du * (du > JUMP_V), axis=0)
    p = np.stack([np.asarray(log.p1), np.asarray(log.p2)])
    flow = np.sum(np.abs(np.diff(p, axis=1, prepend=p[:, :1])), axis=0)
    near = np.sum(np.abs(u - u0) < NEAR_NULL_V, axis=0)
    per_row = np.stack([sliding, sliding * v**2, breaks, jumps, flow, near], axis=1)
    edges = np.arange(0, len(z), window)
    return np.add.reduceat(per_row.astype(float), edges, axis=0)


def choose(logs: list[RigLog], u0: float, max_fit_s: float = MAX_FIT_S,
           window_s: float = WINDOW_S) -> list[Stretch] | None:  # fmt: skip
    """The stretches to fit, by the greedy rule of the module docstring; None when the logs
    hold at most ``max_fit_s`` seconds (all of them are fitted)."""
    Tc = logs[0].Tc
    if sum(len(log) for log in logs) * Tc <= max_fit_s:
        return None
    window = max(2, int(round(window_s / Tc)))
    per_log = [measures(log, u0, window) for log in logs]
    where = [(i, k) for i, m in enumerate(per_log) for k in range(len(m))]
    rows = np.array([min(window, len(logs[i]) - k * window) for i, k in where])
    x = np.concatenate(per_log)
    total = x.sum(axis=0)
    share = np.where(total > 0, x / np.where(total > 0, total, 1.0), 0.0)
    budget = int(max_fit_s / Tc)
    taken = np.zeros(len(x), bool)
    have = np.zeros(x.shape[1])
    used = 0
    short = rows < window // 2  # a log's last few rows: too short to fit on their own
    while True:
        left = ~taken & ~short & (used + rows <= budget)
        if not left.any():
            break
        gain = np.sum(np.sqrt(have + share), axis=1) - np.sum(np.sqrt(have))
        k = int(np.argmax(np.where(left, gain, -np.inf)))
        taken[k], have, used = True, have + share[k], used + rows[k]
    return _merge([where[k] for k in np.flatnonzero(taken)], logs, window)


def _merge(windows: list[tuple[int, int]], logs: list[RigLog], window: int) -> list[Stretch]:
    """Windows ``(log, k)`` joined into stretches of adjacent windows, in log order."""
    out: list[Stretch] = []
    for i, k in sorted(windows):
        a, b = k * window, min((k + 1) * window, len(logs[i]))
        if out and out[-1].log == i and out[-1].b == a:
            out[-1] = out[-1]._replace(b=b)
        else:
            out.append(Stretch(i, a, b))
    return out


def complement(stretches: list[Stretch], logs: list[RigLog], min_rows: int = 2) -> list[Stretch]:
    """The rows of ``logs`` that ``stretches`` leave out, as stretches (runs shorter than
    ``min_rows`` dropped)."""
    out = []
    for i, log in enumerate(logs):
        a = 0
        for s in sorted(s for s in stretches if s.log == i):
            if s.a - a >= min_rows:
                out.append(Stretch(i, a, s.a))
            a = s.b
        if len(log) - a >= min_rows:
            out.append(Stretch(i, a, len(log)))
    return out


def cut(log: RigLog, s: Stretch) -> RigLog:
    """The rows ``[s.a, s.b)`` of ``log`` as a log of their own, named after it and the times."""
    sl = slice(s.a, s.b)
    t = np.asarray(log.t)
    return make_log(
        t[sl], log.z[sl], log.p1[sl], log.p2[sl], log.u1[sl], log.u2[sl],
        None if log.v is None else log.v[sl],
        None if log.contact is None else log.contact[sl],
        meta=log.meta, source=name(log.source, log, s),
    )  # fmt: skip


def name(base: str, log: RigLog, s: Stretch) -> str:
    """``base@t_a-t_bs``: a stretch's name in the report and its figure's file name."""
    t = np.asarray(log.t)
    return f"{base}@{t[s.a]:.3f}-{t[s.b - 1]:.3f}s"


def check_rest(w, fit_segs: Segments, rest_logs: list[RigLog], sigmas: np.ndarray, segment: int,
               base: Params, cfg: Config, names: list[str] | None = None) -> dict:  # fmt: skip
    """What the rows left out (``rest_logs``, their noise ``sigmas`` (n, 3), their logs' names
    in the report ``names``) would change: the rest cut into segments of ``segment`` rows in
    chunks of the fit's segment count (so that the fit's compiled programs serve), each
    chunk's locals and modes fitted at the globals ``w`` (the segments whose locals stalled,
    longer: :func:`identify.localfit.refit_stalled`), the Schur complements and scores
    summed over the chunks for the step :func:`rest_step` takes (module docstring; ``S g``
    of all segments, ``S_at_noise g_at_noise`` of those at most
    :data:`identify.localfit.STALLED_CHI2` after that, the others counted in
    ``left_out_of_step``), and the
    :data:`N_WORST` segments of highest chi-square per degree of freedom (``worst``: log,
    times, chi^2/dof)."""
    n_fit = int(np.shape(fit_segs.u1)[0])
    segs = make_segments(rest_logs, segment, sigmas, pad_to=n_fit)
    S_all = int(np.shape(segs.u1)[0])
    wb = jnp.asarray(w)[None]

    def take(idx):
        return jax.tree.map(lambda a: a[idx] if np.ndim(a) else a, segs)

    # The locals, chunk by chunk; then those still far above the noise, gathered from all the
    # chunks into as few as they fill, refitted longer (each chunk that held one refitted
    # whole, the 10-minute rig-5 log's rest took 180 s).
    rest, deltas = np.zeros(S_all, bool), np.zeros((S_all, N_LOCAL))
    pd = np.zeros(S_all)  # after the usual iterations
    for k in range(0, S_all, n_fit):
        chunk = take(slice(k, k + n_fit))
        rest0 = jnp.asarray(chunk.rest, bool)[None]
        d0 = jnp.zeros((1, n_fit, N_LOCAL))
        r_k, d_k, _ = reseat_locals(wb, d0, rest0, chunk, base, cfg, RESEAT_ITERS,
                                    from_current=False)  # fmt: skip
        rest[k : k + n_fit], deltas[k : k + n_fit] = np.asarray(r_k[0]), np.asarray(d_k[0])
        pd[k : k + n_fit] = segment_chi2(wb, d_k, r_k, chunk, base, cfg)[1][0]
    stalled = np.flatnonzero((np.asarray(segs.log_index) >= 0) & (pd > localfit.STALLED_CHI2))
    for k in range(0, len(stalled), n_fit):
        idx = stalled[k : k + n_fit]
        idx = np.concatenate([idx, np.full(n_fit - len(idx), idx[-1])])  # filled with a repeat
        r_k, d_k, _ = refit_stalled(wb, rest[idx][None], deltas[idx][None], take(idx), base,
                                       cfg)  # fmt: skip
        rest[idx], deltas[idx] = np.asarray(r_k[0]), np.asarray(d_k[0])

    n = len(cfg.free)
    S_rest, g_rest = np.zeros((n, n)), np.zeros(n)
    S_use, g_use = np.zeros((n, n)), np.zeros(n)  # of the segments at the noise
    chi2, n_data, dof, n_seg, n_out = 0.0, 0, 0, 0, 0
    seg_chi2, seg_log, seg_start, seg_rows = [], [], [], []
    for k in range(0, S_all, n_fit):
        chunk = take(slice(k, k + n_fit))._replace(rest=jnp.asarray(rest[k : k + n_fit]))
        real = np.asarray(chunk.log_index) >= 0
        # one call per chunk: the program fused (identify.jacobian.UNFUSED)
        r, Jg, Jl, _ = jacobians_xi(w, jnp.asarray(deltas[k : k + n_fit]), chunk, base, cfg,
                                    True)  # fmt: skip
        S_s, g = schur_parts(r, Jg, Jl)
        c_k = np.asarray(jnp.sum(r**2, axis=1))
        # The step is first order: a segment whose locals are still far from the noise (a
        # break-away at its threshold, a cliff in F_s, or a basin the refit did not leave)
        # would steer it by a gradient that refitting does not follow. Measured on the
        # 10-minute rig-5 log at the fitted parameters (every one within 0.06 % of the truth):
        # T = 37.9 with all 11700 segments, 9.4 without the 166 (1.4 %) above the limit.
        rows_k = np.asarray(jnp.sum(chunk.mask, axis=1))
        use = real & (localfit.per_dof(c_k, rows_k) <= localfit.STALLED_CHI2)
        S_rest += S_s[real].sum(axis=0)
        g_rest += g[real].sum(axis=0)
        S_use += S_s[use].sum(axis=0)
        g_use += g[use].sum(axis=0)
        n_out += int(real.sum() - use.sum())
        chi2 += float(jnp.sum(r[real] ** 2))
        seg_chi2.append(c_k[real])
        seg_log.append(np.asarray(chunk.log_index)[real])
        seg_start.append(np.asarray(chunk.start)[real])
        seg_rows.append(rows_k[real])
        rows, left = data_and_dof(chunk, 0)
        n_data, dof, n_seg = n_data + rows, dof + left, n_seg + int(real.sum())
    names = names or [log.source for log in rest_logs]
    c, li, a, length = (np.concatenate([*x, np.zeros(0, int)]) for x in
                        (seg_chi2, seg_log, seg_start, seg_rows))  # fmt: skip
    per_dof = localfit.per_dof(c, length)
    worst = []
    for k in np.argsort(-per_dof)[:N_WORST]:
        t = np.asarray(rest_logs[li[k]].t)
        to_s = float(t[a[k] + int(length[k]) - 1])
        worst.append({"log": names[li[k]], "from_s": float(t[a[k]]), "to_s": to_s,
                      "chi2_per_dof": float(per_dof[k])})  # fmt: skip
    return {"S": S_rest, "g": g_rest, "chi2": chi2, "n_data": n_data, "segments": n_seg,
            "dof": dof, "worst": worst, "left_out_of_step": n_out, "S_at_noise": S_use,
            "g_at_noise": g_use}  # fmt: skip


def rest_step(S_fit: np.ndarray, part: dict, cov_xi: np.ndarray, s2_fit: float,
              free: tuple[str, ...], z95: float) -> dict:  # fmt: skip
    """The report's entry from :func:`check_rest`'s sums: the step ``-(S_fit + S_rest)^-1
    g_rest`` in ``xi`` per parameter over its 95 % half-width (of ``cov_xi``, the fit's), and
    the joint test.

    Were the rest of the same plant as the stretches, the step would be about the stretches'
    own estimation error, so each parameter's step stays inside its interval in 95 % of cases,
    and with seven parameters the largest leaves it in about a third: the largest alone is no
    test. The joint one is ``T = step^T cov_xi^-1 step``, about chi-square with as many degrees
    of freedom as determined parameters; the rest is at odds with the stretches when ``T``
    exceeds its ``1 - ALPHA`` quantile. The rest's chi-square per degree of freedom is given
    beside the fit's. The step leaves out the segments whose locals stayed far above the noise
    (:func:`check_rest`); where they are more than :data:`MAX_LEFT_OUT` of the rest, the step is
    that of all segments, and the check does not pass: the rest is then not explained, whatever
    the step says."""
    few_out = part["left_out_of_step"] <= MAX_LEFT_OUT * part["segments"]
    S, g = (part["S_at_noise"], part["g_at_noise"]) if few_out else (part["S"], part["g"])
    step = -np.linalg.pinv(S_fit + S) @ g
    var = np.diag(cov_xi)
    seen = np.isfinite(var) & (var > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        frac = np.where(seen, np.abs(step) / (z95 * np.sqrt(np.where(seen, var, 1.0))), 0.0)
    k = int(seen.sum())
    T = float(step[seen] @ np.linalg.pinv(cov_xi[np.ix_(seen, seen)]) @ step[seen]) if k else 0.0
    limit = float(chi2.ppf(1.0 - ALPHA, k)) if k else 0.0
    return {
        "step_over_half_width": dict(zip(free, (float(f) for f in frac), strict=True)),
        "largest": float(frac.max()) if len(frac) else 0.0,
        "T": T,
        "T_limit": limit,
        "dof_T": k,
        "chi2_per_dof_rest": part["chi2"] / max(part["dof"], 1),
        "chi2_per_dof_fit": s2_fit,
        "segments": part["segments"],
        "left_out_of_step": part["left_out_of_step"],
        "worst": part["worst"],
        "passed": bool(T <= limit and few_out),
    }


def summary(chosen: list[Stretch] | None, logs: list[RigLog], names: list[str],
            max_fit_s: float | None, rest: dict | None) -> dict:  # fmt: skip
    """``identification.json``'s ``stretches``: whether the fit took stretches, which, how much
    of the logs they hold, and :func:`rest_step`'s entry."""
    Tc = logs[0].Tc
    total = sum(len(log) for log in logs) * Tc
    if chosen is None:
        return {"used": False, "max_fit_s": max_fit_s, "logs_s": total}
    return {
        "used": True,
        "max_fit_s": max_fit_s,
        "window_s": WINDOW_S,
        "logs_s": total,
        "fitted_s": sum(s.b - s.a for s in chosen) * Tc,
        "stretches": [
            {
                "log": names[s.log],
                "from_s": float(logs[s.log].t[s.a]),
                "to_s": float(logs[s.log].t[s.b - 1]),
            }
            for s in chosen
        ],  # fmt: skip
        "rest": rest,
    }


def line(q: dict, fitted_s: float, total_s: float) -> str:
    """The problem's sentence when the rest is not explained (more than :data:`MAX_LEFT_OUT`
    of its segments far above the noise) or at odds with the stretches: what it would
    change, and the two explanations (the stretches miss what the rest holds, or the model's
    own error, not the noise, limits what these logs say; a longer fit tells which). The
    integration is named: a random rig integrated at 6 substeps a period failed so on 10 and on
    2 minutes of PRBS (T = 88 and 242 against 18.5), the same rig integrated at the
    identifier's 1 passed (T = 4.9 on 2 minutes, every interval holding the truth)."""
    worst = max(q["step_over_half_width"], key=q["step_over_half_width"].__getitem__)
    n, m = q["left_out_of_step"], q["segments"]
    if n > MAX_LEFT_OUT * m:
        return (
            f"{n} of the {m} segments of the {total_s - fitted_s:.0f} s of log left out of the"
            f" fit ({100 * n / m:.2g} %) stay far above the noise at the fitted parameters"
            f" (chi^2/dof above {localfit.STALLED_CHI2:g} with their locals refitted; the rest's"
            f" chi^2/dof {q['chi2_per_dof_rest']:.3g} against the fit's"
            f" {q['chi2_per_dof_fit']:.3g}): the model does not explain the rest, and the check"
            f" of what it would change cannot stand on the others"
        )
    return (
        f"the {total_s - fitted_s:.0f} s of log left out of the fit (its {fitted_s:.0f} s of"
        f" stretches) would move the parameters beyond their intervals (T = {q['T']:.3g} >"
        f" {q['T_limit']:.3g}; {worst} by {q['largest']:.2g} times its 95 % half-width; the"
        f" rest's chi^2/dof {q['chi2_per_dof_rest']:.3g} against the fit's"
        f" {q['chi2_per_dof_fit']:.3g}): the stretches miss something the rest holds, or the"
        f" model's own error, not the noise, limits what these logs determine (its integration"
        f" among the suspects: --n-sub; fit more of the logs, --max-fit-s, to tell which)"
    )
