"""Scans of each parameter across the cost's stick-slip steps, Levenberg-Marquardt from there."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from pneuleg_jax import Params

from .coords import BOUNDS, values_of, w_of
from .lm import FitResult, _progress, continue_at_limit, levenberg_marquardt
from .localfit import SWITCH_GAIN, fit_locals
from .segments import Config, Segments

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
    "G1": SCAN_FINE,
    "G2": SCAN_FINE,
}
"""What :func:`scan` tries per parameter: factors on a positive one, offsets [V] on a valve
null (1.0 and 0.0: the locals refitted at the fit's own globals, the reference). The friction
terms act through stick-slip events and get the coarse factors; ``tau_v`` and ``Cd`` shape
every pressure trace and are known to 0.1 %, so they get the fine ones. Every list has the
same length: one compiled batch for all. Nine: without the steps 0.97 and 0.985 the fit from
the equation-error start ended in a poorer optimum on the bundled logs, and more entries gave
the same results on all ten random guesses of ``bench.identify_starts`` at more cost a scan
(2026-12-16, on the logs and cost of then). Rerun on 2026-12-24 (``identify_starts.json``,
each start refined on its own): the ten ended at half chi-square 7170 to 7299, four of them at
7299.32, the equation-error start's own optimum. Before each start was refined on its own, two
ended at 7381, where the equation-error start's fit (8120) went through three sweeps; a fourth
found no move worth :data:`SWITCH_GAIN`. Its z residuals were larger on every log, with Fs
-1.9 %, Fc +0.6 %, Bv -0.4 % and tau_v +0.7 % off the truth together: a valley across the
parameters that moves of one at a time do not follow."""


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
    steps, ws, d, total = _scanned(fr, name, segs, base, cfg, iters)
    k = int(np.argmin(np.where(np.isfinite(total), total, np.inf)))
    return steps[k], ws[k], np.asarray(d[k]), float(total[k])


def scan_costs(fr: FitResult, name: str, segs: Segments, base: Params, cfg: Config,
               iters: int = 8) -> np.ndarray:  # fmt: skip
    """The total cost (half chi-square) at each step of :data:`SCAN` of ``name`` (:func:`scan`'s
    batch): the cost's profile across its steps (:mod:`identify.profile`)."""
    return _scanned(fr, name, segs, base, cfg, iters)[3]


def _scanned(fr: FitResult, name: str, segs: Segments, base: Params, cfg: Config, iters: int):
    """:func:`scan`'s batch: ``(steps, ws, deltas (B, S, 6), total cost (B,))``."""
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
    return steps, ws, d, np.sum(c, axis=-1)


def _continued(w, d, rest, segs: Segments, base: Params, cfg: Config, max_iter: int,
               stream) -> FitResult:  # fmt: skip
    """Levenberg-Marquardt from the globals ``w`` (n,), locals ``d`` (S, 6) and modes ``rest``
    (S,), continued from its end where it stops on its limit (:func:`continue_at_limit`). A
    move across a stick-slip step can land far from the next smooth optimum: on the random
    plant 1 of ``bench.identify_random --seed 2013`` the fourth such run went from half
    chi-square 2153.5 to 2086.8 in its 60 iterations, still falling, and the identification
    was reported failed (its fit stopped on its iteration limit); 11 more iterations converge
    it."""
    w_k, d_k, rest_k = (np.asarray(a)[None] for a in (w, d, rest))
    fit = levenberg_marquardt(w_k, d_k, rest_k, segs, base, cfg, max_iter=max_iter,
                              stream=stream)[0]  # fmt: skip
    return continue_at_limit(fit, segs, base, cfg, max_iter, stream)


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
    Levenberg-Marquardt on the smooth pieces, continued where it stops on its limit:
    :func:`_continued`): every free parameter in turn is scanned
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
            new = _continued(w, d, np.asarray(fr.rest), segs, base, cfg, max_iter, stream)
            rec["cost_after"] = new.cost
            if new.cost < fr.cost - SWITCH_GAIN:
                fr = new._replace(iterations=fr.iterations + new.iterations, cost0=fr.cost0)
                improved = True
        if not improved:
            break
    return fr, records
