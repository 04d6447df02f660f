"""Run the whole chain on the bundled data and write a report linking every result."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax
import numpy as np

from data import io
from identify import report as identify_report
from pneuleg import plots
from pneuleg.commands import export, hop_report, montecarlo, tune
from pneuleg.commands.common import add_out
from pneuleg.runtime import CommandError, add_cache_dir, use_compilation_cache
from pneuleg_jax.params import PAPER_GAINS, PAPER_SCENARIO, Params
from pneuleg_jax.rollout import closed_loop
from pneuleg_jax.settings import Settings
from pneuleg_jax.summary import summarize


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_cache_dir(parser)
    add_out(parser, "demo_out")


def _paper_section(out: Path) -> str:
    """The paper's scenario with the paper's gains at the default settings, and how the result
    converges as the step shrinks."""
    p, g, sc = Params(), PAPER_GAINS, PAPER_SCENARIO
    st = Settings()
    traj = closed_loop(p, g, sc, 1000, st)
    jax.block_until_ready(traj)
    times = []
    for _ in range(5):
        start = time.perf_counter()
        jax.block_until_ready(closed_loop(p, g, sc, 1000, st))
        times.append(time.perf_counter() - start)
    s = {k: float(v) for k, v in summarize(traj, sc).items()}
    io.write_json(out / "paper_scenario.json", s)
    io.write_trajectory(out / "paper_scenario.csv", traj, p.s, {"source": "pneuleg demo"})
    plots.response_figure(
        out / "paper_scenario.png",
        {"paper gains": traj},
        targets={"zd": sc.zd, "p1d": sc.p1d, "p2d": sc.p2d},
        title="paper scenario (Fig. 2): Kp = 0.0458 V/J, Kd = 0.0001 V s/J",
    )
    fine = closed_loop(p, g, sc, 1000, Settings(n_sub=32))
    rows = []
    for n_sub in (1, 2, 4, 8):
        tr = closed_loop(p, g, sc, 1000, Settings(n_sub=n_sub))
        dz = np.max(np.abs(np.asarray(tr.z) - np.asarray(fine.z))) * 1e3
        dp = max(
            np.max(np.abs(np.asarray(tr.p1) - np.asarray(fine.p1))),
            np.max(np.abs(np.asarray(tr.p2) - np.asarray(fine.p2))),
        )
        rows.append(f"| {n_sub} | {g.Tc / n_sub * 1e3:.3g} | {dz:.2e} | {dp:.2e} |")
    return "\n".join(
        [
            "## The paper's scenario (section 3.1, Fig. 2)",
            "",
            f"Start z = {sc.z0 * 1e3:g} mm, p1 = {sc.p10 * 1e-6:g} MPa, p2 = {sc.p20 * 1e-6:g} MPa;"
            f" target z_d = {sc.zd * 1e3:g} mm, p1d = {sc.p1d * 1e-6:g} MPa,"
            f" p2d = {sc.p2d * 1e-6:g} MPa; paper gains; exact stick-slip friction; "
            f"{st.n_sub} exponential-RK4 step(s) per Tc = 1 ms.",
            "",
            "![paper scenario](paper_scenario.png)",
            "",
            "| quantity | this model | paper (simulation, ideal) |",
            "| --- | --- | --- |",
            f"| final position error | {s['final_error_mm'] * 1e3:+.3f} um | 0 |",
            f"| overshoot | {s['overshoot_mm'] * 1e3:.3f} um | none |",
            f"| final p1 error | {s['final_p1_error_MPa'] * 1e6:+.2f} Pa | 0 |",
            f"| final p2 error | {s['final_p2_error_MPa'] * 1e6:+.2f} Pa | 0 |",
            f"| settling time (0.5 mm band) | {s['settling_time_s']:.3f} s | - |",
            "",
            _rest_sentence(s, sc, p, traj),
            "",
            f"One 1 s rollout after compilation: median {np.median(times) * 1e3:.1f} ms"
            " (this machine, 5 runs).",
            "",
            "Convergence in the step (max deviation over the run from 32 substeps per period):",
            "",
            "| substeps per Tc | step [ms] | max z deviation [mm] | max p deviation [Pa] |",
            "| --- | --- | --- | --- |",
            *rows,
            "",
            "Files: [trajectory](paper_scenario.csv), [summary](paper_scenario.json).",
        ]
    )


def _rest_sentence(s: dict, sc, p: Params, traj) -> str:
    """Where the piston ends and why, from the run's numbers: the set points' pressure
    difference against the one that holds the piston after an upward move (eq. 14/15)."""
    have = float(sc.p2d - sc.p1d)
    need = float((p.m * p.g + p.Fc) / p.A)
    err_um = s["final_error_mm"] * 1e3
    moving = np.flatnonzero(np.asarray(traj.v) != 0.0)
    stuck = np.asarray(traj.stuck)[moving[0] :] if moving.size else np.asarray(traj.stuck)
    return (
        f"The piston ends {abs(err_um):.3f} um {'past' if err_um > 0 else 'short of'} z_d: the"
        f" set points carry p2d - p1d = {have:.0f} Pa, {'more' if have > need else 'less'} than"
        f" (m g + F_c)/A = {need:.0f} Pa, so the equilibrium with both energy errors zero lies"
        f" just {'above' if have > need else 'below'} z_d. "
        + ("Once moving, the piston never sticks: it creeps into that equilibrium sliding."
           if not np.any(stuck) else
           f"Once moving, it is stuck in {int(np.sum(stuck))} of the run's periods.")
    )  # fmt: skip


# The chain, in order: each later section reads what the earlier ones put in ``context``
# (identification sets "params", tuning sets "gains").
SECTIONS = (
    ("identification", identify_report),
    ("tuning", tune),
    ("Monte Carlo and the paper's section 3", montecarlo),
    ("firmware export", export),
    ("hopping", hop_report),
)


def run(args: argparse.Namespace) -> int:
    out = io.prepare_out(args.out)
    use_compilation_cache(args.cache_dir)
    context: dict = {}
    sections = [_paper_section(out)]
    failed = []
    for title, module in SECTIONS:
        start = time.perf_counter()
        print(f"demo: {title} ...", file=sys.stderr, flush=True)
        try:
            section = module.demo_section(out, context)
        except Exception as exc:  # a failed stage is reported, and the demo exits non-zero
            failed.append(title)
            section = f"## {title}\n\n**FAILED**: {type(exc).__name__}: {exc}"
        sections.append(section)
        print(f"demo: {title} done in {time.perf_counter() - start:.0f} s", file=sys.stderr)
    report = "\n\n".join(["# pneuleg demo report", *sections]) + "\n"
    io.atomic_write_text(out / "report.md", report)
    print(f"report: {out / 'report.md'}")
    if failed:
        raise CommandError(f"demo stages failed: {', '.join(failed)} (see {out / 'report.md'})")
    return 0
