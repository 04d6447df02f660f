"""Monte Carlo study of the closed loop over +-X fluctuations of the plant (vmapped, sharded).

``pneuleg montecarlo --samples N --spread X [--seed S] [--vary Fc,Fs,Bv,ps] [--chunk N]``
samples the varied parameters, runs the paper's scenario (or ``--scenario``) for every sample in
chunks sharded over every device JAX sees, and writes ``montecarlo.json`` (CONTRACT.md),
``samples.csv`` (every sample's values and summary), histograms, scatter plots against the
varied parameters and the worst trajectories. Progress goes to stderr.

``settling_time_s`` is ``inf`` for a sample that ends outside the 0.5 mm band. It is counted in
``n_not_settled``, sorted above every finite time in the percentiles (a percentile that reaches
into the unsettled samples is ``inf``), and written to JSON as ``null`` (JSON has no infinity).
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import hashlib
import io as _io
import json
import os
import shutil
import sys
import tempfile
import time
from functools import partial
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from data import io
from pneuleg import plots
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
from pneuleg_jax import montecarlo, plant
from pneuleg_jax.constants import P_ATM
from pneuleg_jax.controller import energy_pd
from pneuleg_jax.params import PAPER_GAINS, PAPER_SCENARIO, Gains, Params, Scenario, as_dict
from pneuleg_jax.rollout import Trajectory, closed_loop
from pneuleg_jax.settings import DEFAULT_SETTINGS, Settings
from pneuleg_jax.summary import summarize
from tune.bound import energy_stiffness  # the CLI layer sits above tuning

BYTES_PER_SAMPLE = 1000
"""Memory a study keeps per sample [bytes]: the peak RSS grew by 400 B per sample from 1024 to
65536 samples (values, summaries, samples.csv's text); rounded up. A chunk's rollouts keep only
their summaries, so the memory does not grow with the periods."""

SAMPLE_PERIODS_PER_S_PER_CORE = 1.5e7
"""A generous rate [sample-periods/s per core]: ten times the batched rate measured on this
project's 2-core machine (1024 rollouts of 1000 periods in 0.34 s, bench.compare)."""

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


CHUNK_STORE = ".pneuleg-montecarlo-chunks"
"""Folder inside ``--out`` where a study keeps its finished chunks until it succeeds (one
sub-folder per study, named by a hash of its inputs), so ``--resume`` can pick them up."""

_WORKER_SKIP = {"out", "processes", "coordinator", "num_processes", "process_id", "quiet"}

STOP_AFTER_CHUNKS = "PNEULEG_MONTECARLO_STOP_AFTER_CHUNKS"
"""A test hook (environment variable): process 0 stops, as a Ctrl-C would, after this many
chunks of its run, leaving them in the chunk store."""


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


def _out_root(staged: str) -> Path:
    """The ``--out`` folder itself: the CLI runs a command in a staging folder inside it."""
    path = Path(staged)
    return path.parent if path.name.startswith(".pneuleg-montecarlo-") else path


class _ChunkStore:
    """Finished chunks of one study on disk (``<--out>/.pneuleg-montecarlo-chunks/<hash>/``,
    one ``chunk-<i>.npz`` of its summaries each, written atomically), removed after success."""

    def __init__(self, root: Path, key: str, n_chunks: int) -> None:
        self.folder = root / CHUNK_STORE / key
        self.n_chunks = n_chunks

    def load(self) -> dict[int, dict[str, np.ndarray]]:
        done = {}
        for i in range(self.n_chunks):
            path = self.folder / f"chunk-{i:06d}.npz"
            try:
                with np.load(path) as z:
                    done[i] = {m: np.asarray(z[m]) for m in montecarlo.METRICS}
            except (OSError, KeyError, ValueError):
                continue  # missing or unreadable: run it again
        return done

    def save(self, i: int, summaries: dict[str, np.ndarray]) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        tmp = self.folder / f".chunk-{i:06d}.{os.getpid()}.npz"
        np.savez(tmp, **summaries)
        os.replace(tmp, self.folder / f"chunk-{i:06d}.npz")

    def clear(self) -> None:
        shutil.rmtree(self.folder, ignore_errors=True)
        try:
            self.folder.parent.rmdir()  # the store itself, once no study is left in it
        except OSError:
            pass


def study_key(
    params: Params,
    gains: Gains,
    scenario: Scenario,
    settings: Settings,
    n: int,
    values: dict[str, np.ndarray],
    dtype: str,
    chunk: int,
) -> str:
    """A hash of everything a study's chunks depend on: the plant, gains, scenario, settings,
    periods, float type, chunk size and the sampled values themselves (so the seed, spread,
    distribution, sample count and varied fields too)."""
    h = hashlib.sha256()
    meta = {
        "params": as_dict(params),
        "gains": as_dict(gains),
        "scenario": as_dict(scenario),
        "settings": [settings.flow, settings.n_sub, settings.pr_lam, settings.ad],
        "n_periods": n,
        "dtype": dtype,
        "chunk": chunk,
        "varied": list(values),
    }
    h.update(json.dumps(meta, sort_keys=True).encode())
    for name in values:
        h.update(np.ascontiguousarray(values[name], dtype=np.float64).tobytes())
    return h.hexdigest()[:20]


def _agree(done: dict[int, dict[str, np.ndarray]], n_chunks: int) -> dict:
    """Under ``jax.distributed``: every process takes process 0's set of finished chunks (the
    others hold no chunk store: their entries are placeholders, never written out)."""
    if jax.process_count() == 1:
        return done
    from jax.experimental import multihost_utils

    mask = np.zeros(n_chunks, dtype=np.int32)
    mask[list(done)] = 1
    mask = np.asarray(multihost_utils.broadcast_one_to_all(mask))
    if jax.process_index() == 0:
        return done
    nan = {m: np.full(1, np.nan) for m in montecarlo.METRICS}
    return {int(i): nan for i in np.flatnonzero(mask)}


def run(args: argparse.Namespace) -> int:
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
        store = _ChunkStore(_out_root(args.out), key, n_chunks) if lead else None
        done: dict[int, dict[str, np.ndarray]] = {}
        if store is not None:
            if args.resume:
                done = store.load()
                sys.stderr.write(
                    f"montecarlo: resuming, {len(done)} of {n_chunks} chunks already done\n"
                )
            else:
                store.clear()  # an earlier run's chunks of this study: not asked for
        done = _agree(done, n_chunks)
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


def samples_csv(study: montecarlo.Study) -> str:
    """Every sample: its index, the varied values (SI) and its summary (``inf`` kept as ``inf``)."""
    buf = _io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    names = list(study.values)
    w.writerow(["index", *names, *montecarlo.METRICS])
    for i in range(len(study.summaries[montecarlo.METRICS[0]])):
        row = [study.values[k][i] for k in names] + [
            study.summaries[m][i] for m in montecarlo.METRICS
        ]
        w.writerow([i, *(repr(float(x)) for x in row)])
    return buf.getvalue()


_LABELS = {
    "overshoot_mm": "overshoot [mm]",
    "final_error_mm": "final position error z - z_d [mm]",
    "final_p1_error_MPa": "final p1 error [kPa]",
    "final_p2_error_MPa": "final p2 error [kPa]",
    "settling_time_s": "settling time (0.5 mm band) [s]",
}
_SCALE = {"final_p1_error_MPa": 1e3, "final_p2_error_MPa": 1e3}


def histogram_figure(path: Path, study: montecarlo.Study, title: str = "") -> None:
    """One histogram per summary quantity; unsettled samples are counted in the title."""
    plt = plots.plt
    fig, axes = plt.subplots(2, 3, figsize=(12, 6.5))
    for ax, m in zip(axes.flat, montecarlo.METRICS, strict=False):
        x = study.summaries[m] * _SCALE.get(m, 1.0)
        finite = x[np.isfinite(x)]
        ax.hist(finite, bins=40, color="C0")
        ax.set_xlabel(_LABELS[m])
        ax.set_ylabel("samples")
        if finite.size < x.size:
            ax.set_title(f"{x.size - finite.size} not finite (not shown)", fontsize=9)
        ax.grid(alpha=0.3)
    axes.flat[-1].axis("off")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def scatter_figure(path: Path, study: montecarlo.Study, base: Params, title: str = "") -> None:
    """Final position error and the larger final pressure error against each varied factor."""
    plt = plots.plt
    names = list(study.values)
    fig, axes = plt.subplots(2, len(names), figsize=(3.2 * len(names) + 1, 6), squeeze=False)
    s = study.summaries
    perr = np.maximum(np.abs(s["final_p1_error_MPa"]), np.abs(s["final_p2_error_MPa"])) * 1e3
    for j, name in enumerate(names):
        f = study.values[name] / float(getattr(base, name))
        axes[0, j].plot(f, s["final_error_mm"], ".", ms=2)
        axes[1, j].plot(f, perr, ".", ms=2, color="C1")
        axes[1, j].set_xlabel(f"{name} / nominal")
        for ax in axes[:, j]:
            ax.grid(alpha=0.3)
    axes[0, 0].set_ylabel("final z - z_d [mm]")
    axes[1, 0].set_ylabel("max |final p error| [kPa]")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def worst_figure(
    path: Path,
    study: montecarlo.Study,
    worst: dict[str, list[int]],
    base: Params,
    g: Gains,
    sc: Scenario,
    n: int,
    st: Settings,
) -> None:
    """The worst samples' responses (re-simulated one by one) beside the nominal plant."""
    runs: dict[str, Trajectory] = {"nominal": closed_loop(base, g, sc, n, st)}
    seen: set[int] = set()
    for crit, idx in worst.items():
        for i in idx:
            if i in seen:
                continue
            seen.add(i)
            runs[f"#{i} (worst {crit})"] = closed_loop(
                montecarlo.sample_params(base, study, i), g, sc, n, st
            )
    plots.response_figure(
        path, runs, targets={"zd": sc.zd, "p1d": sc.p1d, "p2d": sc.p2d}, title="worst samples"
    )


# --------------------------------------------------------------------------------------------
# The paper's section 3, for `pneuleg demo`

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


def _perr(s: dict[str, np.ndarray]) -> np.ndarray:
    return np.maximum(np.abs(s["final_p1_error_MPa"]), np.abs(s["final_p2_error_MPa"]))


def _sweep_figures(out: Path, res: dict[str, Any], base: Params, sc: Scenario) -> None:
    plt = plots.plt
    f = res["factor"]
    k_e = energy_stiffness(base, sc)
    for case, (zfig, pfig), xlabel in (
        ("friction", ("fig3_friction_position.png", "fig4_friction_pressure.png"), "Fc, Fs, Bv"),
        ("supply", ("fig5_supply_position.png", "fig6_supply_pressure.png"), "ps"),
    ):
        s = res[case]
        fig, ax = plt.subplots(figsize=(6, 4))
        ax.plot(f, s["final_error_mm"], "o-", ms=3, label="final z - z_d")
        ax.plot(f, s["overshoot_mm"], "s--", ms=3, label="overshoot")
        if case == "friction":
            ax.plot(
                f,
                -(f - 1.0) * base.Fc / k_e * 1e3,
                "k:",
                label=f"-dF_c / {k_e:.0f} N/m (energy stiffness)",
            )
        ax.set_xlabel(f"{xlabel} / nominal")
        ax.set_ylabel("[mm]")
        ax.set_title(f"position error against the {case} fluctuation (t = 1 s)")
        ax.grid(alpha=0.3)
        ax.legend()
        fig.tight_layout()
        fig.savefig(out / zfig, dpi=100)
        plt.close(fig)
        fig, ax = plt.subplots(figsize=(6, 4))
        ax.plot(f, s["final_p1_error_MPa"] * 1e3, "o-", ms=3, label="p1 - p1d")
        ax.plot(f, s["final_p2_error_MPa"] * 1e3, "s-", ms=3, label="p2 - p2d")
        ax.set_xlabel(f"{xlabel} / nominal")
        ax.set_ylabel("final pressure error [kPa]")
        ax.set_title(f"pressure error against the {case} fluctuation (t = 1 s)")
        ax.grid(alpha=0.3)
        ax.legend()
        fig.tight_layout()
        fig.savefig(out / pfig, dpi=100)
        plt.close(fig)
    fg = res["grid_factor"]
    s = res["both"]
    k = len(fg)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5))
    for ax, field, label, scale in (
        (axes[0], s["final_error_mm"], "final z - z_d [mm]", 1.0),
        (axes[1], _perr(s), "max |final p error| [kPa]", 1e3),
    ):
        im = ax.imshow(
            (field * scale).reshape(k, k).T,
            origin="lower",
            extent=(fg[0], fg[-1], fg[0], fg[-1]),
            aspect="auto",
            cmap="coolwarm" if scale == 1.0 else "viridis",
        )
        ax.set_xlabel("friction Fc, Fs, Bv / nominal")
        ax.set_ylabel("supply ps / nominal")
        ax.set_title(label)
        fig.colorbar(im, ax=ax)
    fig.suptitle("friction and supply fluctuating together (Fig. 7)")
    fig.tight_layout()
    fig.savefig(out / "fig7_both.png", dpi=100)
    plt.close(fig)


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
            "max_abs_final_p_error_kPa": float(np.max(_perr(s))) * 1e3,
        }

    su = res["supply"]
    ok_supply = f[_perr(su) < PAPER_P_ERROR_MPA]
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


