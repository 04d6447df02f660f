"""Monte Carlo throughput: rollouts per second of the paper's scenario by chunk size, device
count and float type, and the float32 path's accuracy cost.

    .venv/bin/python -m bench.montecarlo_bench [--chunks 64,256,1024,4096,8192] [--devices 1,2]
        [--f32-chunks 1024,4096] [--widths 256,512] [--repeats 3] [--accuracy 2048]

Each case (devices, dtype, chunk, vector width) runs in a fresh subprocess (the CPU device count
and XLA's ``--xla_cpu_prefer_vector_width`` must be set before JAX starts; 512 is what the
``pneuleg`` console script asks for on cores with AVX-512, ``pneuleg.runtime.use_wide_vectors``,
256 XLA's own choice on x86), which compiles once on one chunk and then times studies of two sample
counts N1 < N2 (each a whole number of chunks; 1 s, default settings, uniform +-20 % on Fc Fs Bv
ps), interleaved, ``--repeats`` times each. The rate is the increment ``(N2 - N1) / (t2 - t1)``
of the medians, so start-up, compilation and the first dispatch cancel. The parent also
estimates the machine's limit: the operations of one plant period from XLA's cost analysis
against the cores' peak double-precision rate; and, with ``--accuracy N``, runs N samples in
float64 and float32 and records how far the section-3 metrics move. Prints a table and writes
``bench/montecarlo_results.json``. The machine is shared: figures are noisy (medians, same
process for the two sample counts, load average recorded).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

from bench import machine_limit

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
RESULTS = HERE / "montecarlo_results.json"


def _sizes(chunk: int) -> tuple[int, int]:
    """Two sample counts, whole numbers of chunks: about 1024 and 1024 + 4096."""
    n1 = chunk * max(1, -(-1024 // chunk))
    return n1, n1 + chunk * max(1, -(-4096 // chunk))


def _worker(chunk: int, repeats: int, dtype: str, what_if: bool = False) -> dict:
    import jax
    import numpy as np

    jax.config.update("jax_enable_x64", True)
    from pneuleg_jax import PAPER_GAINS, PAPER_SCENARIO, Params, Settings
    from pneuleg_jax import montecarlo as mc

    base, g, sc, st = Params(), PAPER_GAINS, PAPER_SCENARIO, Settings()
    n_periods = round(1.0 / g.Tc)
    n1, n2 = _sizes(chunk)
    values = mc.sample_values(jax.random.key(0), base, n2, 0.2)
    deviation = None
    if what_if:  # the same samples before and after the patch: how far the results move
        check = {k: v[:64] for k, v in values.items()}
        ref = mc.run_values(base, g, sc, check, n_periods, st, chunk=64).summaries
        machine_limit.install_fast_pow()
        jax.clear_caches()
        mc._COMPILED.clear()
        new = mc.run_values(base, g, sc, check, n_periods, st, chunk=64).summaries
        deviation = {
            m: float(np.max(np.abs(new[m] - ref[m])))
            for m in ("final_error_mm", "overshoot_mm", "final_p1_error_MPa", "final_p2_error_MPa")
        }

    def study(n: int):
        part = {k: v[:n] for k, v in values.items()}
        return mc.run_values(base, g, sc, part, n_periods, st, chunk=chunk, dtype=dtype)

    t0 = time.perf_counter()
    first = study(min(chunk, n1))
    compile_s = time.perf_counter() - t0
    rss_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    walls: dict[int, list[float]] = {n1: [], n2: []}
    cpus: dict[int, list[float]] = {n1: [], n2: []}
    for _ in range(repeats):
        for n in (n1, n2):
            c0 = time.process_time()
            walls[n].append(study(n).wall_s)
            cpus[n].append(time.process_time() - c0)
    rss_after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    w1, w2 = statistics.median(walls[n1]), statistics.median(walls[n2])
    c1, c2 = statistics.median(cpus[n1]), statistics.median(cpus[n2])
    return {
        "devices": len(jax.devices()),
        "dtype": dtype,
        "chunk": first.chunk,
        "N1": n1,
        "N2": n2,
        "repeats": repeats,
        "walls_s": {str(k): v for k, v in walls.items()},
        "median_wall_s": {str(n1): w1, str(n2): w2},
        "rollouts_per_s": (n2 - n1) / max(w2 - w1, 1e-9),
        "rollouts_per_s_whole_N2": n2 / w2,
        # load-independent proxy on a shared machine: rollouts per second of CPU time used
        "rollouts_per_cpu_s": (n2 - n1) / max(c2 - c1, 1e-9),
        "first_chunk_s_including_compile": compile_s,
        "peak_rss_MiB_after_compile": rss_before / 1024,
        "peak_rss_MiB": rss_after / 1024,
        "what_if_fast_pow": what_if,
        "what_if_max_abs_deviation": deviation,
    }


def _interleaved(cases: list[tuple[str, int]], repeats: int, n1: int, n2: int) -> dict:
    """In one process (the device count fixed), every ``(dtype, chunk)`` case compiled first,
    then timed round-robin, ``repeats`` rounds of N1 and N2 each: the cases see the same load,
    so their ratios hold on a shared machine even where the absolute rates do not."""
    import jax

    jax.config.update("jax_enable_x64", True)
    from pneuleg_jax import PAPER_GAINS, PAPER_SCENARIO, Params, Settings
    from pneuleg_jax import montecarlo as mc

    base, g, sc, st = Params(), PAPER_GAINS, PAPER_SCENARIO, Settings()
    values = mc.sample_values(jax.random.key(0), base, n2, 0.2)

    def study(n: int, dtype: str, chunk: int) -> float:
        part = {k: v[:n] for k, v in values.items()}
        return mc.run_values(base, g, sc, part, 1000, st, chunk=chunk, dtype=dtype).wall_s

    compile_s = {f"{d}/{c}": study(c, d, c) for d, c in cases}
    walls: dict[str, dict[int, list[float]]] = {f"{d}/{c}": {n1: [], n2: []} for d, c in cases}
    for _ in range(repeats):
        for d, c in cases:
            for n in (n1, n2):
                walls[f"{d}/{c}"][n].append(study(n, d, c))
    rates = {
        k: (n2 - n1) / max(statistics.median(w[n2]) - statistics.median(w[n1]), 1e-9)
        for k, w in walls.items()
    }
    return {
        "devices": len(jax.devices()),
        "N1": n1,
        "N2": n2,
        "repeats": repeats,
        "rollouts_per_s": rates,
        "first_chunk_s_including_compile": compile_s,
        "walls_s": {k: {str(n): v for n, v in w.items()} for k, w in walls.items()},
    }


def _run_interleaved(devices: int, cases: str, repeats: int, n1: int, n2: int) -> dict:
    env = dict(os.environ, JAX_NUM_CPU_DEVICES=str(devices), JAX_PLATFORMS="cpu")
    cmd = [sys.executable, "-m", "bench.montecarlo_bench", "--interleave", cases]
    cmd += ["--repeats", str(repeats), "--sizes", f"{n1},{n2}"]
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"interleaved worker devices={devices} failed:\n{proc.stderr}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def interleaved_main(args) -> int:
    """``--interleaved``: per device count, one process timing every case round-robin."""
    n1, n2 = (int(x) for x in args.sizes.split(","))
    out = {"cases": args.interleaved, "by_devices": {}, "load_average_start": os.getloadavg()}
    for d in (int(x) for x in args.devices.split(",")):
        res = _run_interleaved(d, args.interleaved, args.repeats, n1, n2)
        out["by_devices"][str(d)] = res
        for k, r in res["rollouts_per_s"].items():
            print(f"devices {d} {k}: {r:.0f} rollouts/s (N {n1} -> {n2})", file=sys.stderr)
    out["load_average_end"] = os.getloadavg()
    out["command"] = "python -m bench.montecarlo_bench " + " ".join(sys.argv[1:])
    results = json.loads(Path(args.out).read_text()) if Path(args.out).exists() else {}
    results["interleaved"] = out
    Path(args.out).write_text(json.dumps(results, indent=2) + "\n")
    print(json.dumps(out["by_devices"], indent=1))
    return 0


def _run_case(
    chunk: int, devices: int, repeats: int, dtype: str, width: int, what_if: bool = False
) -> dict:
    env = dict(os.environ)
    env["JAX_NUM_CPU_DEVICES"] = str(devices)
    env["JAX_PLATFORMS"] = "cpu"
    flags = " ".join(f for f in env.get("XLA_FLAGS", "").split() if "prefer_vector_width" not in f)
    env["XLA_FLAGS"] = f"{flags} --xla_cpu_prefer_vector_width={width}".strip()
    cmd = [sys.executable, "-m", "bench.montecarlo_bench", "--worker", str(chunk)]
    cmd += ["--repeats", str(repeats), "--dtype", dtype] + (["--what-if"] if what_if else [])
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"worker chunk={chunk} devices={devices} failed:\n{proc.stderr}")
    return dict(json.loads(proc.stdout.strip().splitlines()[-1]), vector_width=width)


METRICS_3 = ("final_error_mm", "final_p1_error_MPa", "final_p2_error_MPa", "overshoot_mm")


def float32_accuracy(n: int, chunk: int = 1024) -> dict:
    """The same ``n`` samples (uniform +-20 % on Fc Fs Bv ps, seed 0, 1 s) in float64 and
    float32 (this process, x64 enabled): the section-3 metrics' largest differences, the
    overshoot fraction in each, and the samples whose overshoot verdict differs."""
    import jax
    import numpy as np

    jax.config.update("jax_enable_x64", True)
    from pneuleg_jax import PAPER_GAINS, PAPER_SCENARIO, Params, Settings
    from pneuleg_jax import montecarlo as mc

    values = mc.sample_values(jax.random.key(0), Params(), n, 0.2)
    args = (Params(), PAPER_GAINS, PAPER_SCENARIO, values, 1000, Settings())
    r = {dt: mc.run_values(*args, chunk=chunk, dtype=dt).summaries for dt in ("float64", "float32")}
    a, b = r["float64"], r["float32"]
    over_a = a["overshoot_mm"] > mc.OVERSHOOT_THRESHOLD_MM
    over_b = b["overshoot_mm"] > mc.OVERSHOOT_THRESHOLD_MM
    rel = {m: np.abs(a[m] - b[m]) for m in METRICS_3}
    return {
        "N": n,
        "max_abs_difference": {m: float(np.max(v)) for m, v in rel.items()},
        "p99_abs_difference": {m: float(np.percentile(v, 99)) for m, v in rel.items()},
        "max_abs_final_error_mm": {"float64": float(np.max(np.abs(a["final_error_mm"]))),
                                   "float32": float(np.max(np.abs(b["final_error_mm"])))},
        "overshoot_fraction": {"float64": float(np.mean(over_a)),
                               "float32": float(np.mean(over_b))},
        "overshoot_verdicts_differing": int(np.sum(over_a != over_b)),
        "non_finite": {"float64": int(np.sum(~np.isfinite(a["final_error_mm"]))),
                       "float32": int(np.sum(~np.isfinite(b["final_error_mm"])))},
    }  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--worker", type=int, metavar="CHUNK", help=argparse.SUPPRESS)
    ap.add_argument("--dtype", default="float64", help=argparse.SUPPRESS)
    ap.add_argument("--chunks", default="64,256,1024,4096,8192", help="float64 chunk sizes")
    ap.add_argument("--f32-chunks", default="1024,4096", help="float32 chunk sizes (max devices)")
    ap.add_argument("--devices", default="1,2", help="CPU device counts (1,2)")
    ap.add_argument(
        "--widths", default="512", help="XLA:CPU preferred vector widths in bits (512; 256,512)"
    )
    ap.add_argument("--repeats", type=int, default=3, help="timed repeats per sample count (3)")
    ap.add_argument("--accuracy", type=int, default=2048, metavar="N", help="float32 check (0: no)")
    ap.add_argument("--out", default=str(RESULTS), help="results JSON")
    ap.add_argument(
        "--what-if",
        action="store_true",
        help="also time chunk 1024 with a vectorised pow in the chamber temperature",
    )
    ap.add_argument("--interleave", help=argparse.SUPPRESS)
    ap.add_argument(
        "--interleaved",
        metavar="CASES",
        help="instead: time dtype/chunk cases (e.g. float64/1024,float32/1024) round-robin in one"
        " process per device count, adding 'interleaved' to the results JSON",
    )
    ap.add_argument("--sizes", default="4096,8192", help="N1,N2 for --interleaved (4096,8192)")
    args = ap.parse_args(argv)
    if args.interleave is not None:
        n1, n2 = (int(x) for x in args.sizes.split(","))
        cases = [(c.split("/")[0], int(c.split("/")[1])) for c in args.interleave.split(",")]
        print(json.dumps(_interleaved(cases, args.repeats, n1, n2)))
        return 0
    if args.interleaved is not None:
        return interleaved_main(args)
    if args.worker is not None:
        print(json.dumps(_worker(args.worker, args.repeats, args.dtype, args.what_if)))
        return 0

    chunks = [int(c) for c in args.chunks.split(",") if c]
    f32_chunks = [int(c) for c in args.f32_chunks.split(",") if c]
    devices = [int(d) for d in args.devices.split(",")]
    widths = [int(w) for w in args.widths.split(",")]
    plan = [(d, "float64", c, w) for w in widths for c in chunks for d in devices]
    plan += [(max(devices), "float32", c, w) for w in widths for c in f32_chunks]
    plan += [(max(devices), "float64", 1024, widths[-1], True)] if args.what_if else []  # type: ignore[list-item]
    cases = []
    for d, dtype, c, w, *what in plan:
        res = _run_case(c, d, args.repeats, dtype, w, bool(what))
        cases.append(res)
        print(
            f"devices {d} {dtype} chunk {res['chunk']:5d} width {w}:"
            f" {res['rollouts_per_s']:7.0f} rollouts/s"
            f" (N {res['N1']} -> {res['N2']}), peak RSS {res['peak_rss_MiB']:.0f} MiB",
            file=sys.stderr,
        )
    est = machine_limit.cost_estimate()
    est["ns_per_element"] = machine_limit.elementwise_costs()
    accuracy = float32_accuracy(args.accuracy) if args.accuracy else None
    load = os.getloadavg()

    pr = est["per_rollout_1s"]
    peak = est["peak_flops_f64"]
    for c in cases:
        c["fraction_of_f64_peak"] = c["rollouts_per_s"] * pr["flops"] / peak
    print()
    print(
        "| devices | dtype | chunk | vector width | N1 -> N2 | rollouts/s (increment)"
        " | rollouts/s (N2 whole) | per CPU-s | fraction of f64 peak"
        " | first chunk incl. compile [s] | peak RSS [MiB] |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for c in cases:
        tag = " (what-if fast pow)" if c["what_if_fast_pow"] else ""
        print(
            f"| {c['devices']} | {c['dtype']}{tag} | {c['chunk']} | {c['vector_width']} |"
            f" {c['N1']} -> {c['N2']} |"
            f" {c['rollouts_per_s']:.0f} | {c['rollouts_per_s_whole_N2']:.0f} |"
            f" {c['rollouts_per_cpu_s']:.0f} | {c['fraction_of_f64_peak'] * 100:.1f} % |"
            f" {c['first_chunk_s_including_compile']:.1f} | {c['peak_rss_MiB']:.0f} |"
        )
    plain = [c for c in cases if not c["what_if_fast_pow"]]
    best = {}
    for dtype in ("float64", "float32"):
        rows = [c for c in plain if c["dtype"] == dtype]
        if rows:
            b = max(rows, key=lambda c: c["rollouts_per_s"])
            best[dtype] = {k: b[k] for k in ("devices", "chunk", "vector_width", "rollouts_per_s")}
            best[dtype]["fraction_of_f64_peak"] = b["fraction_of_f64_peak"]
    if "float64" in best and "float32" in best:
        best["float32_over_float64"] = (
            best["float32"]["rollouts_per_s"] / best["float64"]["rollouts_per_s"]
        )
    print(f"best: {json.dumps(best)}")
    print(
        f"\ncost analysis: {est['per_period']['flops']:.0f} flops +"
        f" {est['per_period']['transcendentals']:.0f} transcendentals per plant period"
        f" ({est['rhs_evaluations_per_period_equivalent']:.1f} rhs evaluations' worth);"
        f" {pr['flops'] / 1e6:.2f} Mflop per 1 s rollout; peak {peak / 1e9:.0f} GFLOP/s f64"
        f" ({est['cores']} cores x {est['cpu_hz'] / 1e9:.2f} GHz"
        f" x {machine_limit.FLOP_PER_CYCLE_F64}): limit"
        f" {est['limit_rollouts_per_s_flops_only']:.0f} rollouts/s counting flops only"
    )
    if accuracy is not None:
        print(f"float32 accuracy: {json.dumps(accuracy)}")
    print(f"load average during the run {load[0]:.1f} on {est['cores']} cores (shared machine)")
    result = {
        "cases": cases,
        "best": best,
        "float32_accuracy": accuracy,
        "estimate": est,
        "load_average": load,
        "python": platform.python_version(),
        "command": "python -m bench.montecarlo_bench " + " ".join(argv or sys.argv[1:]),
    }
    import jax

    result["jax"] = jax.__version__
    Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    print(f"-> {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
