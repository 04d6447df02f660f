"""The tuning objective and the no-overshoot constraint, written once for every backend.

Per period ``n = 1..N`` (the state at the end of each controller period, as sampled at the start
of the next one), with ``e_z = z_n - z_d`` [m] and gauge ``e_pi = p_i,n - p_id`` [Pa]:

    track_n   = (e_z / Dz)^2 + ((e_p1 / Dp)^2 + (e_p2 / Dp)^2) / 2        (error over the move)
    final_n   = (e_z / z_f)^2 + ((e_p1 / p_f)^2 + (e_p2 / p_f)^2) / 2      (error at its end)
    outside_n = sigmoid((|e_z| - band) / w_band)                              (settling surrogate)
    sat_n     = max(u_raw - 10 V, 0)^2 + max(-u_raw, 0)^2  (both valves)      (0..10 V inputs)

    J = w_track mean_n track_n + w_final mean_{n in last 10 %} final_n
        + w_settle Tc sum_n outside_n / T_settle + w_sat mean_n sat_n

``Dz = |z_d - z0|`` and ``Dp`` (the larger set-point pressure step, at least 10 kPa) make the
tracking term ~1 for a piston that never moves; ``z_f = 0.1 mm`` and ``p_f = 1 kPa`` are the
precisions the paper reports (0.18 mm, 0.001 MPa), so ``final`` ~1 means "as good as the paper's
robust figures". ``Tc sum outside_n`` is the time [s] spent outside the settling band (0.5 mm,
CONTRACT.md); it is a smooth stand-in for the settling time, which is reported exactly (it is a
step function of the gains). ``u_raw`` is the PD output before the DAC's clip: the valves saturate
(the plant clips), the penalty keeps the tuned controller from leaning on that.

Constraint (hard, not a weight), per period: ``c_n = d (z_n - z_d) [mm] + margin <= 0`` with
``d = sign(z_d - z0)``: the piston never passes ``z_d`` in the direction of the move. The
optimiser asks for a margin of ``MARGIN_MM`` below ``z_d`` so that it ends strictly feasible.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from pneuleg_jax import Gains, Params, Scenario, Settings, Trajectory, closed_loop
from pneuleg_jax.constants import U_MAX, U_MIN
from pneuleg_jax.summary import SETTLING_BAND
from pneuleg_jax.xp import JNP

MARGIN_MM = 5e-4
"""Distance [mm] below ``z_d`` the optimiser keeps (0.5 um): it ends strictly feasible."""

FINAL_FRACTION = 0.1
"""Share of the horizon counted as "the end of the move" by the final-error term."""


class Weights(NamedTuple):
    """Weights and scales of the objective (see the module docstring)."""

    w_track: float = 1.0
    w_final: float = 1.0
    w_settle: float = 1.0
    w_sat: float = 0.1
    z_f: float = 1e-4  # final position scale [m]
    p_f: float = 1e3  # final pressure scale [Pa]
    band: float = SETTLING_BAND  # settling band half-width [m]
    w_band: float = 5e-5  # width of the settling surrogate's sigmoid [m]
    T_settle: float = 0.1  # time scale of the settling term [s]


def direction(sc: Scenario):
    """``d = +1`` for an upward move, ``-1`` downward."""
    return 1.0 if float(sc.zd) >= float(sc.z0) else -1.0


def scales(sc: Scenario) -> tuple[float, float]:
    """``(Dz [m], Dp [Pa])``: the move's size in position and pressure."""
    dz = max(abs(float(sc.zd) - float(sc.z0)), 1e-3)
    dp = max(abs(float(sc.p1d) - float(sc.p10)), abs(float(sc.p2d) - float(sc.p20)), 1e4)
    return dz, dp