def _public(nums: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in nums.items() if not k.startswith("_")}


def _span(lo_hi: list[float]) -> str:
    return f"{lo_hi[0]:+.3f}..{lo_hi[1]:+.3f}"


def _within(x: float, ref: float, rel: float = AGREE_REL) -> bool:
    return abs(x - ref) <= rel * abs(ref)


def study3_markdown(nums: dict[str, Any], title: str, files: str, full: bool = True) -> str:
    """Markdown of one section-3 study; every claim is computed from ``nums``
    (:func:`study3_numbers`, written to ``files``). ``full``: with the figures and the
    absolute-energy diagnostic."""
    rows, su, fr = nums["rows"], nums["supply"], nums["friction"]
    kg, ka = nums["stiffness_N_per_m"]["gauge"], nums["stiffness_N_per_m"]["absolute"]
    pred_g, pred_a = nums["predicted_shift_mm"]["gauge"], nums["predicted_shift_mm"]["absolute"]
    dF = nums["dF_N"]
    paper = {"friction": ("<= 0.18 mm", "< 0.001 MPa"), "supply": ("< 0.02 mm",
             "negligible above 0.43 MPa"), "both": ("<= 0.19 mm", "< 0.001 MPa")}  # fmt: skip

    def table_row(case):
        r, (zp, pp) = rows[case], paper[case]
        return (
            f"| {case} +-{SPREAD * 100:g} % | {zp} | {r['max_abs_final_error_mm']:.3f} mm"
            f" | {r['max_overshoot_mm']:.3f} mm | {pp} | {r['max_abs_final_p_error_kPa']:.3f} kPa |"
        )

    bullets = []
    p_max = max(r["max_abs_final_p_error_kPa"] for r in rows.values())
    bullets.append(
        "- **Pressure errors agree**: below 1 kPa (0.001 MPa) in every case (largest"
        f" {p_max:.3f} kPa)."
        if p_max < PAPER_P_ERROR_MPA * 1e6 / 1e3
        else f"- **Pressure errors differ**: up to {p_max:.3f} kPa (paper: < 1 kPa)."
    )
    sz = rows["supply"]["max_abs_final_error_mm"]
    low_ok = su["lowest_ps_with_p_error_below_1kPa_MPa"]
    bullets.append(
        f"- **Supply {'agrees' if sz < PAPER_SUPPLY_MM else 'differs'}** on the rest point: the"
        f" final position error stays within {sz:.3f} mm over the supply sweep (paper:"
        f" < {PAPER_SUPPLY_MM} mm); the settling time ranges over"
        f" {su['settling_time_s'][0]:.3f}..{su['settling_time_s'][1]:.3f} s. The final pressure"
        " errors stay below 1 kPa "
        + (f"for p_s >= {low_ok:.3f} MPa (lowest swept {su['lowest_ps_swept_MPa']:.3f} MPa;"
           " the paper: above 0.43 MPa)." if low_ok is not None
           else "for no supply in the sweep.")
        + f" A supply below p2d = {su['p2d_MPa']:.3f} MPa could not reach the set point at all."
    )  # fmt: skip
    fz = rows["friction"]["max_abs_final_error_mm"]
    slope = fr["slope_mm_per_factor"]
    slope_pred = -nums["Fc_N"] / kg * 1e3
    slope_holds = _within(slope, slope_pred)
    abs_is_paper = abs(pred_a - PAPER_FRICTION_MM) <= 0.01
    bullets.append(
        f"- **Friction: the model's error is"
        f" {'larger than' if fz > PAPER_FRICTION_MM else 'within'} the paper's**,"
        f" {fz:.3f} mm against <= {PAPER_FRICTION_MM} mm. At rest both energies"
        " sit at their set points (valves at null), so the chamber pressures follow the position"
        " as p_i = E_id (k-1)/V_i(z): a spring of stiffness A (p2d/(z_d+z20) + p1d/(s-z_d+z10))"
        f" = {kg:.0f} N/m. +-{dF:.3g} N of Coulomb friction would move the rest point by"
        f" -+{pred_g:.3f} mm, a slope of {slope_pred:.3f} mm per unit friction factor; the sweep's"
        f" fitted slope is {slope:.3f} mm, "
        + ("which the stiffness explains" if slope_holds else "which the stiffness does NOT"
           " explain (the piston does not creep into that rest point)")
        + f" (within {AGREE_REL:.0%}: {'yes' if slope_holds else 'no'}). With the energies from"
        f" ABSOLUTE pressures the spring is {ka:.0f} N/m and the same +-{dF:.3g} N gives"
        f" -+{pred_a:.3f} mm, "
        + ("the paper's 0.18 mm: the paper's simulation may have used absolute pressures in eq. 9"
           " (MODEL.md fixes gauge, as the DSP reads the sensors)." if abs_is_paper
           else f"not the paper's {PAPER_FRICTION_MM} mm.")
    )  # fmt: skip
    fs = fr["Fs_only_final_error_spread_mm"]
    bullets.append(
        f"- F_s alone over {1 - SPREAD:g}..{1 + SPREAD:g} moves the final position over"
        f" {fs * 1e3:.2f} um (max - min), "
        + ("a small part of the friction sweep's effect: the piston ends sliding slowly into its"
           " rest point rather than sticking short of it."
           if fs < 0.1 * fr["final_error_spread_mm"]
           else "a large part of the friction sweep's effect: where the piston stops depends on"
           " when it sticks, not only on the energy spring.")
    )  # fmt: skip
    lo_over = fr["low_max_overshoot_mm"]
    bullets.append(
        (f"- Low friction overshoots, by up to {lo_over:.3f} mm"
         if lo_over > montecarlo.OVERSHOOT_THRESHOLD_MM
         else f"- Low friction does not overshoot (at most {lo_over * 1e3:.3f} um)")
        + f"; its final errors span {_span(fr['low_final_error_mm'])} mm, high friction's"
        f" {_span(fr['high_final_error_mm'])} mm. The paper reports no overshoot."
    )  # fmt: skip
    bal = nums["balance_Pa"]
    if bal["set_points"] < bal["needed_up"]:
        bullets.append(
            f"- The set points carry p2d - p1d = {bal['set_points']:.0f} Pa, less than"
            f" (m g + F_c)/A = {bal['needed_up']:.0f} Pa on this plant: they cannot hold the"
            " piston at z_d after an upward move, whatever the fluctuation."
        )
    corner_rows = [
        f"| {k} | {v['final_error_mm']:+.4f} | {v['overshoot_mm']:.4f}"
        f" | {v['final_p1_error_MPa'] * 1e3:+.3f} | {v['final_p2_error_MPa'] * 1e3:+.3f}"
        f" | {v['settling_time_s']:.3f} |"
        for k, v in nums["corners"].items()
    ]
    lines = [
        title,
        "",
        "Each study runs the paper's scenario for 1 s (default settings) with the paper's gains"
        " and the plant's friction (F_c, F_s, B_v scaled together) and/or supply pressure p_s"
        f" scaled by a factor in {1 - SPREAD:g}..{1 + SPREAD:g} ({len(nums['factor'])} factors"
        f" per sweep, a {len(nums['grid_factor'])}^2 grid for both together), all rollouts"
        " batched with vmap. Errors are the final values at t = 1 s.",
        "",
        "| case | paper: position error | model: max abs final z error | model: max overshoot"
        " | paper: pressure error | model: max abs final p error |",
        "| --- | --- | --- | --- | --- | --- |",
        *(table_row(c) for c in ("friction", "supply", "both")),
        "",
    ]
    if full:
        lines += [
            "![Fig. 3](fig3_friction_position.png) ![Fig. 4](fig4_friction_pressure.png)",
            "",
            "![Fig. 5](fig5_supply_position.png) ![Fig. 6](fig6_supply_pressure.png)",
            "",
            "![Fig. 7](fig7_both.png)",
            "",
        ]
    lines += [
        "Corner cases (mm, kPa, s):",
        "",
        "| case | final z error | overshoot | p1 error | p2 error | settling time |",
        "| --- | --- | --- | --- | --- | --- |",
        *corner_rows,
        "",
    ]
    if full:
        lines += ["![corners](fig7_corners.png)", ""]
    lines += ["Where this model agrees with the paper, and where not:", "", *bullets, ""]
    if full:
        ab = nums["absolute"]
        lv = ab["levels"]
        k = len(lv)
        hi = [ab["final_error_mm"][k * (k - 1) + j] for j in range(k)]
        lo = [ab["final_error_mm"][j] for j in range(k)]
        lo_over_abs = max(ab["overshoot_mm"][j] for j in range(k))
        lands = all(_within(-v, pred_a) for v in hi)
        lines += [
            "Check of the absolute-pressure explanation: the controller with absolute-pressure"
            " energies (`closed_loop_absolute_energy`, a diagnostic, not the project's model) on"
            " the friction x supply corners (final z error / overshoot, mm):",
            "",
            "| friction \\ supply | " + " | ".join(f"x{v:g}" for v in lv) + " |",
            "| --- | --- | --- | --- |",
            *[
                f"| x{lv[i]:g} | "
                + " | ".join(
                    f"{ab['final_error_mm'][k * i + j]:+.3f} / {ab['overshoot_mm'][k * i + j]:.3f}"
                    for j in range(k)
                )
                + " |"
                for i in range(k)
            ],
            "",
            (f"High friction lands at the predicted {-pred_a:+.3f} mm for every supply"
             f" ({min(hi):+.3f}..{max(hi):+.3f} mm, within {AGREE_REL:.0%})." if lands
             else f"High friction lands at {min(hi):+.3f}..{max(hi):+.3f} mm, not at the"
             f" predicted {-pred_a:+.3f} mm.")
            + f" Low friction ends at {min(lo):+.3f}..{max(lo):+.3f} mm"
            + (f" and overshoots by up to {lo_over_abs:.3f} mm." if lo_over_abs
               > montecarlo.OVERSHOOT_THRESHOLD_MM else " without overshoot.")
            + (" Absolute energies explain the paper's friction bound only if both ends match"
               " it, so the paper's gauge/absolute choice is not settled by its table alone."),
            "",
        ]  # fmt: skip
    lines.append(f"Numbers: [{files}]({files}).")
    return "\n".join(lines)


