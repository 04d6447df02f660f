"""The CasADi contender's workers: the smoothed loop as SX functions, one rollout, a batch,
the gradient (virtual machine and code-generated)."""

from __future__ import annotations

import os
import subprocess
import time
from pathlib import Path

import numpy as np

from bench.compare.shared import (
    CASADI_THREADS,
    N_PERIODS,
    SCALE_P,
    SCALE_Z,
    SMOOTH_N_SUB,
    THETA,
    _load,
    _median_time,
    _rss_mib,
    batch_thetas,
    theta_nominal,
)

# ---------------------------------------------------------------------------------------------
# CasADi


def casadi_functions(n_periods: int = N_PERIODS, target: dict | None = None) -> dict:
    """The smoothed closed loop as CasADi functions of ``theta`` (THETA, shape (5,)):

    - ``period(carry[8], theta[5]) -> carry'``: one controller period (SX, from
      :func:`tune.smooth.period`, the JAX shim's source evaluated on CasADi symbols);
    - ``rollout(theta) -> X [8 x n]`` (``mapaccum`` of it; states at the period ends);
    - ``final(theta) -> (z, p1, p2)`` at the end (gauge pressures);
    - ``loss_grad(theta) -> (loss, d loss / d theta)`` (CasADi AD) if ``target`` is given.
    """
    import casadi as ca

    import pneuleg_jax as pj
    from pneuleg_jax.constants import P_ATM
    from pneuleg_jax.xp import casadi_namespace
    from tune import smooth
    from tune.objective import Weights

    xp = casadi_namespace()
    G, SC = pj.PAPER_GAINS, pj.PAPER_SCENARIO
    sm = smooth.Smoothing(n_sub=SMOOTH_N_SUB)
    th = ca.SX.sym("theta", len(THETA))
    p = pj.Params()._replace(**{k: th[i] for i, k in enumerate(THETA)})
    carry = ca.SX.sym("carry", 8)
    new, _ = smooth.period([carry[i] for i in range(8)], [0.0] * 4, p, G, SC, sm, Weights(), xp)
    period = ca.Function("period", [carry, th], [ca.vertcat(*new)])
    init = ca.Function("init", [th], [ca.vertcat(*smooth.initial_carry(p, G, SC))])
    roll = period.mapaccum("roll", n_periods)

    TH = ca.MX.sym("theta", len(THETA))
    c0 = init(TH)
    X = roll(c0, ca.repmat(TH, 1, n_periods))
    out = {
        "period": period,
        "rollout": ca.Function("rollout", [TH], [X]),
        "final": ca.Function(
            "final", [TH], [ca.vertcat(X[0, -1], X[2, -1] - P_ATM, X[3, -1] - P_ATM)]
        ),
        "smoothing": sm._asdict(),
    }
    if target is not None:
        rows = ca.horzcat(c0, X)  # 8 x (n+1): the samples at t_n, n = 0..N
        ez = (rows[0, :] - ca.DM(target["z"]).T) / SCALE_Z
        e1 = (rows[2, :] - P_ATM - ca.DM(target["p1"]).T) / SCALE_P
        e2 = (rows[3, :] - P_ATM - ca.DM(target["p2"]).T) / SCALE_P
        L = (ca.sumsqr(ez) + ca.sumsqr(e1) + ca.sumsqr(e2)) / (n_periods + 1)
        out["loss"] = ca.Function("loss", [TH], [L])
        out["loss_grad"] = ca.Function("loss_grad", [TH], [L, ca.gradient(L, TH)])
    return out


def casadi_compile(functions: list, directory: Path, name: str) -> tuple[dict, float, float]:
    """C code of ``functions`` (CasADi's code generator), compiled with gcc -O2 into a shared
    library; returns the loaded ``casadi.external`` functions and the codegen and gcc times."""
    import casadi as ca

    start = time.perf_counter()
    cg = ca.CodeGenerator(f"{name}.c")
    for f in functions:
        cg.add(f)
    cg.generate(str(directory) + os.sep)
    codegen_s = time.perf_counter() - start
    src, lib = directory / f"{name}.c", directory / f"{name}.so"
    start = time.perf_counter()
    subprocess.run(
        ["gcc", "-O2", "-fPIC", "-shared", str(src), "-o", str(lib), "-lm"],
        check=True,
        capture_output=True,
    )
    gcc_s = time.perf_counter() - start
    ext = {f.name(): ca.external(f.name(), str(lib)) for f in functions}
    return ext, codegen_s, gcc_s


