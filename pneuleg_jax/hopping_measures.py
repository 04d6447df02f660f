"""What a hop is measured by (HOPPING.md, CONTRACT.md's ``hops.json``), from a
:class:`pneuleg_jax.hopping.HopTrajectory`.

A hop is the cycle from one touchdown to the next: stance ``k`` (touchdown ``k`` to lift-off
``k``) and flight ``k`` (lift-off ``k`` to touchdown ``k + 1``); the drop from the release before
the first touchdown is not a hop. Event times are exact, not sample times: the rig carries the
time since the last touchdown and lift-off, so the event time is the sample's time minus that
clock. The apex is located between samples: from the last sample of the flight with the point
still rising, ``h + u^2 / (2 g)`` with its height ``h`` and upward velocity ``u`` (exact for the
ballistic flight of a point; the leg's relative motion near the apex changes it by micrometres),
which is smooth in the state, so its gradient exists (:func:`apex_heights` in jnp).

:func:`hop_table` (numpy, for reports) and :func:`hops_json` give CONTRACT.md's keys.
"""

from __future__ import annotations

import math
from typing import Any

import jax.numpy as jnp
import numpy as np

from .hop_controller import FLIGHT, THRUST
from .hop_params import Hop
from .hopping import HopTrajectory


def _edges(contact: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sample indices of the first stance sample after each touchdown and the first flight
    sample after each lift-off."""
    c = np.asarray(contact).astype(np.int8)
    dc = np.diff(c)
    return np.flatnonzero(dc == 1) + 1, np.flatnonzero(dc == -1) + 1


def flight_windows(contact: np.ndarray) -> list[tuple[int, int]]:
    """``(first, end)`` sample ranges of each completed flight after a lift-off (ending at the
    next touchdown's first stance sample, exclusive)."""
    td, lo = _edges(contact)
    return [(int(j), int(td[td > j][0])) for j in lo if np.any(td > j)]


def apex_heights(traj: HopTrajectory, g: Any, windows: list[tuple[int, int]]):
    """``(foot, body)`` apex heights [m] of each flight window (jnp arrays, differentiable in
    the trajectory's values; the windows are discrete and fixed)."""
    n = np.arange(traj.t.shape[-1])
    vf = traj.w + traj.v
    feet: list[Any] = []
    bodies: list[Any] = []
    for a, b in windows:
        inside = (n >= a) & (n < b)
        for h, u, out in ((traj.h_f, vf, feet), (traj.y, traj.w, bodies)):
            idx = jnp.max(jnp.where(inside & (u >= 0.0), n, a))
            up = jnp.maximum(u[idx], 0.0)
            out.append(h[idx] + up * up / (2.0 * g))
    return jnp.stack(feet) if feet else jnp.zeros(0), jnp.stack(bodies) if bodies else jnp.zeros(0)


def flight_counts(phase: np.ndarray) -> list[int]:
    """The hop controller's flight count of each hop, as its flight-time rule sees it
    (:mod:`pneuleg_jax.hop_controller`, ``t_air``): the FLIGHT samples before the switch ends a
    flight that follows a THRUST (the drop from the release is left out)."""
    ph = np.asarray(phase)
    thrust_ends = np.flatnonzero((ph[:-1] == THRUST) & (ph[1:] == FLIGHT))
    if thrust_ends.size == 0:
        return []
    edges = np.flatnonzero(np.diff(np.concatenate([[0], ph == FLIGHT, [0]]).astype(np.int8)))
    start, end = edges[::2], edges[1::2]
    ended = (start > thrust_ends[0]) & (end < ph.size)  # after a THRUST, the switch ended it
    return [int(n) for n in (end - start)[ended]]


def hop_table(traj: HopTrajectory, hop: Hop, g: float) -> list[dict]:
    """One dict per completed hop with CONTRACT.md's keys (module docstring), plus the
    touchdown and lift-off times ``touchdown_s``, ``liftoff_s``."""
    a = {k: np.asarray(v) for k, v in traj._asdict().items()}
    td, lo = _edges(a["contact"])
    T_td = a["t"][td] - a["t_td"][td]
    T_lo = a["t"][lo] - a["t_lo"][lo]
    windows = flight_windows(a["contact"])
    feet, bodies = (np.asarray(h) for h in apex_heights(traj, g, windows))
    sw = a["switch"].astype(bool)
    rises = np.flatnonzero(sw[1:] & ~sw[:-1]) + 1
    rows = []
    for k, (first, end) in enumerate(windows):
        i_td = int(np.flatnonzero(td == end)[0])  # the touchdown that ends flight k
        i_lo = int(np.flatnonzero(lo == first)[0])
        start = td[i_td - 1] if i_td > 0 else 0  # the touchdown that began hop k
        n_before = end - 1  # the last sample before the foot meets the ground
        seen = rises[(rises > first) & (rises <= end + 64)]
        n_sw = int(seen[0]) if seen.size else None

        def errs(n: int | None) -> tuple[float, float, float]:
            if n is None:
                return (math.nan,) * 3
            return (
                (a["z"][n] - hop.z_f) * 1e3,
                (a["p1"][n] - hop.p1f) * 1e-6,
                (a["p2"][n] - hop.p2f) * 1e-6,
            )

        ez, e1, e2 = errs(n_before)
        sz, s1, s2 = errs(n_sw)
        rows.append(
            {
                "apex_foot_m": float(feet[k]),
                "apex_body_m": float(bodies[k]),
                "period_s": float(T_td[i_td] - T_td[i_td - 1]) if i_td > 0 else math.nan,
                "stance_s": float(T_lo[i_lo] - T_td[i_td - 1]) if i_td > 0 else math.nan,
                "touchdown_z_error_mm": float(ez),
                "touchdown_p1_error_MPa": float(e1),
                "touchdown_p2_error_MPa": float(e2),
                "switch_z_error_mm": float(sz),
                "switch_p1_error_MPa": float(s1),
                "switch_p2_error_MPa": float(s2),
                "air_g": float((a["air"][end] - a["air"][start]) * 1e3),
                "bottomed": bool(a["bottoms"][end] > a["bottoms"][start]),
                "touchdown_s": float(T_td[i_td]),
                "liftoff_s": float(T_lo[i_lo]),
            }
        )
    return rows


def cycle_summary(rows: list[dict]) -> dict:
    """The limit cycle over the hops: ``apex_change_mm`` (foot apex of the last hop minus the
    one before), ``return_map_slope`` (least-squares slope of apex ``k + 1`` against apex ``k``
    over the hops from the second on, where the first hop's start from the drop is gone; nan
    with fewer than three pairs or no spread), ``n_hops``."""
    apex = np.array([r["apex_foot_m"] for r in rows])
    change = (apex[-1] - apex[-2]) * 1e3 if apex.size >= 2 else math.nan
    x, y = apex[1:-1], apex[2:]
    slope = math.nan
    if x.size >= 3 and np.ptp(x) > 0:
        slope = float(np.polyfit(x, y, 1)[0])
    return {"apex_change_mm": float(change), "return_map_slope": slope, "n_hops": len(rows)}


def _finite(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def hops_json(traj: HopTrajectory, hop: Hop, g: float, n_hops: int | None = None) -> dict:
    """``hops.json`` (CONTRACT.md): ``hops`` (one object per completed hop, the first
    ``n_hops`` of them if given) and the cycle's ``apex_change_mm`` and ``return_map_slope``; a
    number that does not exist (no switch seen, too few hops) is ``null``."""
    rows = hop_table(traj, hop, g)[:n_hops]
    out: dict = {"hops": [{k: _finite(v) for k, v in r.items()} for r in rows]}
    out.update({k: _finite(v) for k, v in cycle_summary(rows).items()})
    return out
