"""The paper's section 3 (fluctuations of friction and supply, Figs. 3 to 7) for `pneuleg demo`:
the sweeps, the corners, the absolute-energy diagnostic and the Monte Carlo study behind the
report's section, as numbers (:mod:`pneuleg.commands.section3_report` draws and writes them)."""

from __future__ import annotations

from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from pneuleg.commands.common import n_periods
from pneuleg.commands.montecarlo_report import perr
from pneuleg_jax import loop, montecarlo, plant
from pneuleg_jax.constants import P_ATM
from pneuleg_jax.controller import energy_pd
from pneuleg_jax.params import Gains, Params, Scenario, as_dict
from pneuleg_jax.rollout import closed_loop
from pneuleg_jax.settings import DEFAULT_SETTINGS, Settings
from pneuleg_jax.summary import summarize
from tune.bound import energy_stiffness  # the CLI layer sits above tuning

# Sizes of the demo's studies (tests shrink them).
N_FACTOR = 41  # factors per sweep
N_GRID = 11  # the friction x supply grid is N_GRID^2
N_MC = 1024  # Monte Carlo samples per gain set (the issue asks for at least 1000)
SPREAD = 0.2
ABS_LEVELS = (0.8, 1.0, 1.2)

# Thresholds the verdicts use, from the paper's results table (MODEL.md).
PAPER_FRICTION_MM = 0.18
PAPER_SUPPLY_MM = 0.02
PAPER_P_ERROR_MPA = 0.001
AGREE_REL = 0.1  # a prediction "holds" within 10 %

FRICTION = ("Fc", "Fs", "Bv")


def section3(
    base: Params,
    g: Gains,
    sc: Scenario,
    st: Settings = DEFAULT_SETTINGS,
    *,
    n_factor: int = 41,
    n_grid: int = 11,
    spread: float = 0.2,
    t_final: float = 1.0,
    chunk: int = 256,
) -> dict[str, Any]:
    """The paper's fluctuation studies as sweeps of a factor ``1 +- spread``: friction (``Fc Fs
    Bv`` together), supply (``ps``), and the two together on an ``n_grid`` x ``n_grid`` grid, all
    run in one batched call. Returns the factors and each case's summaries (numpy arrays)."""
    n = n_periods(t_final, g.Tc)
    f = np.linspace(1.0 - spread, 1.0 + spread, n_factor)
    fg = np.linspace(1.0 - spread, 1.0 + spread, n_grid)
    cases = {
        "friction": montecarlo.grid_values(base, {FRICTION: f, "ps": [1.0]}),
        "supply": montecarlo.grid_values(base, {FRICTION: [1.0], "ps": f}),
        "both": montecarlo.grid_values(base, {FRICTION: fg, "ps": fg}),
        "Fs only": montecarlo.grid_values(base, {("Fc", "Bv"): [1.0], "Fs": f, "ps": [1.0]}),
    }
    values = {k: np.concatenate([c[k] for c in cases.values()]) for k in (*FRICTION, "ps")}
    study = montecarlo.run_values(base, g, sc, values, n, st, chunk=chunk)
    out: dict[str, Any] = {"factor": f, "grid_factor": fg, "study": study}
    start = 0
    for name, c in cases.items():
        size = len(c["ps"])
        out[name] = {m: v[start : start + size] for m, v in study.summaries.items()}
        start += size
    return out


def _abs_max(x: np.ndarray) -> float:
    return float(np.max(np.abs(x)))