def _casadi_traj(X, c0) -> dict:
    from pneuleg_jax.constants import P_ATM

    rows = np.hstack([np.asarray(c0).reshape(8, 1), np.asarray(X)])
    return {"z": rows[0], "p1": rows[2] - P_ATM}


def worker_casadi_single(data: Path, quick: bool) -> dict:
    import casadi as ca

    import pneuleg_jax as pj
    from tune import smooth

    th = theta_nominal()
    start = time.perf_counter()
    fns = casadi_functions()
    build_s = time.perf_counter() - start
    R = fns["rollout"]
    rss0 = _rss_mib()
    reps = 3 if quick else 11
    vm_med, vm_times = _median_time(lambda: R(th), reps)
    ext, codegen_s, gcc_s = casadi_compile([R], data, "pl_rollout")
    Rc = ext["rollout"]
    cg_med, cg_times = _median_time(lambda: Rc(th), reps)
    X_vm, X_cg = np.asarray(R(th)), np.asarray(Rc(th))
    c0 = smooth.initial_carry(pj.Params(), pj.PAPER_GAINS, pj.PAPER_SCENARIO)
    tr = _casadi_traj(X_cg, c0)
    np.savez(data / "casadi_single.npz", **tr)
    return {
        "vm": {"time_s": vm_med, "times_s": vm_times},
        "codegen": {
            "time_s": cg_med,
            "times_s": cg_times,
            "codegen_s": codegen_s,
            "gcc_s": gcc_s,
            "c_bytes": (data / "pl_rollout.c").stat().st_size,
        },
        "build_functions_s": build_s,
        "vm_codegen_max_abs_diff": float(np.max(np.abs(X_vm - X_cg))),
        "period_sx_ops": int(fns["period"].n_nodes()),
        "smoothing": fns["smoothing"],
        "casadi": ca.__version__,
        "rss_ready_MiB": rss0,
        "peak_rss_MiB": _rss_mib(),
    }


def worker_casadi_batch(data: Path, quick: bool, n: int) -> dict:
    thetas = batch_thetas(n).T  # (5, n)
    start = time.perf_counter()
    fns = casadi_functions()
    build_s = time.perf_counter() - start
    F = fns["final"]
    ext, codegen_s, gcc_s = casadi_compile([F], data, "pl_final")
    rss0 = _rss_mib()
    out: dict = {"N": n, "threads": CASADI_THREADS, "build_functions_s": build_s}
    for name, f in (("vm", F), ("codegen", ext["final"])):
        Fm = f.map(n, "thread", CASADI_THREADS)
        res = None

        def run(Fm=Fm):
            nonlocal res
            res = np.asarray(Fm(thetas))

        med, times = _median_time(run, 1 if (quick or name == "vm") else 3)
        out[name] = {"time_s": med, "times_s": times, "per_trajectory_s": med / n}
        np.savez(data / f"casadi_batch_{name}.npz", z_final=res[0])
    out["codegen"].update({"codegen_s": codegen_s, "gcc_s": gcc_s})
    out["rss_ready_MiB"] = rss0
    out["peak_rss_MiB"] = _rss_mib()
    return out


def worker_casadi_grad(data: Path, quick: bool) -> dict:
    tgt = _load(data, "target")
    th = theta_nominal()
    start = time.perf_counter()
    fns = casadi_functions(target=tgt)
    build_s = time.perf_counter() - start
    rss0 = _rss_mib()
    out: dict = {"rss_ready_MiB": rss0, "build_functions_s": build_s}
    reps = 3 if quick else 7
    ext, codegen_s, gcc_s = casadi_compile([fns["loss"], fns["loss_grad"]], data, "pl_grad")
    for name, f in (
        ("forward_vm", fns["loss"]),
        ("reverse_vm", fns["loss_grad"]),
        ("forward_codegen", ext["loss"]),
        ("reverse_codegen", ext["loss_grad"]),
    ):
        start = time.perf_counter()
        res = f(th)
        first_s = time.perf_counter() - start
        med, times = _median_time(lambda f=f: f(th), reps)
        value = float(res) if name.startswith("forward") else np.asarray(res[1]).ravel().tolist()
        out[name] = {"time_s": med, "times_s": times, "first_call_s": first_s, "value": value}
    out["codegen"] = {"codegen_s": codegen_s, "gcc_s": gcc_s}
    out["peak_rss_MiB"] = _rss_mib()
    return out