def mc_numbers(base: Params, g: Gains, sc: Scenario, st: Settings) -> tuple[dict, Any]:
    """``N_MC`` uniform +-``SPREAD`` samples of ``DEFAULT_VARY`` (seed 0) with gains ``g``."""
    n = n_periods(1.0, g.Tc)
    study = montecarlo.run_study(jax.random.key(0), base, g, sc, N_MC, SPREAD, n, st, chunk=256)
    stats = montecarlo.statistics(study)
    rec = {"N": N_MC, "seed": 0, "spread": SPREAD, "varied": list(montecarlo.DEFAULT_VARY),
           "gains": as_dict(g), "params": as_dict(base), **stats}  # fmt: skip
    return rec, study


def mc_markdown(rec: dict, nom: dict | None, label: str, names: tuple[str, str]) -> str:
    """The Monte Carlo part: the recommended gains' statistics (``rec``, montecarlo.json) and the
    other set's counts (``nom``, montecarlo_nominal.json) beside them."""
    sm = rec["metrics"]
    N = rec["N"]

    def count(r):
        over = r["metrics"]["overshoot_mm"]["max"]
        return (
            f"{r['n_overshoot']} of {r['N']} samples overshoot by more than"
            f" {montecarlo.OVERSHOOT_THRESHOLD_MM * 1e3:g} um (max {over:.4g} mm);"
            f" {r['n_not_settled']} end outside the 0.5 mm band"
        )

    lines = [
        f"### Monte Carlo on {label}: {N} samples, uniform +-{rec['spread'] * 100:g} % on"
        f" {', '.join(rec['varied'])} independently",
        "",
        f"The {names[0]} gains:",
        "",
        "| quantity | min | p50 | p99 | max |",
        "| --- | --- | --- | --- | --- |",
        *[
            f"| {m} | {sm[m]['min']:.4g} | {sm[m]['p50']:.4g} | {sm[m]['p99']:.4g}"
            f" | {sm[m]['max']:.4g} |"
            for m in montecarlo.METRICS
        ],
        "",
        f"- {names[0]} gains: {count(rec)}.",
    ]
    if nom is not None:
        frac = nom["n_overshoot"] / nom["N"]
        warn = "**Warning**: " if nom["n_overshoot"] else ""
        lines.append(
            f"- {warn}{names[1]} gains: {count(nom)}; {frac:.1%} of the samples overshoot."
        )
    lines += [
        "",
        "![histograms](montecarlo_hist.png)",
        "",
        "![scatter](montecarlo_scatter.png)",
        "",
        "Files: [montecarlo.json](montecarlo.json)"
        + (", [montecarlo_nominal.json](montecarlo_nominal.json)." if nom is not None else "."),
    ]
    return "\n".join(lines)


