"""Equation-error estimates of the free parameters: a start that does not depend on the guess.

The output-error fit (``identify.core``) is rugged: the stick-slip events give it local optima,
and from a poor guess Levenberg-Marquardt ends in one of them (measured on the bundled logs:
from random guesses across the bounds, the fit ended at 4 to 70 times the best cost). The
logs themselves give a start near the optimum, by solving the model's equations with the
measured states put in (equation error, the classic first step of a rig identification):

- friction, from the equation of motion (eq. 1) integrated over windows where the encoder
  shows the piston sliding one way: ``m (v_b - v_a) = int F_app dt - F_c d T_w - B_v (z_b - z_a)``
  with ``F_app`` from the measured pressures and ``v_a v_b`` from the encoder's slope. Linear in
  ``F_c B_v``: least squares;
- static friction, from the applied force at each break-away: where the piston leaves a rest
  away from the stops, ``F_s ~ d F_app`` at the moment it broke away, taken as the time the
  net force ``F_s - F_c`` needs to carry it one encoder count before the count changes;
- the flow gain ``C_d`` and the valve lag ``tau_v``, from the chamber equation (eq. 3)
  integrated over windows: ``dp + k p dV / V = C_d k R (T_s q_in - T_i q_out) / V dt`` with the
  flows of unit ``C_d`` at the measured pressure and the spool driven through the lag (eq. 6)
  by the logged voltages. Linear in ``C_d`` for a given ``tau_v``; ``tau_v`` is the one of the
  least residual on a logarithmic grid, and where the valve nulls are free, so are each
  valve's null offset on a grid (each chamber sees only its own valve; one ``C_d`` for both).

Noise in the measured states biases these estimates (errors in the variables), and the leak of
the bundled logs is not in them either: they are starts, and the output-error fit finishes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from data import sensors
from data.logs import RigLog
from pneuleg_jax import Params, Settings, chamber, mechanics, valve
from pneuleg_jax.constants import P_ATM
from pneuleg_jax.flow import flow_law

from .segments import _slope

FRICTION_WINDOW = 20  # samples per window of the equation of motion
FLOW_WINDOW = 10  # samples per window of the chamber equation
V_SLIDE = 5e-3  # m/s: |encoder slope| above which a sample counts as sliding
STOP_MARGIN = 2e-3  # m: windows and rests this close to a stop are left out (stop forces)
REST_MIN = 10  # samples: a rest is at least this long before a break-away counts
TAU_GRID = np.geomspace(0.5e-3, 30e-3, 49)  # s: the valve lags tried
TAU_SLOWEST = 10e-3  # s: the slowest lag a real MPYE shows; its transient is skipped
NULL_COARSE = np.linspace(-0.3, 0.3, 25)  # V: valve-null offsets tried first (nulls free)
NULL_FINE = np.linspace(-0.025, 0.025, 11)  # V: then about the best of those
_DEFAULT_SETTINGS = Settings()


@dataclass
class Estimate:
    """Equation-error values (SI) of the parameters the logs could give, and how."""

    values: dict[str, float] = field(default_factory=dict)
    notes: dict[str, str] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)


def _friction(logs: list[RigLog], forces: list[np.ndarray], p: Params, est: Estimate) -> None:
    rows, rhs = [], []
    for log, F in zip(logs, forces, strict=True):
        z, Tc = np.asarray(log.z), log.Tc
        v = _slope(z, Tc, 5)
        d = np.sign(v)
        ok = (np.abs(v) > V_SLIDE) & (z > STOP_MARGIN) & (z < p.s - STOP_MARGIN)
        n = len(z)
        W = FRICTION_WINDOW
        for a in range(0, n - W, W):
            b = a + W
            if not (np.all(ok[a : b + 1]) and np.all(d[a : b + 1] == d[a])):
                continue
            int_F = Tc * (0.5 * F[a] + F[a + 1 : b].sum() + 0.5 * F[b])
            rows.append([d[a] * W * Tc, z[b] - z[a]])
            rhs.append(int_F - p.m * (v[b] - v[a]))
    est.counts["friction_windows"] = len(rows)
    if len(rows) < 4:
        est.notes["Fc"] = est.notes["Bv"] = "too few sliding windows in the logs"
        est.notes["Fs"] = "no Coulomb friction estimate to compare break-away forces with"
        return
    X, y = np.asarray(rows), np.asarray(rhs)
    (Fc, Bv), *_ = np.linalg.lstsq(X, y, rcond=None)
    if Fc > 0:
        est.values["Fc"] = float(Fc)
    else:
        est.notes["Fc"] = f"equation error gave Fc = {Fc:.3g} N <= 0"
    if Bv > 0:
        est.values["Bv"] = float(Bv)
    else:
        est.notes["Bv"] = f"equation error gave Bv = {Bv:.3g} N s/m <= 0"
    _static(logs, forces, p, est)


def _static(logs: list[RigLog], forces: list[np.ndarray], p: Params, est: Estimate) -> None:
    Fc = est.values.get("Fc", p.Fc)
    count = sensors.ENCODER_RESOLUTION_M
    found = []
    for log, F_raw in zip(logs, forces, strict=True):
        z, Tc = np.asarray(log.z), log.Tc
        F = np.convolve(F_raw, np.ones(5) / 5, mode="same")  # +-2 samples: PSE520 noise
        moved = np.flatnonzero(np.diff(z) != 0.0) + 1  # first sample of each new count
        start = 0  # first sample of the current count
        for k in moved.tolist():
            rest_len, start = k - start, k  # samples at the same count before k
            if rest_len < REST_MIN or not STOP_MARGIN < z[k - 1] < p.s - STOP_MARGIN:
                continue
            d = math.copysign(1.0, z[k] - z[k - 1])
            # Break-away: the net force F_s - F_c carries the piston one count in about
            # sqrt(2 count m / (F_s - F_c)); F_s - F_c taken as d F_app - F_c at the count.
            excess = max(d * F[k] - Fc, 0.5)
            lead = int(round(math.sqrt(2.0 * count * p.m / excess) / Tc))
            found.append(d * F[max(k - 1 - lead, k - rest_len)])
    est.counts["break_aways"] = len(found)
    if found and np.median(found) > Fc:
        est.values["Fs"] = float(np.median(found))
    else:
        est.notes["Fs"] = "no break-away above Fc seen away from the stops"


def _ends(log: RigLog) -> np.ndarray:
    """The first rows of the chamber equation's windows in ``log``: from the first window after
    the spools' first transient (where they were at the log's first row is not known, CONTRACT,
    and 5 lags of the slowest valve forget it)."""
    W = FLOW_WINDOW
    skip = W * math.ceil(5 * TAU_SLOWEST / log.Tc / W)
    return np.arange(skip, len(log) - W, W)


def _windows(log: RigLog, c: int, p: Params, st: Settings, d: float):
    """Chamber ``c`` (0: upper) of ``log`` over the windows of :func:`_ends`: ``(y, x)``, the
    measured pressure change term ``dp + k p dV / V`` (windows,) and the unit-``C_d`` one
    (``len(TAU_GRID)``, windows) with the valve's voltages less the null offset ``d`` [V]."""
    unit = p._replace(Cd=1.0)  # the flows are linear in Cd
    law = flow_law(unit, st.flow, st.pr_lam)
    Tc, ends = log.Tc, _ends(log)
    V = np.asarray(chamber.volumes(np.asarray(log.z), p)[c])
    pa = np.asarray(log.p1 if c == 0 else log.p2) + P_ATM
    u = np.asarray(log.u1 if c == 0 else log.u2)
    # dp + k p dV / V over each period (trapezoid in p, exact in log V).
    lhs = np.diff(pa) + p.k * 0.5 * (pa[1:] + pa[:-1]) * np.diff(np.log(V))
    y = np.add.reduceat(lhs, ends)[: len(ends)]
    xv = _spool(u - d, p, Tc)  # (taus, n)
    sT = np.asarray(chamber.sqrt_temperature(pa, p))
    qi, qo = valve.port_flows(jnp.asarray(xv), pa, sT, unit, law, st.flow)
    g = np.asarray(chamber.pressure_rate(pa, V, 0.0, qi, qo, sT, unit))  # (taus, n)
    per = Tc * 0.5 * (g[:, 1:] + g[:, :-1])
    return y, np.add.reduceat(per, ends, axis=1)[:, : len(ends)]


