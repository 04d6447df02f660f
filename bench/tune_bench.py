"""Tuning wall times: nominal (target < 60 s) and robust N = 64, spread 0.2 (target < 5 min).

Run from the repository root:

    .venv/bin/python -m bench.tune_bench [--robust 64] [--t-final 0.4] [--skip-robust]
                                         [--crosscheck] [--out FILE]

writes ``bench/tune_results.json`` (or ``--out``).

Each case is one ``pneuleg tune`` run in a fresh process (start-up and compilation included, as
a user meets it); the figures are wall-clock seconds and depend on the machine's load: rerun on
a quiet one.
The robust case runs twice on one fresh persistent compilation cache: ``robust_cold`` (every
program compiled) and ``robust_warm`` (compiled programs read back), so both figures are
reported. The nominal cases run without a cache (cold). ``--crosscheck`` adds the nominal
shared-gain tune with the CasADi/IPOPT cross-check (about 2 min more).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("JAX_PLATFORMS", "cpu")

RESULTS = Path(__file__).resolve().with_name("tune_results.json")


def _case(args: list[str]) -> dict:
    """One ``pneuleg tune`` in a fresh process (so a warm run gets only what the persistent
    cache holds, nothing kept in this process's memory)."""
    with tempfile.TemporaryDirectory() as out:
        start = time.perf_counter()
        proc = subprocess.run(
            [sys.executable, "-m", "pneuleg.cli", *args, "--out", out],
            stderr=subprocess.PIPE,
            text=True,
        )
        wall = time.perf_counter() - start
        status = proc.returncode
        path = os.path.join(out, "tuning.json")
        rep = json.loads(open(path).read()) if status == 0 else {}
    if status != 0:
        sys.stderr.write(proc.stderr[-2000:])
    res = {"args": args, "status": status, "wall_s": wall}
    if rep:
        res["tuning_wall_s"] = rep["tuning_wall_s"]
        res["tuned_objective"] = rep["tuned"]["objective"]
        res["paper_objective"] = rep["paper_gains"]["objective"]
        if "robust" in rep:
            keys = ("tuned_on_samples", "tuned_on_fresh", "bound", "versus_bound")
            res["robust"] = {k: rep["robust"][k] for k in keys}
        if "crosscheck" in rep:
            xc = rep["crosscheck"]
            res["crosscheck"] = {
                "relative_difference": xc["relative_difference"],
                "agree": xc["agree_within_1pct_objective_5pct_gains"],
                "ipopt_status": xc["ipopt"]["status"],
                "ipopt_wall_s": xc["ipopt"]["wall_s"],
                "optax_wall_s": xc["optax"]["wall_s"],
            }
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robust", type=int, default=64)
    ap.add_argument("--t-final", default="0.4")
    ap.add_argument("--skip-robust", action="store_true")
    ap.add_argument("--crosscheck", action="store_true")
    ap.add_argument("--out", default=str(RESULTS))
    a = ap.parse_args(argv)
    nocache = ["--cache-dir", ""]
    cases = {
        "nominal": ["tune", "--no-casadi", "--t-final", a.t_final, *nocache],
        "nominal_shared": ["tune", "--shared", "--no-casadi", "--t-final", a.t_final, *nocache],
    }
    cache = tempfile.mkdtemp(prefix="pneuleg_tune_cache_")
    if not a.skip_robust:
        robust = [
            "tune", "--no-casadi", "--t-final", a.t_final, "--robust", str(a.robust),
            "--spread", "0.2", "--shared", "--cache-dir", cache,
        ]  # fmt: skip
        cases["robust_cold"] = robust
        cases["robust_warm"] = robust
    if a.crosscheck:
        cases["nominal_shared_crosscheck"] = ["tune", "--shared", "--t-final", a.t_final, *nocache]
    results = {}
    for name, args in cases.items():
        results[name] = _case(args)
        sys.stderr.write(
            f"{name}: {results[name]['wall_s']:.1f} s (status {results[name]['status']})\n"
        )
    shutil.rmtree(cache, ignore_errors=True)
    results["cpu_count"] = os.cpu_count()
    results["cpu_affinity"] = sorted(os.sched_getaffinity(0))  # taskset -c 1: [1], one core
    results["xla_flags"] = os.environ.get("XLA_FLAGS", "")
    results["load_average"] = os.getloadavg()
    with open(a.out, "w") as fh:
        json.dump(results, fh, indent=2)
    print(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
