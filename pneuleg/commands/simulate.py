"""Simulate the closed loop (the paper's scenario by default) or the plant driven by a log."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import jax.numpy as jnp
import numpy as np

import data
from data import io
from pneuleg import plots
from pneuleg.commands.common import (
    add_model,
    add_out,
    check_finite,
    check_memory,
    load_model,
    n_periods,
    warn_if_other_plant,
)
from pneuleg_jax.params import as_dict
from pneuleg_jax.rollout import Trajectory, closed_loop, open_loop
from pneuleg_jax.summary import nrmse, summarize

BYTES_PER_PERIOD = 1000
"""Memory a closed-loop run needs per controller period [bytes]: the peak RSS grew by 590 B per
period from 1e3 to 1e5 periods (the trajectory, its log text, the figure); rounded up."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_model(parser)
    parser.add_argument("--t-final", type=float, metavar="S", help="duration (1 s)")
    parser.add_argument(
        "--open-loop", metavar="LOG.csv", help="drive the plant with this log's u1 u2 instead"
    )
    parser.add_argument(
        "--spools",
        choices=("rest", "null"),
        default="rest",
        help="open loop: the spools at the log's first row, at rest for its first voltages"
        " (default) or at null",
    )
    add_out(parser, "out/simulate")


T_FINAL = 1.0
"""Default duration of a closed-loop run [s]."""


def run(args: argparse.Namespace) -> int:
    if args.open_loop:
        # The log gives the commands and the time base: closed-loop options do nothing then.
        for flag, value in (("--gains", args.gains), ("--scenario", args.scenario),
                            ("--t-final", args.t_final)):  # fmt: skip
            if value is not None:
                raise ValueError(
                    f"{flag}: has no effect with --open-loop (the log drives the plant)"
                )
        params, _, _, settings = load_model(args, scenario=False)
        return _open_loop(args, params, settings)
    params, gains, scenario, settings = load_model(args)
    warn_if_other_plant("simulate", args.gains, params, args.params)
    t_final = T_FINAL if args.t_final is None else args.t_final
    n = n_periods(t_final, gains.Tc)
    check_memory(f"--t-final {t_final:g} ({n} periods)", n * BYTES_PER_PERIOD)
    out = io.prepare_out(args.out)
    start = time.perf_counter()
    traj = closed_loop(params, gains, scenario, n, settings)
    traj.z.block_until_ready()
    wall = time.perf_counter() - start
    check_finite(traj, params, settings, gains)
    m = {k: float(v) for k, v in summarize(traj, scenario).items()}
    summary: dict[str, object] = dict(m)
    summary.update(
        t_final_s=n * gains.Tc,
        n_periods=n,
        final_z_m=float(traj.z[-1]),
        final_p1_Pa=float(traj.p1[-1]),
        final_p2_Pa=float(traj.p2[-1]),
        stuck_at_end=bool(traj.stuck[-1]),
        wall_s_including_compile=wall,
        settings={"flow": settings.flow, "n_sub": settings.n_sub, "pr_lam": settings.pr_lam},
        params=as_dict(params),
        gains=as_dict(gains),
        scenario=as_dict(scenario),
    )
    meta = {
        "source": "pneuleg simulate",
        "Tc_s": repr(float(gains.Tc)),
        "supply_MPa": repr(params.ps * 1e-6),
    }
    io.write_trajectory(out / "trajectory.csv", traj, params.s, meta)
    io.write_json(out / "summary.json", summary)
    plots.response_figure(
        out / "trajectory.png",
        {"simulation": traj},
        targets={"zd": scenario.zd, "p1d": scenario.p1d, "p2d": scenario.p2d},
        title="closed loop, energy-PD",
    )
    print(
        f"final error {m['final_error_mm']:+.4f} mm, overshoot {m['overshoot_mm']:.4f} mm,"
        f" p1 {m['final_p1_error_MPa'] * 1e3:+.3f} kPa, p2 {m['final_p2_error_MPa'] * 1e3:+.3f}"
        f" kPa, settled at {m['settling_time_s']:.3f} s -> {out}"
    )
    return 0


def fit_metrics(sim: Trajectory, log: data.RigLog) -> dict[str, float]:
    """RMS error and NRMSE (RMS over the measured range) of ``z p1 p2`` against the log."""
    out: dict[str, float] = {}
    for name in ("z", "p1", "p2"):
        measured = np.asarray(getattr(log, name))
        simulated = np.asarray(getattr(sim, name))
        out[f"rms_{name}"] = float(np.sqrt(np.mean((simulated - measured) ** 2)))
        out[f"nrmse_{name}"] = nrmse(simulated, measured)
    return out


def _open_loop(args: argparse.Namespace, params, settings) -> int:
    log = data.read_log(args.open_loop, stroke=params.s)
    out = io.prepare_out(args.out)
    traj = open_loop(
        params,
        jnp.asarray(log.u1),
        jnp.asarray(log.u2),
        log.Tc,
        log.z[0],
        log.p1[0],
        log.p2[0],
        settings,
        **({"xv10": 0.0, "xv20": 0.0} if args.spools == "null" else {}),
    )
    traj = traj._replace(t=jnp.asarray(log.t))  # the log's own time base
    check_finite(traj, params, settings)
    metrics = fit_metrics(traj, log)
    summary = {
        "log": str(Path(args.open_loop)),
        "n_rows": len(log),
        "Tc_s": log.Tc,
        "fit": metrics,
        "spools": args.spools,  # at the first row: "rest" for its voltages or "null"
        "settings": {"flow": settings.flow, "n_sub": settings.n_sub, "pr_lam": settings.pr_lam},
        "params": as_dict(params),
    }
    meta = {
        "source": f"pneuleg simulate --open-loop {Path(args.open_loop).name}",
        "Tc_s": repr(log.Tc),
    }
    io.write_trajectory(out / "trajectory.csv", traj, params.s, meta)
    io.write_json(out / "summary.json", summary)
    measured = traj._replace(
        z=jnp.asarray(log.z),
        p1=jnp.asarray(log.p1),
        p2=jnp.asarray(log.p2),
        v=jnp.asarray(log.v) if log.v is not None else traj.v * jnp.nan,
    )
    plots.response_figure(
        out / "trajectory.png", {"log": measured, "simulation": traj}, title="open loop"
    )
    print(
        f"open loop on {len(log)} rows: z rms {metrics['rms_z'] * 1e3:.3f} mm, p1 rms"
        f" {metrics['rms_p1'] * 1e-3:.2f} kPa, p2 rms {metrics['rms_p2'] * 1e-3:.2f} kPa -> {out}"
    )
    return 0
