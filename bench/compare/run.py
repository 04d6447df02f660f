"""The parent process: the fine reference, one subprocess per (contender, task), the results;
and the command line (``python -m bench.compare``)."""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import bench.compare as package
from bench.compare.casadi_worker import (
    worker_casadi_batch,
    worker_casadi_grad,
    worker_casadi_single,
)
from bench.compare.jax_worker import worker_jax_batch, worker_jax_grad, worker_jax_single
from bench.compare.report import markdown, summarize
from bench.compare.scipy_worker import (
    worker_scipy_batch,
    worker_scipy_grad,
    worker_scipy_single,
)
from bench.compare.shared import (
    FINAL_TOL,
    FINE,
    JAX_DEVICES_BATCH,
    N_PERIODS,
    RESULTS_JSON,
    RESULTS_MD,
    ROOT,
    SPREAD,
    TARGET_FACTORS,
    THETA,
    _load,
    scipy_rollout,
    theta_nominal,
)
from pneuleg.runtime import use_wide_vectors

# ---------------------------------------------------------------------------------------------
# The parent: fine reference, workers, tables


def _worker_env(jax_devices: int | None = None) -> dict:
    env = dict(os.environ)
    env["JAX_PLATFORMS"] = "cpu"
    if jax_devices is not None:
        flags = env.get("XLA_FLAGS", "")
        env["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={jax_devices}".strip()
    return env


def _run_worker(name: str, data: Path, quick: bool, extra: list[str], devices=None) -> dict:
    cmd = [sys.executable, "-m", "bench.compare", "--worker", name, "--data", str(data)]
    cmd += (["--quick"] if quick else []) + extra
    start = time.perf_counter()
    proc = subprocess.run(
        cmd, cwd=ROOT, env=_worker_env(devices), capture_output=True, text=True, check=False
    )
    if proc.returncode != 0:
        raise RuntimeError(f"worker {name} failed:\n{proc.stderr[-4000:]}")
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    res["worker_wall_s"] = time.perf_counter() - start
    print(f"  {name}: done in {res['worker_wall_s']:.1f} s", file=sys.stderr, flush=True)
    return res


def machine() -> dict:
    cpu = platform.processor() or "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        affinity = len(os.sched_getaffinity(0))
    except AttributeError:
        affinity = os.cpu_count()
    versions = {"python": platform.python_version(), "numpy": np.__version__}
    for mod in ("jax", "jaxlib", "scipy", "casadi"):
        try:
            versions[mod] = __import__(mod).__version__
        except ImportError:
            versions[mod] = None
    try:
        gcc = subprocess.run(["gcc", "--version"], capture_output=True, text=True, check=False)
        versions["gcc"] = gcc.stdout.splitlines()[0] if gcc.stdout else None
    except OSError:
        versions["gcc"] = None
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "cores_usable": affinity,
        "load_average_start": os.getloadavg(),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "versions": versions,
    }


def _accuracy(data: Path, name: str, fine: dict) -> dict:
    tr = _load(data, name)
    return {
        "final_z_mm": float(tr["z"][-1] * 1e3),
        "final_dz_mm": float((tr["z"][-1] - fine["z"][-1]) * 1e3),
        "max_abs_dz_mm": float(np.max(np.abs(tr["z"] - fine["z"])) * 1e3),
        "max_abs_dp1_kPa": float(np.max(np.abs(tr["p1"] - fine["p1"])) * 1e-3),
    }


