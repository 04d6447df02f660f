"""Fit friction, flow gain and valve parameters to rig logs (multiple shooting).

``pneuleg identify LOG.csv... [--params F] [--free LIST] [--starts N] [--iters N]
[--heldout LOG.csv] --out DIR`` writes ``params.json`` (complete), ``identification.json`` and
one figure per log. Everything is computed first; then each file is written atomically. A fit
that stops on its iteration limit, ends at a bound, cannot reduce the loss or is contradicted by
the second solver, whose residuals the model does not explain (status "inadequate"), or that
leaves a free parameter undetermined, writes ``identification.json`` (with the reasons), the
figures and its best point as ``params_unaccepted.json``, no ``params.json``, and exits with
status 3.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from data.logs import read_log
from identify import core, report
from identify.fit import identify, parse_free
from identify.stretches import MAX_FIT_S
from pneuleg.commands.common import add_params, flag_names, load_plant, prepare_out, seed
from pneuleg.runtime import CommandError, add_cache_dir, use_compilation_cache
from pneuleg_jax import Settings
from pneuleg_jax.settings import FLOW_FORMS


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("logs", nargs="+", metavar="LOG.csv", help="rig logs to fit")
    add_params(parser, help="params.json: the start and fixed values")
    parser.add_argument(
        "--free",
        metavar="LIST",
        help=f"parameters to fit (default {' '.join(core.DEFAULT_FREE)}; also u0_1 u0_2, and"
        " the chambers' leaks G1 G2, otherwise fitted where the leak test finds one)",
    )
    parser.add_argument("--starts", type=int, default=4, metavar="N", help="vmapped starts (4)")
    parser.add_argument(
        "--search-iters", type=int, default=8, metavar="N", help="optax iterations of the search"
    )
    parser.add_argument(
        "--iters", type=int, default=60, metavar="N", help="iteration limit of the final fit (60)"
    )
    parser.add_argument(
        "--segment-ms", type=float, default=50.0, metavar="MS", help="segment length (50 ms)"
    )
    parser.add_argument("--heldout", nargs="*", default=[], metavar="LOG.csv", help="validation")
    parser.add_argument("--seed", type=seed, default=0, help="seed of the random starts")
    parser.add_argument(
        "--no-second-opinion", action="store_true", help="skip scipy.optimize.least_squares"
    )
    parser.add_argument(
        "--max-fit-s",
        type=float,
        default=MAX_FIT_S,
        metavar="S",
        help=f"logs longer in all are fitted on their most informative stretches, the rest"
        f" checked ({MAX_FIT_S:g} s; 0: every row)",
    )
    parser.add_argument(
        "--sealed",
        action="store_true",
        help="keep the chambers as the parameters give them: a leak the test finds refuses the"
        " fit (exit 3) where it moves a parameter by more than its standard error, instead of"
        " being fitted",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress display")
    parser.add_argument("--flow", choices=FLOW_FORMS, default="iso6358", help="valve flow form")
    parser.add_argument("--n-sub", type=int, default=Settings().n_sub, metavar="N")
    add_cache_dir(parser)
    parser.add_argument("--out", default="out/identify", metavar="DIR", help="output folder")


def _stem(path: str) -> str:
    return Path(path).stem


def run(args: argparse.Namespace) -> int:
    base = load_plant(args)
    with flag_names({"free": "--free"}):
        free = parse_free(args.free)
    if args.n_sub < 1:
        raise ValueError(f"--n-sub {args.n_sub}: must be >= 1")
    if not args.max_fit_s >= 0:
        raise ValueError(f"--max-fit-s {args.max_fit_s:g}: must be >= 0 (0: every row)")
    logs = [read_log(f, stroke=base.s) for f in args.logs]
    held = [read_log(f, stroke=base.s) for f in args.heldout]
    Tc = logs[0].Tc
    segment = round(args.segment_ms * 1e-3 / Tc)
    if segment < 2:
        raise ValueError(f"--segment-ms {args.segment_ms:g}: must be at least two periods")
    longest = max(range(len(logs)), key=lambda i: len(logs[i]))
    if segment > len(logs[longest]):
        raise ValueError(
            f"--segment-ms {args.segment_ms:g}: longer than every log (the longest,"
            f" {args.logs[longest]}, has {len(logs[longest])} rows)"
        )
    names = [_stem(f) for f in args.logs]
    hnames = [_stem(f) for f in args.heldout]
    if len(set(names + hnames)) != len(names) + len(hnames):
        raise ValueError("two logs share a file name; their figures would collide")
    out = prepare_out(args.out)
    use_compilation_cache(args.cache_dir)
    flags = {"starts": "--starts", "search_iters": "--search-iters", "iters": "--iters"}
    result = flag_names(flags)(identify)(  # the library's argument names as our flags
        logs,
        base,
        free=free,
        starts=args.starts,
        search_iters=args.search_iters,
        iters=args.iters,
        segment=segment,
        seed=args.seed,
        heldout=held,
        second_opinion=not args.no_second_opinion,
        st=Settings(flow=args.flow, n_sub=args.n_sub),
        stream=None if args.quiet else sys.stderr,
        names=names,
        heldout_names=hnames,
        max_fit_s=args.max_fit_s or None,
        fit_leaks=not args.sealed,
    )
    report.write_results(out, result)
    if not result.ok:
        raise CommandError(
            "; ".join(result.problems) + f" (details: {out / 'identification.json'})"
        )
    print("\n".join(report.value_lines(result.report)))
    print(f"params: {out / 'params.json'}")
    return 0
