"""Measurement: the whole identification from random starting guesses, on the bundled logs.

Run ``.venv/bin/python -m bench.identify_starts [--runs 10] [--out bench/identify_starts.json]``.

Each run is ``identify.fit.identify`` with every free parameter's start (the ``--params`` a user
would give) drawn uniformly across the middle 70 % of its bound (in the fit's coordinates) and
its own seed for the internal random starts, so nothing is shared between runs. Reports each
run's optimum and the spread (max - min over the median) of every parameter. About 1 min per
run on this 2-core CPU.
"""

from __future__ import annotations

import argparse
import json
import os
import time

os.environ.setdefault("JAX_PLATFORMS", "cpu")


def main(argv: list[str] | None = None) -> int:
    import jax

    from pneuleg.cli import use_every_core

    jax.config.update("jax_enable_x64", True)  # the application edge, as the CLI's main
    use_every_core()  # as the console script
    import numpy as np

    from data.logs import read_log
    from identify import core
    from identify.fit import identify
    from identify.report import bundled_logs
    from pneuleg_jax import Params

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=10)
    parser.add_argument("--seed", type=int, default=123, help="seed of the starting guesses")
    parser.add_argument("--out", default="bench/identify_starts.json")
    args = parser.parse_args(argv)
    fit_paths, held_paths = bundled_logs()
    logs = [read_log(p) for p in fit_paths]
    free = core.DEFAULT_FREE
    rng = np.random.default_rng(args.seed)
    runs = []
    for k in range(1, args.runs + 1):
        guess = core.values_of(core.random_w(rng, len(free)), free)
        start = time.perf_counter()
        res = identify(logs, Params()._replace(**guess), seed=k, stream=None)
        run = {
            "guess": guess,
            "seed": k,
            "values": {n: p["value"] for n, p in res.report["parameters"].items()},
            "cost": res.report["optimizer"]["fit"]["cost"],
            "leak_fit": res.report["optimizer"].get("leak_fit", {}).get("kept"),
            "ok": res.ok,
            "problems": res.problems,
            "wall_s": time.perf_counter() - start,
        }
        runs.append(run)
        print(json.dumps({"run": k, **run}), flush=True)
    vals = np.array([[r["values"][n] for n in free] for r in runs])
    spread = (vals.max(axis=0) - vals.min(axis=0)) / np.median(vals, axis=0)
    out = {
        "runs": runs,
        "relative_spread": dict(zip(free, spread.tolist(), strict=True)),
        "n_ok": sum(r["ok"] for r in runs),
        "cost_range": [min(r["cost"] for r in runs), max(r["cost"] for r in runs)],
        "cpu_count": os.cpu_count(),
    }
    with open(args.out, "w") as fh:
        json.dump(out, fh, indent=2)
    print(json.dumps({k: out[k] for k in ("relative_spread", "n_ok", "cost_range")}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