def study3_numbers(base: Params, g: Gains, sc: Scenario, st: Settings) -> dict[str, Any]:
    """The paper's section 3 on plant ``base`` with gains ``g``: the sweeps (:func:`section3`),
    the four corners, the absolute-energy diagnostic, and what the prose compares them with, as
    a JSON-ready dict (errors in mm and kPa, stiffness in N/m). Trajectories of the corners are
    returned under the private key ``_corners`` (for the figure; not written)."""
    res = section3(base, g, sc, st, n_factor=N_FACTOR, n_grid=N_GRID, spread=SPREAD)
    n = n_periods(1.0, g.Tc)
    corners = {}
    for ff in (1.0 - SPREAD, 1.0 + SPREAD):
        for fp in (1.0 - SPREAD, 1.0 + SPREAD):
            p = base._replace(**{k: getattr(base, k) * ff for k in FRICTION}, ps=base.ps * fp)
            corners[f"friction x{ff:g}, supply x{fp:g}"] = closed_loop(p, g, sc, n, st)
    corners["nominal"] = closed_loop(base, g, sc, n, st)
    fa, pa = np.repeat(ABS_LEVELS, 3), np.tile(ABS_LEVELS, 3)
    corner_values = {k: jnp.asarray(getattr(base, k) * fa) for k in FRICTION}
    corner_values["ps"] = jnp.asarray(base.ps * pa)
    absolute = jax.vmap(
        lambda v, b: closed_loop_absolute_energy(b._replace(**v), g, sc, n, st), in_axes=(0, None)
    )(corner_values, base)
    k_gauge, k_abs = energy_stiffness(base, sc), energy_stiffness(base, sc, absolute=True)
    dF = SPREAD * float(base.Fc)
    f = res["factor"]
    fr = res["friction"]
    low, high = f < 1.0, f > 1.0

    def row(s):
        return {
            "max_abs_final_error_mm": _abs_max(s["final_error_mm"]),
            "max_overshoot_mm": float(np.max(s["overshoot_mm"])),
            "max_abs_final_p_error_kPa": float(np.max(perr(s))) * 1e3,
        }

    su = res["supply"]
    ok_supply = f[perr(su) < PAPER_P_ERROR_MPA]
    return {
        "factor": [float(v) for v in f],
        "grid_factor": [float(v) for v in res["grid_factor"]],
        "rows": {case: row(res[case]) for case in ("friction", "supply", "both")},
        "supply": {
            "settling_time_s": [float(np.min(su["settling_time_s"])),
                                float(np.max(su["settling_time_s"]))],
            "lowest_ps_with_p_error_below_1kPa_MPa":
                float(ok_supply.min() * base.ps * 1e-6) if ok_supply.size else None,
            "lowest_ps_swept_MPa": float((1.0 - SPREAD) * base.ps * 1e-6),
            "p2d_MPa": float(sc.p2d) * 1e-6,
        },
        "friction": {
            "slope_mm_per_factor": float(np.polyfit(f, fr["final_error_mm"], 1)[0]),
            "low_max_overshoot_mm": float(np.max(fr["overshoot_mm"][low])),
            "low_final_error_mm": [float(np.min(fr["final_error_mm"][low])),
                                   float(np.max(fr["final_error_mm"][low]))],
            "high_final_error_mm": [float(np.min(fr["final_error_mm"][high])),
                                    float(np.max(fr["final_error_mm"][high]))],
            "final_error_spread_mm": float(np.ptp(fr["final_error_mm"])),
            "Fs_only_final_error_spread_mm": float(np.ptp(res["Fs only"]["final_error_mm"])),
        },
        "dF_N": dF,
        "Fc_N": float(base.Fc),
        "stiffness_N_per_m": {"gauge": k_gauge, "absolute": k_abs},
        "predicted_shift_mm": {"gauge": dF / k_gauge * 1e3, "absolute": dF / k_abs * 1e3},
        "balance_Pa": {"set_points": float(sc.p2d - sc.p1d),
                       "needed_up": float((base.m * base.g + base.Fc) / base.A)},
        "corners": {k: {m: float(v) for m, v in summarize(t, sc).items()}
                    for k, t in corners.items()},
        "absolute": {"levels": list(ABS_LEVELS),
                     "final_error_mm": [float(v) for v in absolute["final_error_mm"]],
                     "overshoot_mm": [float(v) for v in absolute["overshoot_mm"]]},
        "_res": res,
        "_corners": corners,
    }  # fmt: skip


def public(nums: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in nums.items() if not k.startswith("_")}


def mc_numbers(base: Params, g: Gains, sc: Scenario, st: Settings) -> tuple[dict, Any]:
    """``N_MC`` uniform +-``SPREAD`` samples of ``DEFAULT_VARY`` (seed 0) with gains ``g``."""
    n = n_periods(1.0, g.Tc)
    study = montecarlo.run_study(jax.random.key(0), base, g, sc, N_MC, SPREAD, n, st, chunk=256)
    stats = montecarlo.statistics(study)
    rec = {"N": N_MC, "seed": 0, "spread": SPREAD, "varied": list(montecarlo.DEFAULT_VARY),
           "gains": as_dict(g), "params": as_dict(base), **stats}  # fmt: skip
    return rec, study


@partial(jax.jit, static_argnames=("n", "st"))
def closed_loop_absolute_energy(
    p: Params, g: Gains, sc: Scenario, n: int, st: Settings = DEFAULT_SETTINGS
) -> dict[str, jax.Array]:
    """Diagnostic variant of :func:`closed_loop` whose controller computes the energies of eq. 9
    from ABSOLUTE pressures (the gas's internal energy), set points included; MODEL.md fixes
    gauge. Returns the final errors (mm, MPa) and the overshoot (mm) after ``n`` periods."""
    ctrl = energy_pd(p, g, sc._replace(p1d=sc.p1d + P_ATM, p2d=sc.p2d + P_ATM))
    zero = jnp.zeros_like(jnp.asarray(sc.z0, dtype=jnp.result_type(float)))
    y0 = plant.initial_state(zero + sc.z0, zero + sc.p10, zero + sc.p20, zero, zero, p)
    rig = plant.clamped_rig(y0, g.Tc, p, st)
    # The rig's pressure sensors read absolute pressures: the controller gets them as measured.
    rig = rig._replace(observe=lambda y: (y.x.z, y.x.p1, y.x.p2))
    res = loop.run(rig, ctrl, n, record=lambda y, u, m: y.x.z)
    y = res.final[0]
    return {
        "final_error_mm": (y.x.z - sc.zd) * 1e3,
        "overshoot_mm": jnp.maximum(jnp.max(res.rows) - sc.zd, 0.0) * 1e3,
        "final_p1_error_MPa": (plant.gauge(y.x.p1) - sc.p1d) * 1e-6,
        "final_p2_error_MPa": (plant.gauge(y.x.p2) - sc.p2d) * 1e-6,
    }