def demo_section(out: Path, context: dict) -> str:
    """The paper's section 3 (Figs. 3 to 7 and its results table) on the paper's own plant
    (MODEL.md's values) with the paper's gains, as the paper ran it; the same study on the
    identified plant (``context["params"]``), labelled as such; and a Monte Carlo study of the
    recommended gains (``context["gains"]``) beside the nominal ones
    (``context["nominal_gains"]``) on the plant they were tuned on. Markdown; figures and JSON
    go to ``out``."""
    start = time.perf_counter()
    paper_plant = Params()
    sc = context.get("scenario", PAPER_SCENARIO)
    st = Settings()
    g = PAPER_GAINS
    nums = study3_numbers(paper_plant, g, sc, st)
    _sweep_figures(out, nums["_res"], paper_plant, sc)
    plots.response_figure(
        out / "fig7_corners.png",
        nums["_corners"],
        targets={"zd": sc.zd, "p1d": sc.p1d, "p2d": sc.p2d},
        title="corner cases: friction and supply +-20 %",
    )
    io.write_json(out / "section3_paper_plant.json", _public(nums))
    parts = [
        study3_markdown(
            nums,
            "## Fluctuations of friction and supply (the paper's section 3, Figs. 3 to 7),"
            " on the paper's plant",
            "section3_paper_plant.json",
        )
    ]
    identified = context.get("params")
    base = identified if identified is not None else paper_plant
    if identified is not None:
        nums_id = study3_numbers(identified, g, sc, st)
        io.write_json(out / "section3_identified_plant.json", _public(nums_id))
        parts.append(
            study3_markdown(
                nums_id,
                "### The same study on the identified plant (not the paper's: its F_c, F_s, B_v,"
                " tau_v, C_d are the identification's; the paper's gains and set points)",
                "section3_identified_plant.json",
                full=False,
            )
        )
    g_rec = context.get("gains", PAPER_GAINS)
    g_nom = context.get("nominal_gains")
    rec, study = mc_numbers(base, g_rec, sc, st)
    nom = mc_numbers(base, g_nom, sc, st)[0] if g_nom is not None else None
    histogram_figure(out / "montecarlo_hist.png", study, title=f"{N_MC} samples, uniform +-20 %")
    scatter_figure(out / "montecarlo_scatter.png", study, base, title="+-20 % on Fc Fs Bv ps")
    io.write_json(out / "montecarlo.json", rec)
    if nom is not None:
        io.write_json(out / "montecarlo_nominal.json", nom)
    which = context.get("recommended", "tuned") if "gains" in context else "paper's"
    names = (f"recommended ({which})" if "gains" in context else "paper's", "nominal")
    label = "the identified plant" if identified is not None else "the paper's plant"
    parts.append(mc_markdown(rec, nom, label, names))
    parts.append(
        f"This section took {time.perf_counter() - start:.0f} s on {study.n_devices} device(s),"
        " mostly compilation; throughput: `python -m bench.montecarlo_bench`."
    )
    return "\n\n".join(parts)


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

    def body(carry, _):
        y, c = carry
        (u1, u2), c = ctrl.step(c, y.x.z, y.x.p1, y.x.p2)  # absolute pressures fed as measured
        return (plant.period(y, u1, u2, g.Tc, p, st), c), y.x.z

    (y, _), z = jax.lax.scan(body, (y0, ctrl.init()), length=n)
    return {
        "final_error_mm": (y.x.z - sc.zd) * 1e3,
        "overshoot_mm": jnp.maximum(jnp.max(jnp.append(z, y.x.z)) - sc.zd, 0.0) * 1e3,
        "final_p1_error_MPa": (plant.gauge(y.x.p1) - sc.p1d) * 1e-6,
        "final_p2_error_MPa": (plant.gauge(y.x.p2) - sc.p2d) * 1e-6,
    }
