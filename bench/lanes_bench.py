"""Batched rollouts/s of the Monte Carlo engine's two rollouts, in one process, interleaved.

``"vmap"``: :func:`pneuleg_jax.montecarlo._one` vmapped (every lane pays for both event segments
of each substep: under vmap the substep's ``lax.cond`` is a select). ``"lanes"``: the
:func:`pneuleg_jax.loop.run_lanes` engine (one integration pass per lane at a time, lanes apart
in time, each device its own loop). Both on the paper's 1 s scenario (1000 periods) at +-20 %
(``Fc Fs Bv ps``, uniform), ``--n`` samples per batch, sharded over every device; the summaries
of both compared sample for sample.

Then :func:`pneuleg_jax.montecarlo.run_values` (the engine's whole path) at two sizes
(``--engine N1,N2``), in the same process, interleaved, by increment; and ``pneuleg montecarlo``
itself at two sizes for each engine (``--cli N1,N2``), in
subprocesses alternating engines, the rate taken as the increment ``(N2 - N1) / (t2 - t1)`` so
start-up and compilation cancel.

    .venv/bin/python -m bench.lanes_bench [--n 1024] [--repeats 5] [--cli 1024,9216]

The machine is shared: the load average is recorded with the figures; only the same-process
interleaved ratio is meaningful beside another session's benchmark.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

RESULTS = Path(__file__).with_name("lanes_results.json")
ENGINES = ("vmap", "lanes")


def _cli_run(engine: str, n: int, repeat: int) -> float:
    """Wall time [s] of ``pneuleg montecarlo --samples n`` with ``ENGINE = engine``."""
    with tempfile.TemporaryDirectory() as tmp:
        args = ["montecarlo", "--samples", str(n), "--spread", "0.2", "--seed", str(max(repeat, 0))]
        args += ["--out", str(Path(tmp) / "mc")]
        code = (
            "import sys; from pneuleg_jax import montecarlo as mc; "
            f"mc.ENGINE = {engine!r}; from pneuleg import cli; sys.argv[1:] = {args!r}; "
            "sys.exit(cli.entry())"
        )
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-c", code], check=True, capture_output=True)
        return time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="lanes vs vmap engine, batched rollouts/s")
    ap.add_argument("--n", type=int, default=1024, help="samples per batch (1024)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--cli", default="1024,9216", help="two sample counts for the CLI ('' skips)")
    ap.add_argument("--cli-repeats", type=int, default=2)
    ap.add_argument("--engine", default="1024,5120", help="two sizes for run_values ('' skips)")
    ap.add_argument("--engine-repeats", type=int, default=2)
    ap.add_argument("--out", default=str(RESULTS))
    args = ap.parse_args(argv)

    from pneuleg.cli import use_every_core

    use_every_core()
    import jax

    jax.config.update("jax_enable_x64", True)
    import numpy as np
    from jax.sharding import NamedSharding
    from jax.sharding import PartitionSpec as P

    from pneuleg_jax import PAPER_GAINS, PAPER_SCENARIO, Params, Settings
    from pneuleg_jax import montecarlo as mc

    base, g, sc, st = Params(), PAPER_GAINS, PAPER_SCENARIO, Settings()
    n_periods = 1000
    mesh = mc.device_mesh()
    values = mc.sample_values(jax.random.key(0), base, args.n, 0.2)
    batch = NamedSharding(mesh, P("batch"))
    dev = {k: jax.device_put(v, batch) for k, v in values.items()}
    fns = {e: mc._batched(mesh, n_periods, st, engine=e) for e in ENGINES}

    def timed(e: str) -> float:
        t0 = time.perf_counter()
        jax.block_until_ready(fns[e](base, g, sc, dev))
        return time.perf_counter() - t0

    compile_s = {e: timed(e) for e in ENGINES}
    res = {e: {m: np.asarray(v) for m, v in fns[e](base, g, sc, dev).items()} for e in ENGINES}
    same = {m: bool(np.array_equal(res["lanes"][m], res["vmap"][m])) for m in mc.METRICS}
    times: dict[str, list[float]] = {e: [] for e in ENGINES}
    for _ in range(args.repeats):
        for e in ENGINES:
            times[e].append(timed(e))
    med = {e: statistics.median(v) for e, v in times.items()}
    rate = {e: args.n / v for e, v in med.items()}
    out: dict = {
        "what": "Monte Carlo engine rollouts/s: vmap (both event segments per lane) vs lanes "
        "(one pass per lane at a time, loop.run_lanes); bench/lanes_bench.py, one process, "
        "interleaved, medians; the machine is shared with other sessions (load average below)",
        "scenario": "paper, 1000 periods (1 s), Fc Fs Bv ps +-20 % uniform, float64",
        "N": args.n,
        "devices": int(mesh.devices.size),
        "repeats": args.repeats,
        "median_s": med,
        "rollouts_per_s": rate,
        "speedup": rate["lanes"] / rate["vmap"],
        "first_call_s": compile_s,
        "summaries_bit_identical": same,
        "times_s": times,
        "load_average_after_in_process": os.getloadavg(),
    }
    print(json.dumps({k: out[k] for k in ("rollouts_per_s", "speedup", "summaries_bit_identical")}))

    if args.engine:  # the engine's whole path (chunks, dispatch, fetch), by increment
        m1, m2 = (int(s) for s in args.engine.split(","))
        big = mc.sample_values(jax.random.key(1), base, m2, 0.2)
        sizes = {m1: {k: v[:m1] for k, v in big.items()}, m2: big}
        t_run: dict[str, dict[int, list[float]]] = {e: {m1: [], m2: []} for e in ENGINES}
        for _ in range(args.engine_repeats):
            for m, vals in sizes.items():
                for e in ENGINES:
                    mc.ENGINE = e
                    t0 = time.perf_counter()
                    mc.run_values(base, g, sc, vals, n_periods, st, mesh=mesh)
                    t_run[e][m].append(time.perf_counter() - t0)
        eng = {
            e: {
                "wall_s": t_run[e],
                "increment_rollouts_per_s": (m2 - m1)
                / (statistics.median(t_run[e][m2]) - statistics.median(t_run[e][m1])),
            }
            for e in ENGINES
        }
        out["run_values"] = {
            "what": f"montecarlo.run_values at {m1} and {m2} samples (default chunk), one "
            "process, interleaved, medians, by increment",
            **eng,
            "speedup": eng["lanes"]["increment_rollouts_per_s"]
            / eng["vmap"]["increment_rollouts_per_s"],
            "load_average_after": os.getloadavg(),
        }
        print(json.dumps({e: eng[e]["increment_rollouts_per_s"] for e in ENGINES}))

    if args.cli:
        n1, n2 = (int(s) for s in args.cli.split(","))
        wall: dict[str, dict[int, list[float]]] = {e: {n1: [], n2: []} for e in ENGINES}
        for e in ENGINES:  # fill the persistent compilation cache: every timed run hits it
            _cli_run(e, n1, -1)
        for r in range(args.cli_repeats):
            for n in (n1, n2):
                for e in ENGINES:
                    wall[e][n].append(_cli_run(e, n, r))
        cli = {}
        for e in ENGINES:
            t1, t2 = statistics.median(wall[e][n1]), statistics.median(wall[e][n2])
            cli[e] = {"wall_s": wall[e], "increment_rollouts_per_s": (n2 - n1) / (t2 - t1)}
        out["cli"] = {
            "command": f"pneuleg montecarlo --samples {n1} / {n2} --spread 0.2 (default chunk, "
            "compilation cache warmed by one untimed run per engine), by increment",
            "repeats": args.cli_repeats,
            **cli,
            "speedup": cli["lanes"]["increment_rollouts_per_s"]
            / cli["vmap"]["increment_rollouts_per_s"],
            "load_average_after": os.getloadavg(),
        }
        print(json.dumps({e: cli[e]["increment_rollouts_per_s"] for e in ENGINES}))
    elif Path(args.out).exists() and "cli" in (prev := json.loads(Path(args.out).read_text())):
        out["cli"] = {**prev["cli"], "from_an_earlier_run": True}
    Path(args.out).write_text(json.dumps(out, indent=2) + "\n")
    print(f"-> {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
