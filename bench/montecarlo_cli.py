"""Monte Carlo throughput through the command itself, as a user runs it.

    .venv/bin/python -m bench.montecarlo_cli [--sizes 4096,36864] [--rounds 3]
        [--dtypes float64,float32] [--xla-flags FLAGS] [--chunk N]

Runs ``pneuleg montecarlo --samples N --spread 0.2 --worst 0 --dtype D`` (the console script:
its default devices, chunk and vector width unless ``--xla-flags``/``--chunk`` say otherwise)
for two sample counts N1 < N2, ``--rounds`` times, the dtypes alternating. The rate of a round
is ``(N2 - N1) / (t2 - t1)`` on ``montecarlo.json``'s ``wall_s_including_compile``, so start-up
and compilation cancel; the median over rounds is reported. Prints a table and writes
``bench/montecarlo_cli_results.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "montecarlo_cli_results.json"
PNEULEG = Path(sys.executable).with_name("pneuleg")


def _wall(n: int, dtype: str, out: Path, env: dict, chunk: int | None) -> tuple[float, int]:
    cmd = [str(PNEULEG), "montecarlo", "--samples", str(n), "--spread", "0.2", "--worst", "0"]
    cmd += ["--dtype", dtype, "--out", str(out)] + (
        [] if chunk is None else ["--chunk", str(chunk)]
    )
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({proc.returncode}):\n{proc.stderr[-2000:]}")
    res = json.loads((out / "montecarlo.json").read_text())
    shutil.rmtree(out)
    return float(res["wall_s_including_compile"]), int(res["chunk"])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="4096,36864", help="N1,N2 (4096,36864)")
    ap.add_argument("--rounds", type=int, default=3, help="rounds (3)")
    ap.add_argument("--dtypes", default="float64,float32", help="dtypes (float64,float32)")
    ap.add_argument("--xla-flags", default=None, help="XLA_FLAGS for the command (default: as is)")
    ap.add_argument("--chunk", type=int, default=None, help="--chunk (default: the command's)")
    ap.add_argument("--out", default=str(RESULTS), help="results JSON")
    args = ap.parse_args(argv)
    n1, n2 = (int(x) for x in args.sizes.split(","))
    dtypes = args.dtypes.split(",")
    env = dict(os.environ)
    if args.xla_flags is not None:
        env["XLA_FLAGS"] = args.xla_flags
    walls: dict[str, list[dict]] = {d: [] for d in dtypes}
    chunks: dict[str, int] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.rounds):
            for d in dtypes:
                t = {}
                for n in (n1, n2):
                    t[n], chunks[d] = _wall(n, d, Path(tmp) / f"{r}-{d}-{n}", env, args.chunk)
                rate = (n2 - n1) / max(t[n2] - t[n1], 1e-9)
                walls[d].append({"wall_s": {str(n): t[n] for n in t}, "rollouts_per_s": rate})
                print(f"round {r + 1} {d}: {rate:.0f} rollouts/s", file=sys.stderr)
    medians = {d: statistics.median(w["rollouts_per_s"] for w in walls[d]) for d in dtypes}
    print(
        "| dtype | chunk | "
        + " | ".join(f"round {i + 1}" for i in range(args.rounds))
        + " | median |"
    )
    print("| --- " * (args.rounds + 3) + "|")
    for d in dtypes:
        cells = " | ".join(f"{w['rollouts_per_s']:.0f}" for w in walls[d])
        print(f"| {d} | {chunks[d]} | {cells} | {medians[d]:.0f} |")
    result = {
        "command": "python -m bench.montecarlo_cli " + " ".join(argv or sys.argv[1:]),
        "xla_flags": env.get("XLA_FLAGS", ""),
        "N1": n1,
        "N2": n2,
        "chunks": chunks,
        "rounds": walls,
        "median_rollouts_per_s": medians,
        "load_average_end": os.getloadavg(),
    }
    Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    print(f"-> {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