def stage_parts(z, p1g, p2g, u1raw, u2raw, sc: Scenario, w: Weights, dz, dp, xp=JNP):
    """``(track, final, outside, sat)`` of one period (module docstring); any backend ``xp``."""
    ez = z - sc.zd
    e1 = p1g - sc.p1d
    e2 = p2g - sc.p2d
    track = (ez / dz) ** 2 + 0.5 * ((e1 / dp) ** 2 + (e2 / dp) ** 2)
    final = (ez / w.z_f) ** 2 + 0.5 * ((e1 / w.p_f) ** 2 + (e2 / w.p_f) ** 2)
    abs_ez = xp.sqrt(ez * ez + 1e-14)  # |e_z| smoothed at 0 (1e-7 m)
    outside = 0.5 * (1.0 + xp.tanh(0.5 * (abs_ez - w.band) / w.w_band))  # sigmoid
    sat = 0.0
    for u in (u1raw, u2raw):
        sat = sat + xp.maximum(u - U_MAX, 0.0) ** 2 + xp.maximum(U_MIN - u, 0.0) ** 2
    return track, final, outside, sat


def period_weights(n: int, Tc: float, w: Weights) -> np.ndarray:
    """``(4, n)`` weights of ``(track, final, outside, sat)`` for periods 1..n, so that
    ``J = sum(weights * parts)``."""
    n_final = max(1, round(FINAL_FRACTION * n))
    fin = np.zeros(n)
    fin[-n_final:] = w.w_final / n_final
    return np.stack(
        [
            np.full(n, w.w_track / n),
            fin,
            np.full(n, w.w_settle * Tc / w.T_settle),
            np.full(n, w.w_sat / n),
        ]
    )


def constraint_mm(z, sc: Scenario, d: float, margin_mm: float = MARGIN_MM):
    """``c_n = d (z_n - z_d)`` [mm] ``+ margin``: feasible where ``<= 0``."""
    return d * (z - sc.zd) * 1e3 + margin_mm


def raw_commands(traj: Trajectory, p: Params, g: Gains, sc: Scenario):
    """The PD outputs [V] before the clip, rows 0..N-1 of ``traj`` (same law as the controller:
    backward-difference derivative, 0 at the first sample)."""
    from pneuleg_jax import chamber_energies, setpoint_energies

    E1d, E2d = setpoint_energies(p, g, sc)
    E1, E2 = chamber_energies(traj.z, traj.p1, traj.p2, p)
    out = []
    for Ed, E, Kp, Kd in ((E1d, E1, g.Kp1, g.Kd1), (E2d, E2, g.Kp2, g.Kd2)):
        e = Ed - E
        de = jnp.concatenate([jnp.zeros(1), jnp.diff(e)]) / g.Tc
        out.append((p.u0 + Kp * e + Kd * de)[:-1])
    return out


class Evaluation(NamedTuple):
    """The objective ``J``, its parts (weighted sums, same order as :func:`stage_parts`) and the
    constraint rows ``c`` [mm] (shape ``(N,)``)."""

    J: jnp.ndarray
    parts: jnp.ndarray
    c: jnp.ndarray


def evaluate_trajectory(
    traj: Trajectory, p: Params, g: Gains, sc: Scenario, w: Weights, margin_mm: float = MARGIN_MM
) -> Evaluation:
    """Objective and constraint of a closed-loop trajectory of the exact model."""
    n = traj.z.shape[-1] - 1
    dz, dp = scales(sc)
    u1, u2 = raw_commands(traj, p, g, sc)
    parts = stage_parts(traj.z[1:], traj.p1[1:], traj.p2[1:], u1, u2, sc, w, dz, dp)
    wts = period_weights(n, float(g.Tc), w)
    sums = jnp.stack(
        [jnp.sum(wt * jnp.broadcast_to(pt, (n,))) for wt, pt in zip(wts, parts, strict=True)]
    )
    c = constraint_mm(traj.z[1:], sc, direction(sc), margin_mm)
    return Evaluation(jnp.sum(sums), sums, c)


def evaluate_exact(
    p: Params,
    g: Gains,
    sc: Scenario,
    n: int,
    st: Settings,
    w: Weights,
    margin_mm: float = MARGIN_MM,
) -> Evaluation:
    """:func:`evaluate_trajectory` of ``pneuleg_jax.closed_loop`` over ``n`` periods."""
    return evaluate_trajectory(closed_loop(p, g, sc, n, st), p, g, sc, w, margin_mm)
