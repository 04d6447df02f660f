"""Hop: the hopping rig of HOPPING.md under the hop controller, from the release to N hops."""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

import data
from data import io
from pneuleg import hop_plots
from pneuleg.commands.common import add_model, add_out, check_finite, check_memory, load_model
from pneuleg.runtime import CommandError
from pneuleg_jax.hop_params import Body, Hop, HopShape, check_hop, hop_from_dict
from pneuleg_jax.hopping import HopTrajectory, hop_rollout
from pneuleg_jax.hopping_measures import hop_table, hops_json
from pneuleg_jax.params import as_dict

BYTES_PER_PERIOD = 2000
"""Memory per controller period [bytes] (the trajectory's 20 columns, its log text, the
figure); an estimate, twice the servo command's measured figure."""

HOP_GUESS_S = 0.7
"""A first guess of one hop's duration [s] (the default hop: 0.52 s); a run that has not
completed its hops by then is run again twice as long."""

MAX_HOPS = 1000

SEEN_MARGIN = 20
"""Periods the log runs on past the last touchdown beyond the switch's delay ``n_d``."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_model(parser, scenario=False)
    parser.add_argument("--hop", metavar="F", help="hop.json (default: HOPPING.md's defaults)")
    parser.add_argument(
        "--hops", type=int, default=6, metavar="N", help="complete this many hops (6)"
    )
    add_out(parser, "out/hop")


def load_hop(args: argparse.Namespace, p) -> tuple[Body, Hop, HopShape]:
    """The body (``params.json``'s rig keys) and the hop file, checked against the plant; a
    refusal names the file and the field."""
    body = io.load_body(args.params or None)
    where = f"hop file {args.hop}" if args.hop else "HOPPING.md's default hop"
    try:
        values = io.read_json_object(args.hop, "hop") if args.hop else {}
        hop, shape = hop_from_dict(values, p)
        check_hop(hop, p, body)
    except ValueError as exc:
        msg = str(exc)
        raise ValueError(msg if msg.startswith("hop file") else f"{where}: {msg}") from None
    return body, hop, shape


def touchdown_times(traj: HopTrajectory) -> list[float]:
    """Every touchdown's exact time [s] (the first stance sample's time minus its clock)."""
    c = np.asarray(traj.contact).astype(int)
    first = np.flatnonzero(np.diff(c) == 1) + 1
    return [float(v) for v in np.asarray(traj.t)[first] - np.asarray(traj.t_td)[first]]


def _cut(traj: HopTrajectory, n: int) -> HopTrajectory:
    return HopTrajectory(*(np.asarray(c)[:n] for c in traj))


def run(args: argparse.Namespace) -> int:
    params, gains, _, settings = load_model(args, scenario=False)
    body, hop, shape = load_hop(args, params)
    if not 1 <= args.hops <= MAX_HOPS:
        raise ValueError(f"--hops {args.hops}: must be in 1..{MAX_HOPS}")
    t_drop = math.sqrt(2.0 * hop.h0 / params.g) if params.g > 0 else 1.0
    n = int(math.ceil((t_drop + (args.hops + 1) * HOP_GUESS_S) / gains.Tc))
    check_memory(f"--hops {args.hops} ({n} periods)", 4 * n * BYTES_PER_PERIOD)
    out = io.prepare_out(args.out)
    start = time.perf_counter()
    for _ in range(3):
        traj = hop_rollout(params, body, gains, hop, shape, n, settings, whole_periods=True)
        traj.z.block_until_ready()
        check_finite(traj, params, settings, gains)
        rows = hop_table(traj, hop, params.g)
        if len(rows) >= args.hops:
            break
        n *= 2
    wall = time.perf_counter() - start
    if len(rows) < args.hops:
        raise CommandError(
            f"the rig completed {len(rows)} of {args.hops} hops in {n * gains.Tc:g} s (a hop"
            " that does not lift off, or lands and stays); nothing written"
        )
    result = hops_json(traj, hop, params.g, args.hops)
    # The log runs to the touchdown that completes the last hop and on until the DSP has seen
    # the switch there (its errors are measured at that sample).
    t_end = rows[args.hops - 1]["touchdown_s"]
    end = int(np.searchsorted(np.asarray(traj.t), t_end, side="left")) + 1
    traj = _cut(traj, min(end + shape.n_d + SEEN_MARGIN, len(traj.t)))
    result.update(
        n_periods=len(traj.t) - 1,
        whole_periods=True,
        wall_s_including_compile=wall,
        settings={"flow": settings.flow, "n_sub": settings.n_sub, "pr_lam": settings.pr_lam},
        params=as_dict(params),
        body=dict(body._asdict()),
        hop={**hop._asdict(), **shape._asdict()},
        gains=as_dict(gains),
    )
    _write_log(out / "trajectory.csv", traj, params, gains, args)
    io.write_json(out / "hops.json", result)
    hops = result["hops"]
    hop_plots.hop_figure(
        out / "hop.png",
        traj,
        z_f=hop.z_f,
        p1f=hop.p1f,
        p2f=hop.p2f,
        touchdowns=touchdown_times(traj),
        title=f"hopping rig, {len(hops)} hops from h0 = {hop.h0 * 1e3:g} mm",
    )
    last = hops[-1]
    errs = [abs(h["touchdown_z_error_mm"]) for h in hops[1:]] or [math.nan]
    print(
        f"{len(hops)} hops: last apex {last['apex_foot_m'] * 1e3:.1f} mm (foot), period"
        f" {last['period_s']:.3f} s, stance {last['stance_s']:.3f} s, air {last['air_g']:.3f} g;"
        f" apex change {result['apex_change_mm']:+.3f} mm; touchdown |z error| <="
        f" {max(errs):.2g} mm from the second hop -> {out}"
    )
    return 0


def _write_log(path, traj: HopTrajectory, params, gains, args) -> None:
    a = {k: np.asarray(v) for k, v in traj._asdict().items()}
    log = data.make_log(
        a["t"], a["z"], a["p1"], a["p2"], a["u1"], a["u2"], v=a["v"],
        contact=a["contact"].astype(float),
        extra={"y_m": a["y"], "hf_m": a["h_f"], "phase": a["phase"].astype(float),
               "switch": a["switch"].astype(float)},
        meta={"source": "pneuleg hop", "Tc_s": repr(float(gains.Tc)),
              "supply_MPa": repr(params.ps * 1e-6), "hop": str(args.hop or "defaults")},
    )  # fmt: skip
    data.write_log(path, log, stroke=params.s)