def run(quick: bool) -> dict:
    t_start = time.perf_counter()
    n_batch = 64 if quick else 1024
    subset = 2 if quick else 8
    info = machine()
    data = Path(tempfile.mkdtemp(prefix="pneuleg_bench_"))
    try:
        print("fine reference (Radau, rtol 1e-10) and the loss target ...", file=sys.stderr)
        start = time.perf_counter()
        fine = scipy_rollout(theta_nominal(), FINE)
        fine_s = time.perf_counter() - start
        target = scipy_rollout(theta_nominal() * np.array(TARGET_FACTORS), FINE)
        np.savez(data / "fine.npz", z=fine["z"], p1=fine["p1"], p2=fine["p2"])
        np.savez(data / "target.npz", z=target["z"], p1=target["p1"], p2=target["p2"])
        fine = {"z": fine["z"], "p1": fine["p1"], "p2": fine["p2"]}

        w: dict = {}
        w["jax_single"] = _run_worker("jax_single", data, quick, [])
        acc = {"jax": _accuracy(data, "jax_single", fine)}
        max_dz = acc["jax"]["max_abs_dz_mm"] * 1e-3
        w["scipy_single"] = _run_worker("scipy_single", data, quick, ["--max-dz", repr(max_dz)])
        acc["scipy"] = _accuracy(data, "scipy_single", fine)
        w["casadi_single"] = _run_worker("casadi_single", data, quick, [])
        acc["casadi"] = _accuracy(data, "casadi_single", fine)
        nb = ["--n-batch", str(n_batch)]
        w["jax_batch"] = _run_worker("jax_batch", data, quick, nb, devices=JAX_DEVICES_BATCH)
        w["scipy_batch"] = _run_worker("scipy_batch", data, quick, nb + ["--subset", str(subset)])
        w["casadi_batch"] = _run_worker("casadi_batch", data, quick, nb)
        w["jax_grad"] = _run_worker("jax_grad", data, quick, [])
        w["scipy_grad"] = _run_worker("scipy_grad", data, quick, [])
        w["casadi_grad"] = _run_worker("casadi_grad", data, quick, [])

        zj = _load(data, "jax_batch")["z_final"]
        batch_agree = {
            "scipy_vs_jax_max_dz_final_mm": float(
                np.max(np.abs(_load(data, "scipy_batch")["z_final"] - zj[:subset])) * 1e3
            ),
            "casadi_vs_jax_max_dz_final_mm": float(
                np.max(np.abs(_load(data, "casadi_batch_codegen")["z_final"] - zj)) * 1e3
            ),
            "casadi_vs_jax_smoothed_max_dz_final_mm": float(
                np.max(
                    np.abs(
                        _load(data, "casadi_batch_codegen")["z_final"]
                        - _load(data, "jax_batch_smoothed")["z_final"]
                    )
                )
                * 1e3
            ),
        }
    finally:
        shutil.rmtree(data, ignore_errors=True)
    info["load_average_end"] = os.getloadavg()
    res = {
        "quick": quick,
        "command": "python -m bench.compare" + (" --quick" if quick else ""),
        "machine": info,
        "setup": {
            "n_periods": N_PERIODS,
            "theta": list(THETA),
            "theta_nominal": theta_nominal().tolist(),
            "target_factors": list(TARGET_FACTORS),
            "batch_spread": SPREAD,
            "fine_reference": FINE,
            "fine_reference_s": fine_s,
            "fine_final_z_mm": float(fine["z"][-1] * 1e3),
        },
        "workers": w,
        "accuracy": acc,
        "batch_agreement": batch_agree,
        "total_wall_s": time.perf_counter() - t_start,
    }
    res["summary"] = summarize(res)
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(package.__doc__ or "").splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small batch, few repeats (development)")
    ap.add_argument("--out", default=str(RESULTS_JSON), help="results JSON")
    ap.add_argument("--md", default=str(RESULTS_MD), help="Markdown table")
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    ap.add_argument("--data", help=argparse.SUPPRESS)
    ap.add_argument("--max-dz", type=float, default=FINAL_TOL, help=argparse.SUPPRESS)
    ap.add_argument("--n-batch", type=int, default=1024, help=argparse.SUPPRESS)
    ap.add_argument("--subset", type=int, default=8, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        data, q = Path(args.data), args.quick
        workers = {
            "jax_single": lambda: worker_jax_single(data, q),
            "jax_batch": lambda: worker_jax_batch(data, q, args.n_batch),
            "jax_grad": lambda: worker_jax_grad(data, q),
            "scipy_single": lambda: worker_scipy_single(data, q, args.max_dz),
            "scipy_batch": lambda: worker_scipy_batch(data, q, args.n_batch, args.subset),
            "scipy_grad": lambda: worker_scipy_grad(data, q),
            "casadi_single": lambda: worker_casadi_single(data, q),
            "casadi_batch": lambda: worker_casadi_batch(data, q, args.n_batch),
            "casadi_grad": lambda: worker_casadi_grad(data, q),
        }
        print(json.dumps(workers[args.worker]()))
        return 0
    # JAX's workers get the vector width the console script chooses (512-bit code on AVX-512
    # cores unless XLA_FLAGS names one), so its rows time the code a user's command runs.
    use_wide_vectors()
    res = run(args.quick)
    Path(args.out).write_text(json.dumps(res, indent=2) + "\n")
    md = markdown(res)
    Path(args.md).write_text(md)
    print(md)
    print(f"-> {args.out}, {args.md}", file=sys.stderr)
    return 0
