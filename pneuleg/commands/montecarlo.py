"""Monte Carlo study of the closed loop over +-X fluctuations of the plant (vmapped, sharded).

``pneuleg montecarlo --samples N --spread X [--seed S] [--vary Fc,Fs,Bv,ps] [--chunk N]``
samples the varied parameters, runs the paper's scenario (or ``--scenario``) for every sample in
chunks sharded over every device JAX sees, and writes ``montecarlo.json`` (CONTRACT.md),
``samples.csv`` (every sample's values and summary), histograms, scatter plots against the
varied parameters and the worst trajectories. Progress goes to stderr. The files beside the
JSON are written by :mod:`pneuleg.commands.montecarlo_report`; the demo's section (the paper's
section 3 and a Monte Carlo study) is :mod:`pneuleg.commands.section3` (numbers) and
:mod:`pneuleg.commands.section3_report` (figures and prose).

``settling_time_s`` is ``inf`` for a sample that ends outside the 0.5 mm band. It is counted in
``n_not_settled``, sorted above every finite time in the percentiles (a percentile that reaches
into the unsettled samples is ``inf``), and written to JSON as ``null`` (JSON has no infinity).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import tempfile

import jax
import numpy as np

from data import io
from pneuleg.commands import montecarlo_hop
from pneuleg.commands.common import (
    add_model,
    add_out,
    check_memory,
    flag_names,
    load_model,
    n_periods,
    seed,
    warn_if_other_plant,
)
from pneuleg.commands.montecarlo_chunks import (
    STOP_AFTER_CHUNKS,
    ChunkStore,
    agree,
    out_root,
    study_key,
)
from pneuleg.commands.montecarlo_report import (
    histogram_figure,
    samples_csv,
    scatter_figure,
    worst_figure,
)
from pneuleg.commands.section3_report import demo_section  # `pneuleg demo` calls it from here
from pneuleg.runtime import (
    CommandError,
    add_processes,
    check_processes,
    end_distributed,
    free_port,
    local_cores,
    spawn_workers,
    start_distributed,
    stop_workers,
)
from pneuleg_jax import montecarlo
from pneuleg_jax.params import as_dict

BYTES_PER_SAMPLE = 1000
"""Memory a study keeps per sample [bytes]: the peak RSS grew by 400 B per sample from 1024 to
65536 samples (values, summaries, samples.csv's text); rounded up. A chunk's rollouts keep only
their summaries, so the memory does not grow with the periods."""

SAMPLE_PERIODS_PER_S_PER_CORE = 1.5e7
"""A generous rate [sample-periods/s per core]: about ten times the batched rate on this project's
2-core machine (``jax_batch`` in ``bench/results.json``, written by ``python -m bench.compare``)."""

LONGEST_S = 30 * 86400.0
"""A study that would take longer than this [s] even at the generous rate is refused."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_model(parser)
    parser.add_argument("--samples", type=int, required=True, metavar="N", help="sample count")
    parser.add_argument(
        "--spread", type=float, required=True, metavar="X", help="relative spread, 0.2 = +-20 %%"
    )
    parser.add_argument("--seed", type=seed, default=0, metavar="S", help="jax.random seed (0)")
    parser.add_argument(
        "--vary",
        default=",".join(montecarlo.DEFAULT_VARY),
        metavar="LIST",
        help=f"parameters to vary ({','.join(montecarlo.DEFAULT_VARY)})",
    )
    parser.add_argument(
        "--dist",
        choices=montecarlo.DISTRIBUTIONS,
        default="uniform",
        help="distribution of (value/nominal - 1)/spread on [-1, 1]: uniform (default), normal"
        " (sigma 1/2, truncated at +-1), corners (+-1)",
    )
    parser.add_argument(
        "--chunk",
        type=int,
        default=None,
        metavar="N",
        help="samples per compiled batch (default: chosen for the devices, see"
        " docs/throughput.md); bounds memory",
    )
    parser.add_argument(
        "--dtype",
        choices=("float64", "float32"),
        default="float64",
        help="float type of the rollouts (float64; float32 is faster, its accuracy cost is in"
        " docs/throughput.md)",
    )
    parser.add_argument(
        "--resume",
        action="store_true",
        help="reuse the chunks an interrupted run of the same study left in --out",
    )
    parser.add_argument("--t-final", type=float, default=1.0, metavar="S", help="duration (1 s)")
    parser.add_argument(
        "--worst", type=int, default=3, metavar="K", help="worst samples to plot per criterion (3)"
    )
    parser.add_argument("--quiet", action="store_true", help="no progress display on stderr")
    add_processes(parser)
    add_out(parser, "out/montecarlo")
    montecarlo_hop.add_arguments(parser)  # --hop F: the hopping study


class _ProgressLine:
    """``montecarlo: 4096/10000 samples, 612 rollouts/s, 6.7 s`` on stderr: one line rewritten in
    place on a terminal, one line per chunk otherwise. The rate leaves out the first chunk, whose
    time is mostly compilation."""

    def __init__(self, stream=None) -> None:
        self.stream = sys.stderr if stream is None else stream
        self.tty = getattr(self.stream, "isatty", lambda: False)()
        self.first: tuple[int, float] | None = None

    def __call__(self, done: int, total: int, elapsed: float) -> None:
        if self.first is None:
            self.first = (done, elapsed)
            rate = f"first chunk (compiling) {elapsed:.1f} s"
        else:
            d0, t0 = self.first
            rate = f"{(done - d0) / max(elapsed - t0, 1e-9):.0f} rollouts/s, {elapsed:.1f} s"
        text = f"montecarlo: {done}/{total} samples, {rate}"
        if self.tty:
            self.stream.write("\r" + text.ljust(72) + ("\n" if done >= total else ""))
        else:
            self.stream.write(text + "\n")
        self.stream.flush()


_WORKER_SKIP = {"out", "processes", "coordinator", "num_processes", "process_id", "quiet"}


def _worker_argv(args: argparse.Namespace) -> list[str]:
    """The command line of this run for a worker process: every option of the study as given,
    without the output and process options."""
    parser = argparse.ArgumentParser(add_help=False)
    add_arguments(parser)
    argv = ["montecarlo"]
    for action in parser._actions:
        if not action.option_strings or action.dest in _WORKER_SKIP:
            continue
        value = getattr(args, action.dest, None)
        if isinstance(action, argparse._StoreTrueAction):
            argv += [action.option_strings[0]] if value else []
        elif value is not None:
            argv += [
                action.option_strings[0],
                repr(value) if isinstance(value, float) else str(value),
            ]
    return argv


def run(args: argparse.Namespace) -> int:
    if args.hop is not None:
        return montecarlo_hop.run(args)
    params, gains, scenario, settings = load_model(args)
    warn_if_other_plant("montecarlo", args.gains, params, args.params)
    flags = {"samples": "--samples", "spread": "--spread", "chunk": "--chunk", "vary": "--vary"}
    chunk_req = 1 if args.chunk is None else args.chunk
    with flag_names(flags):
        vary = montecarlo.parse_vary(args.vary)
        montecarlo.validate(params, args.samples, args.spread, vary, chunk_req)
    if args.worst < 0:
        raise ValueError(f"--worst {args.worst}: must be >= 0")
    check_processes(args)
    n = n_periods(args.t_final, gains.Tc)
    check_study_size(args.samples, n, cores=local_cores())  # before JAX starts its backends
    out = io.prepare_out(args.out)

    workers: list = []
    with contextlib.ExitStack() as stack:
        if args.processes > 1:  # this process is process 0 of N local ones
            per = max(1, local_cores() // args.processes)
            address = f"127.0.0.1:{free_port()}"
            scratch = stack.enter_context(tempfile.TemporaryDirectory(prefix="pneuleg-mc-"))
            argv = [*_worker_argv(args), "--quiet", "--out", scratch]
            workers = spawn_workers(argv, address, args.processes, per)
            stack.callback(stop_workers, workers, 0.0)  # on the way out: none left running
            start_distributed(address, args.processes, 0, cpu_devices=per)
        elif args.coordinator is not None:
            start_distributed(args.coordinator, args.num_processes, args.process_id)
        lead = jax.process_index() == 0
        values = montecarlo.sample_values(
            jax.random.key(args.seed), params, args.samples, args.spread, vary, args.dist
        )
        n_dev = len(jax.devices())
        chunk = montecarlo.default_chunk(n_dev) if args.chunk is None else args.chunk
        chunk, n_chunks = montecarlo.chunk_layout(args.samples, chunk, n_dev)
        key = study_key(params, gains, scenario, settings, n, values, args.dtype, chunk)
        store = ChunkStore(out_root(args.out), key, n_chunks) if lead else None
        done: dict[int, dict[str, np.ndarray]] = {}
        if store is not None:
            if args.resume:
                done = store.load()
                sys.stderr.write(
                    f"montecarlo: resuming, {len(done)} of {n_chunks} chunks already done\n"
                )
            else:
                store.clear()  # an earlier run's chunks of this study: not asked for
        done = agree(done, n_chunks)
        ran = [0]
        stop_after = int(os.environ.get(STOP_AFTER_CHUNKS, "0")) if lead else 0

        def on_chunk(i: int, summaries: dict[str, np.ndarray]) -> None:
            if store is not None:
                store.save(i, summaries)
            ran[0] += 1
            if stop_after and ran[0] >= stop_after:
                raise KeyboardInterrupt  # the test hook: as if Ctrl-C came now

        study = montecarlo.run_values(
            params,
            gains,
            scenario,
            values,
            n,
            settings,
            chunk=chunk,
            progress=None if args.quiet or not lead else _ProgressLine(),
            dtype=args.dtype,
            done=done,
            on_chunk=on_chunk,
        )
        n_devices, devices = study.n_devices, [str(d) for d in jax.devices()]
        if not lead:
            return 0  # process 0 writes the results
        stats = montecarlo.statistics(study)
        worst = montecarlo.worst_indices(study, args.worst)
        result = {
            "N": args.samples,
            "seed": args.seed,
            "spread": args.spread,
            "dist": args.dist,
            "varied": list(vary),
            "varied_parameters": {
                name: {
                    "nominal": float(getattr(params, name)),
                    "low": float(getattr(params, name)) * (1.0 - args.spread),
                    "high": float(getattr(params, name)) * (1.0 + args.spread),
                    "sampled_min": float(np.min(study.values[name])),
                    "sampled_max": float(np.max(study.values[name])),
                }
                for name in vary
            },
            "n_overshoot": stats["n_overshoot"],
            "overshoot_threshold_mm": montecarlo.OVERSHOOT_THRESHOLD_MM,
            "n_failed": stats["n_failed"],
            "n_not_settled": stats["n_not_settled"],
            "metrics": stats["metrics"],
            "settling_time_note": "inf (not settled within t_final) sorts above every finite time;"
            " a percentile reaching into unsettled samples is inf, written as null",
            "worst": {
                crit: [
                    {
                        "index": i,
                        "values": {k: float(v[i]) for k, v in study.values.items()},
                        "summary": {m: float(study.summaries[m][i]) for m in montecarlo.METRICS},
                    }
                    for i in idx
                ]
                for crit, idx in worst.items()
            },
            "t_final_s": n * gains.Tc,
            "n_periods": n,
            "settings": {"flow": settings.flow, "n_sub": settings.n_sub, "pr_lam": settings.pr_lam},
            "params": as_dict(params),
            "gains": as_dict(gains),
            "scenario": as_dict(scenario),
            "dtype": args.dtype,
            "n_devices": n_devices,
            "devices": devices,
            "n_processes": jax.process_count(),
            "chunk": study.chunk,
            "wall_s_including_compile": study.wall_s,
        }
        io.write_json(out / "montecarlo.json", result)
        io.atomic_write_text(out / "samples.csv", samples_csv(study))
        histogram_figure(out / "histograms.png", study, title=_title(args, vary))
        scatter_figure(out / "scatter.png", study, params, title=_title(args, vary))
        if args.worst > 0:
            worst_figure(out / "worst.png", study, worst, params, gains, scenario, n, settings)
        m = stats["metrics"]
        print(
            f"{args.samples} samples (+-{args.spread * 100:g} % on {','.join(vary)}):"
            f" final error {m['final_error_mm']['min']:+.4f}..{m['final_error_mm']['max']:+.4f} mm,"
            f" overshoot max {m['overshoot_mm']['max']:.4f} mm ({stats['n_overshoot']} samples),"
            f" p1 error max |{max(abs(m['final_p1_error_MPa']['min']), abs(m['final_p1_error_MPa']['max'])) * 1e3:.3f}| kPa,"  # noqa: E501
            f" p2 error max |{max(abs(m['final_p2_error_MPa']['min']), abs(m['final_p2_error_MPa']['max'])) * 1e3:.3f}| kPa"  # noqa: E501
            f" -> {out}"
        )
        if store is not None:
            store.clear()
        if workers and any(end_distributed(workers)):
            raise CommandError("a worker process failed (its message is above)")
        if stats["n_failed"]:
            sys.stderr.write(
                f"pneuleg montecarlo: warning: {stats['n_failed']} sample(s) gave NaN summaries"
                " (left out of the metrics; see samples.csv)\n"
            )
        return 0


def check_study_size(samples: int, n: int, cores: int | None = None) -> None:
    """Refuse a study plainly beyond this machine: more memory than it has, or more time than
    :data:`LONGEST_S` at a rate ten times the measured one."""
    check_memory(f"--samples {samples}", samples * BYTES_PER_SAMPLE)
    cores = cores or len(jax.devices())
    seconds = samples * n / (SAMPLE_PERIODS_PER_S_PER_CORE * cores)
    if seconds > LONGEST_S:
        raise ValueError(
            f"--samples {samples} x {n} periods: would take at least {seconds / 86400:.3g} days"
            f" on {cores} core(s) (at {SAMPLE_PERIODS_PER_S_PER_CORE:g} sample-periods/s per"
            f" core, ten times the measured rate); split the study or shorten --t-final"
        )


def _title(args: argparse.Namespace, vary: tuple[str, ...]) -> str:
    return f"{args.samples} samples, {args.dist} +-{args.spread * 100:g} % on {', '.join(vary)}"


__all__ = ["add_arguments", "check_study_size", "demo_section", "run"]