def _flow_sums(logs: list[RigLog], p: Params, st: Settings,
               du: list[np.ndarray]) -> list[np.ndarray]:  # fmt: skip
    """Per chamber ``c``, null offset of its valve ``du[c]`` [V] and lag of ``TAU_GRID``: the
    sums ``x.y, x.x, y.y`` over every window of every log (:func:`_windows`), shape
    ``(len(du[c]), len(TAU_GRID), 3)``."""
    out = [np.zeros((len(d), len(TAU_GRID), 3)) for d in du]
    for log in logs:
        if not len(_ends(log)):
            continue
        for c in (0, 1):
            for j, d in enumerate(du[c]):
                y, x = _windows(log, c, p, st, float(d))
                out[c][j] += np.stack(
                    [x @ y, np.einsum("tw,tw->t", x, x), np.full(len(x), y @ y)], 1
                )
    return out


def _best_nulls(sums: list[np.ndarray]) -> tuple[int, int]:
    """The null offsets' indices (into each chamber's of :func:`_flow_sums`) of the least
    residual over every lag, one ``C_d`` for both chambers (``y.y - (x.y)^2 / x.x`` over both
    chambers' sums)."""
    s1, s2 = sums[0][:, None], sums[1][None, :]  # (du1, du2, taus, 3)
    a, b, c = (s1[..., k] + s2[..., k] for k in range(3))
    sse = c - a**2 / np.maximum(b, 1e-300)
    i1, i2, _ = np.unravel_index(int(np.argmin(sse)), sse.shape)
    return int(i1), int(i2)


