"""Benchmark: the whole identification on the bundled logs, wall time after compilation.

Run ``.venv/bin/python -m bench.identify_bench [--starts N] [--repeat K]``. The first run
compiles (and is timed separately); the next ``K`` runs are timed and their median printed. Runs
on the CPU unless ``JAX_PLATFORMS`` says otherwise.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

os.environ.setdefault("JAX_PLATFORMS", "cpu")


def bundled_as_the_console_script() -> tuple[list, list]:
    """JAX set up as the console script sets it (float64, 512-bit vectors where the cores have
    them, one CPU device per core), and the bundled logs read: ``(fitted logs, held-out logs)``."""
    import jax

    from pneuleg.cli import use_every_core, use_wide_vectors

    jax.config.update("jax_enable_x64", True)  # the application edge, as the CLI's main
    use_wide_vectors()  # as the console script
    use_every_core()
    from data.logs import read_log
    from identify.report import bundled_logs

    fit_paths, held_paths = bundled_logs()
    return [read_log(p) for p in fit_paths], [read_log(p) for p in held_paths]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--starts", type=int, default=4)
    parser.add_argument("--repeat", type=int, default=1)
    parser.add_argument("--no-second-opinion", action="store_true")
    args = parser.parse_args(argv)
    logs, held = bundled_as_the_console_script()
    import jax

    from identify.fit import identify
    from pneuleg_jax import Params

    def once():
        start, cpu = time.perf_counter(), time.process_time()
        res = identify(
            logs,
            Params(),
            starts=args.starts,
            heldout=held,
            second_opinion=not args.no_second_opinion,
            stream=None,
        )
        return time.perf_counter() - start, time.process_time() - cpu, res

    first, _, res0 = once()
    timed = [once() for _ in range(args.repeat)]
    walls = [t for t, _, _ in timed]
    cpus = [c for _, c, _ in timed]
    last = (timed[-1][2] if timed else res0).report
    out = {
        "first_run_with_compilation_s": first,
        "wall_after_compilation_s": statistics.median(walls) if walls else None,
        "runs": walls,
        # CPU seconds of the process (all threads) over wall seconds: 2.0 is both cores busy.
        "cores_busy": statistics.median(c / t for c, t in zip(cpus, walls, strict=True))
        if timed
        else None,
        "stages_first_run_s": res0.report["timing_s"],
        "stages_last_run_s": timed[-1][2].report["timing_s"] if timed else None,
        "starts": args.starts,
        "status": last["status"],
        "problems": last["problems"],
        "parameters": {
            n: {"value": q["value"], "ci95": q["ci95"]} for n, q in last["parameters"].items()
        },
        "cost": last["optimizer"]["fit"]["cost"],
        "leak_test": last["adequacy"].get("leak"),
        "heldout_fit": last["heldout_fit"],
        "second_opinion_max_relative_difference": last["second_opinion"].get(
            "max_relative_difference"
        ),
        "cpu_count": os.cpu_count(),
        "backend": jax.default_backend(),
    }
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