def _flow(logs: list[RigLog], p: Params, st: Settings, est: Estimate,
          nulls: tuple[bool, bool] = (False, False)) -> None:  # fmt: skip
    """``tau_v`` and ``C_d`` from the chamber equation (module docstring), and where ``nulls``
    says a valve's null is free, its null too: a valve 0.1 V off its nominal null turns the
    flows near null around, and with the nominal one the least residual lay at the grid's
    slowest lag (30 ms) with ``C_d`` 0.02 against the truth's 3.4 ms and 0.64 (a random rig of
    ``bench.random_rig``, seed 13 plant 21; with its nulls free, 4.8 ms and 0.69, the nulls
    within 2.2 mV: the fine grid's step is 5 mV). On the bundled logs (``data/generate_logs.py``,
    another generator, nulls at 5 V) the nulls come out at 5.000 V together and within 5 mV
    log by log. The offsets are searched on :data:`NULL_COARSE`, then on :data:`NULL_FINE`
    about the best; ``tau_v`` and ``C_d`` are then solved at the offsets found."""
    centre = np.zeros(2)
    if any(nulls):
        for grid in (NULL_COARSE, NULL_FINE):
            du = [centre[v] + grid if free else np.zeros(1) for v, free in enumerate(nulls)]
            i1, i2 = _best_nulls(_flow_sums(logs, p, st, du))
            centre = np.array([du[0][i1], du[1][i2]])
    ys, xs = [], []  # per tau: stacked windows of both chambers
    for log in logs:
        for c in (0, 1):
            y, x = _windows(log, c, p, st, float(centre[c]))
            ys.append(y)
            xs.append(x)
    y, x = np.concatenate(ys), np.concatenate(xs, axis=1)
    est.counts["flow_windows"] = int(y.size)
    cd = (x @ y) / np.maximum(np.einsum("tw,tw->t", x, x), 1e-300)
    sse = np.sum((y[None] - cd[:, None] * x) ** 2, axis=1)
    i = int(np.argmin(sse))
    if 0 < i < len(TAU_GRID) - 1:
        # The parabola through the three grid points about the least residual (log tau).
        a, b, c = sse[i - 1 : i + 2]
        h = math.log(TAU_GRID[1] / TAU_GRID[0])
        shift = 0.5 * h * (a - c) / (a - 2 * b + c) if a - 2 * b + c > 0 else 0.0
        tau = float(TAU_GRID[i] * math.exp(shift))
        cd_i = float(np.interp(math.log(tau), np.log(TAU_GRID), cd))
    else:
        est.notes["tau_v"] = "the least residual lies at the end of the grid"
        tau, cd_i = float(TAU_GRID[i]), float(cd[i])
    est.values["tau_v"] = tau
    if cd_i > 0:
        est.values["Cd"] = cd_i
    else:
        est.notes["Cd"] = f"equation error gave Cd = {cd_i:.3g} <= 0"
    for v, free in enumerate(nulls):
        if free:
            est.values[f"u0_{v + 1}"] = p.u0 + float(centre[v])
            if abs(centre[v]) >= NULL_COARSE[-1]:
                est.notes[f"u0_{v + 1}"] = "the least residual lies at the end of the grid"


def _spool(u: np.ndarray, p: Params, Tc: float) -> np.ndarray:
    """Spool positions (taus, n) at the samples for every ``TAU_GRID`` lag, from rest for the
    first voltage, the voltage held over each period (:func:`valve.spool_held`)."""
    return np.asarray(_spool_path(jnp.asarray(u), p._replace(tau_v=jnp.asarray(TAU_GRID)), Tc)).T


@partial(jax.jit, static_argnames=("Tc",))
def _spool_path(u: jnp.ndarray, p: Params, Tc: float) -> jnp.ndarray:
    def body(xv, uk):
        return valve.spool_held(xv, uk, Tc, p), xv

    x0 = jnp.broadcast_to(valve.spool_rest(u[0], p), jnp.shape(p.tau_v))
    return jax.lax.scan(body, x0, u)[1]


def estimate(logs: list[RigLog], p: Params, st: Settings = _DEFAULT_SETTINGS,
             nulls: tuple[bool, bool] = (False, False)) -> Estimate:  # fmt: skip
    """Equation-error values of ``Fc Bv Fs tau_v Cd`` from ``logs`` at the plant ``p`` (its
    other parameters, ``m A Kv Kva u0``..., are taken as given) and, where ``nulls`` says
    so, of the valve nulls ``u0_1 u0_2``. A parameter the logs do not give (no sliding, no
    break-away) is left out, with the reason in ``notes``."""
    est = Estimate()
    # The applied force [N] from the measured pressures, per log.
    forces = [
        np.asarray(mechanics.applied_force(np.asarray(log.p1), np.asarray(log.p2), p))
        for log in logs
    ]
    _friction(logs, forces, p, est)
    _flow(logs, p, st, est, nulls)
    return est
