"""JAX against SciPy and CasADi on the same model, the same machine, in one run (issue 7).

    .venv/bin/python -m bench.compare [--quick]     # writes bench/results.json, bench/RESULTS.md

The contenders, each what a Python user would otherwise write:

- **JAX**: this project's rollout (:func:`pneuleg_jax.closed_loop`, default :class:`Settings`:
  exact stick-slip, one ETDRK4 step per 1 ms period), ``jit``; batches through
  :func:`pneuleg_jax.montecarlo.run_values` (``vmap``, sharded over two CPU devices); gradients by
  ``jax.grad`` (reverse) and ``jax.jacfwd`` (forward).
- **SciPy**: ``tests/reference.py``, the independent NumPy right-hand side integrated by
  ``solve_ivp`` (LSODA) with the stick-slip handled by terminal events, period by period. Its
  tolerance is calibrated in the run: the loosest of ``rtol = atol_scale = 1e-3 .. 1e-8`` whose
  final position is within 0.005 mm of the fine reference AND whose largest position error over
  the trajectory is no larger than JAX's (equal accuracy). Batches are a Python loop, timed on a
  subset and scaled; gradients by central finite differences.
- **CasADi**: the smoothed plant of :mod:`tune.smooth` (tanh friction, stop springs, classical
  RK4, two steps per period; the model's own equations, the same source JAX evaluates, via
  :mod:`pneuleg_jax.xp`) as an SX function
  of one controller period, ``mapaccum`` over the periods, ``map`` with two threads over a batch,
  CasADi's AD for the gradient; each in CasADi's virtual machine and code-generated (C, gcc -O2,
  loaded with ``casadi.external``). Its accuracy is that of the smoothed fixed-step model.

The fine reference is ``tests/reference.py`` with Radau at ``rtol = atol_scale = 1e-10``. The
gradient is of a trajectory loss (:func:`loss_np`) with respect to the identification parameters
``Fs Fc Bv tau_v Cd``, against a fixed target trajectory (the fine reference at perturbed values).

Each (contender, task) runs in its own subprocess of this one (one process tree), which reports
its peak resident memory (``ru_maxrss``) and the resident memory once its imports and inputs were
ready. Times are medians of repeated runs after compilation; compile times are reported apart.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
RESULTS_JSON = HERE / "results.json"
RESULTS_MD = HERE / "RESULTS.md"

THETA = ("Fs", "Fc", "Bv", "tau_v", "Cd")
"""The identification parameters the gradient is taken with respect to (and the batch varies)."""
TARGET_FACTORS = (1.1, 0.9, 1.15, 0.9, 1.05)
"""The target trajectory of the loss: the fine reference at the nominal values times these."""
SPREAD = 0.2
"""Batch: each of THETA uniform within +-20 % of its nominal value (numpy seed 0)."""
N_PERIODS = 1000  # 1 s of the paper's 1 ms controller periods
SMOOTH_N_SUB = 2
"""RK4 steps a period of the CasADi contender's smoothed plant (``tune.smooth.Smoothing``'s
defaults otherwise): the rows measured so far; the cross-check runs the exact model's
``Settings.n_sub``."""
SCALE_Z = 1e-3  # [m] position error scale of the loss
SCALE_P = 1e4  # [Pa] pressure error scale of the loss
FINE = {"method": "Radau", "rtol": 1e-10, "atol_scale": 1e-10}
FINAL_TOL = 5e-6  # [m] the 0.005 mm on the final position
TOL_LADDER = (1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8)
CASADI_THREADS = 2
JAX_DEVICES_BATCH = 2
FD_STEP = 1e-4  # relative step of the central differences


# ---------------------------------------------------------------------------------------------
# Shared inputs


def _reference():
    """``tests/reference.py`` (the NumPy/SciPy implementation), imported from its place."""
    tests = str(ROOT / "tests")
    if tests not in sys.path:
        sys.path.insert(0, tests)
    import reference

    return reference


def theta_nominal() -> np.ndarray:
    ref = _reference()
    return np.array([ref.DEFAULT_PARAMS[k] for k in THETA])


def batch_thetas(n: int) -> np.ndarray:
    """``(n, 5)`` parameter sets of the batch, the same for every contender."""
    xi = np.random.default_rng(0).uniform(-1.0, 1.0, size=(n, len(THETA)))
    return theta_nominal() * (1.0 + SPREAD * xi)


def loss_np(z, p1, p2, target) -> float:
    """The trajectory loss: the mean over the N+1 period samples of
    ``((z - z*) / 1 mm)^2 + ((p1 - p1*)^2 + (p2 - p2*)^2) / (10 kPa)^2`` (gauge pressures)."""
    ez = (np.asarray(z) - target["z"]) / SCALE_Z
    e1 = (np.asarray(p1) - target["p1"]) / SCALE_P
    e2 = (np.asarray(p2) - target["p2"]) / SCALE_P
    return float(np.mean(ez * ez + e1 * e1 + e2 * e2))


def scipy_rollout(theta, tol: dict) -> dict:
    """One 1 s closed loop of the paper's scenario by the SciPy reference."""
    ref = _reference()
    params = {**ref.DEFAULT_PARAMS, **dict(zip(THETA, map(float, theta), strict=True))}
    return ref.closed_loop_reference(
        params, ref.PAPER_GAINS, ref.PAPER_SCENARIO, N_PERIODS * ref.PAPER_GAINS["Tc"], **tol
    )


def _median_time(f, repeats: int) -> tuple[float, list[float]]:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        f()
        times.append(time.perf_counter() - start)
    return statistics.median(times), times


def _rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _load(data: Path, name: str) -> dict:
    with np.load(data / f"{name}.npz") as f:
        return {k: f[k] for k in f.files}


# ---------------------------------------------------------------------------------------------
# JAX


def _jax_setup():
    import jax

    jax.config.update("jax_enable_x64", True)
    import pneuleg_jax as pj

    return jax, pj


def _jax_params(pj, theta):
    return pj.Params()._replace(**dict(zip(THETA, theta, strict=True)))


def jax_smoothed_final(pj, th):
    """The CasADi contender's model in JAX: :mod:`tune.smooth`'s period (the same source CasADi
    evaluates) scanned over the periods; ``(z, p1, p2)`` at the end (gauge)."""
    import jax
    import jax.numpy as jnp

    from pneuleg_jax.constants import P_ATM
    from tune import smooth
    from tune.objective import Weights

    G, SC, sm = pj.PAPER_GAINS, pj.PAPER_SCENARIO, smooth.Smoothing(n_sub=SMOOTH_N_SUB)
    p = _jax_params(pj, th)
    carry0 = tuple(jnp.asarray(v, dtype=float) for v in smooth.initial_carry(p, G, SC))

    def body(c, _):
        new, _ = smooth.period(c, (0.0, 0.0, 0.0, 0.0), p, G, SC, sm, Weights())
        return new, None

    c, _ = jax.lax.scan(body, carry0, None, length=N_PERIODS)
    return jnp.stack([c[0], c[2] - P_ATM, c[3] - P_ATM])


def hlo_profile(compiled) -> dict:
    """Operation counts of a compiled XLA executable: instructions in the body of each ``while``
    loop (one controller period of the scan: each non-trivial instruction is a separately
    dispatched kernel on XLA:CPU) and the cost analysis (flops, transcendentals)."""
    text = compiled.as_text()
    comps: dict[str, list[str]] = {}
    name = None
    for line in text.splitlines():
        s = line.strip()
        if s.endswith("{") and ("(" in s) and not s.startswith("ROOT"):
            name = s.split()[0] if not s.startswith("ENTRY") else s.split()[1]
            name = name.lstrip("%")
            comps[name] = []
        elif s == "}":
            name = None
        elif name is not None and "=" in s:
            comps[name].append(s)
    trivial = ("parameter(", "get-tuple-element(", "tuple(", "constant(", "bitcast(")
    bodies = []
    for lines in comps.values():
        for s in lines:
            if " while(" in s and "body=" in s:
                body = s.split("body=")[1].split(",")[0].split()[0].lstrip("%").rstrip(",")
                ops = comps.get(body, [])
                kernels = [o for o in ops if not any(t in o for t in trivial)]
                bodies.append(
                    {
                        "body": body,
                        "instructions": len(ops),
                        "kernels": len(kernels),
                        "fusions": sum(" fusion(" in o for o in kernels),
                        "custom_calls": sum("custom-call(" in o for o in kernels),
                    }
                )
    ca = compiled.cost_analysis()
    ca = ca[0] if isinstance(ca, list) else ca
    return {
        "while_bodies": bodies,
        "flops": float(ca.get("flops", 0.0)) if ca else None,
        "transcendentals": float(ca.get("transcendentals", 0.0)) if ca else None,
        "hlo_lines": len(text.splitlines()),
    }


def period_cost(jax, pj, st) -> dict:
    """XLA's cost analysis of one controller period (controller step and plant period), one
    trajectory: the compiled rollout's own analysis counts its ``while`` body once."""
    from pneuleg_jax import plant
    from pneuleg_jax.controller import energy_pd
    from pneuleg_jax.flow import flow_law

    G, SC, p = pj.PAPER_GAINS, pj.PAPER_SCENARIO, pj.Params()

    def one_period(y, c, p):
        ctrl = energy_pd(p, G, SC)
        law = flow_law(p, st.flow, st.pr_lam)
        (u1, u2), c = ctrl.step(c, y.x.z, plant.gauge(y.x.p1), plant.gauge(y.x.p2))
        return plant.period(y, u1, u2, G.Tc, p, st, law), c

    y0 = plant.initial_state(SC.z0, SC.p10, SC.p20, 0.0, 0.0, p)
    c0 = energy_pd(p, G, SC).init()
    ca = jax.jit(one_period).lower(y0, c0, p).compile().cost_analysis()
    ca = ca[0] if isinstance(ca, list) else ca
    return {k: float(ca.get(k, 0.0)) for k in ("flops", "transcendentals")}


def worker_jax_single(data: Path, quick: bool) -> dict:
    jax, pj = _jax_setup()
    st = pj.Settings()
    G, SC = pj.PAPER_GAINS, pj.PAPER_SCENARIO
    th = theta_nominal()
    f = jax.jit(lambda th: pj.closed_loop(_jax_params(pj, th), G, SC, N_PERIODS, st))
    rss0 = _rss_mib()
    start = time.perf_counter()
    tr = jax.block_until_ready(f(th))
    compile_s = time.perf_counter() - start
    med, times = _median_time(lambda: jax.block_until_ready(f(th)), 5 if quick else 21)
    prof = hlo_profile(f.lower(th).compile())
    prof["one_period"] = period_cost(jax, pj, st)
    np.savez(data / "jax_single.npz", z=np.asarray(tr.z), p1=np.asarray(tr.p1))
    fs = jax.jit(lambda th: jax_smoothed_final(pj, th))
    start = time.perf_counter()
    jax.block_until_ready(fs(th))
    smooth_compile_s = time.perf_counter() - start
    smooth_med, smooth_times = _median_time(
        lambda: jax.block_until_ready(fs(th)), 5 if quick else 21
    )
    return {
        "time_s": med,
        "times_s": times,
        "compile_s": compile_s,
        "smoothed": {
            "time_s": smooth_med,
            "times_s": smooth_times,
            "compile_s": smooth_compile_s,
            "final": np.asarray(fs(th)).tolist(),
            "profile": hlo_profile(fs.lower(th).compile()),
        },
        "settings": {"flow": st.flow, "n_sub": st.n_sub, "ad": st.ad},
        "profile": prof,
        "rss_ready_MiB": rss0,
        "peak_rss_MiB": _rss_mib(),
    }


def worker_jax_batch(data: Path, quick: bool, n: int) -> dict:
    jax, pj = _jax_setup()
    from pneuleg_jax import montecarlo as mc

    thetas = batch_thetas(n)
    values = {k: thetas[:, i] for i, k in enumerate(THETA)}
    base, G, SC, st = pj.Params(), pj.PAPER_GAINS, pj.PAPER_SCENARIO, pj.Settings()
    rss0 = _rss_mib()
    start = time.perf_counter()
    first = mc.run_values(base, G, SC, values, N_PERIODS, st)
    first_s = time.perf_counter() - start
    walls, cpus = [], []
    for _ in range(2 if quick else 5):
        c0 = time.process_time()
        study = mc.run_values(base, G, SC, values, N_PERIODS, st)
        walls.append(study.wall_s)
        cpus.append(time.process_time() - c0)
    zf = SC.zd + first.summaries["final_error_mm"] * 1e-3
    np.savez(data / "jax_batch.npz", z_final=zf)
    wall = statistics.median(walls)
    smoothed = _jax_smoothed_batch(jax, pj, mc, thetas, quick)
    np.savez(data / "jax_batch_smoothed.npz", z_final=smoothed.pop("z_final"))
    return {
        "smoothed": smoothed,
        "N": n,
        "devices": len(jax.devices()),
        "chunk": first.chunk,
        "time_s": wall,
        "times_s": walls,
        "per_trajectory_s": wall / n,
        "cpu_s_median": statistics.median(cpus),
        "first_call_incl_compile_s": first_s,
        "rss_ready_MiB": rss0,
        "peak_rss_MiB": _rss_mib(),
    }


def _jax_smoothed_batch(jax, pj, mc, thetas: np.ndarray, quick: bool) -> dict:
    """The smoothed model (:func:`jax_smoothed_final`) vmapped over the batch, sharded over the
    devices like :mod:`pneuleg_jax.montecarlo`: same model as CasADi's ``map``."""
    from jax.sharding import NamedSharding
    from jax.sharding import PartitionSpec as PS

    mesh = mc.device_mesh()
    x = jax.device_put(thetas, NamedSharding(mesh, PS("batch")))
    f = jax.jit(jax.vmap(lambda th: jax_smoothed_final(pj, th)))
    start = time.perf_counter()
    out = np.asarray(f(x))
    first_s = time.perf_counter() - start
    med, times = _median_time(lambda: jax.block_until_ready(f(x)), 2 if quick else 5)
    n = thetas.shape[0]
    return {
        "time_s": med,
        "times_s": times,
        "per_trajectory_s": med / n,
        "first_call_incl_compile_s": first_s,
        "z_final": out[:, 0],
    }


def worker_jax_grad(data: Path, quick: bool) -> dict:
    jax, pj = _jax_setup()
    import jax.numpy as jnp

    st = pj.Settings()
    G, SC = pj.PAPER_GAINS, pj.PAPER_SCENARIO
    tgt = {k: jnp.asarray(v) for k, v in _load(data, "target").items()}

    def loss(th):
        tr = pj.closed_loop(_jax_params(pj, th), G, SC, N_PERIODS, st)
        ez = (tr.z - tgt["z"]) / SCALE_Z
        e1 = (tr.p1 - tgt["p1"]) / SCALE_P
        e2 = (tr.p2 - tgt["p2"]) / SCALE_P
        return jnp.mean(ez * ez + e1 * e1 + e2 * e2)

    th = jnp.asarray(theta_nominal())
    fns = {
        "forward": jax.jit(loss),
        "reverse": jax.jit(jax.grad(loss)),
        "forward_mode": jax.jit(jax.jacfwd(loss)),
    }
    rss0 = _rss_mib()
    out: dict = {"rss_ready_MiB": rss0}
    for name, fn in fns.items():
        start = time.perf_counter()
        val = jax.block_until_ready(fn(th))
        compile_s = time.perf_counter() - start
        reps = (3 if quick else 11) if name == "forward" else (3 if quick else 7)
        med, times = _median_time(lambda fn=fn: jax.block_until_ready(fn(th)), reps)
        out[name] = {
            "time_s": med,
            "times_s": times,
            "compile_s": compile_s,
            "value": np.asarray(val).tolist(),
        }
        if name == "reverse":
            out[name]["profile"] = hlo_profile(fn.lower(th).compile())
        out[name]["peak_rss_MiB_after"] = _rss_mib()
    out["peak_rss_MiB"] = _rss_mib()
    return out


# ---------------------------------------------------------------------------------------------
# SciPy


def worker_scipy_single(data: Path, quick: bool, max_dz: float) -> dict:
    fine = _load(data, "fine")
    th = theta_nominal()
    rss0 = _rss_mib()
    ladder = []
    chosen = None
    for tol in TOL_LADDER:
        t = {"method": "LSODA", "rtol": tol, "atol_scale": tol}
        start = time.perf_counter()
        r = scipy_rollout(th, t)
        wall = time.perf_counter() - start
        dz_final = abs(float(r["z"][-1] - fine["z"][-1]))
        dz_max = float(np.max(np.abs(r["z"] - fine["z"])))
        ok = dz_final <= FINAL_TOL and dz_max <= max(max_dz, FINAL_TOL * 1e-3)
        ladder.append(
            {"rtol": tol, "wall_s": wall, "dz_final_m": dz_final, "dz_max_m": dz_max, "ok": ok}
        )
        if ok:
            chosen = t
            break
    if chosen is None:
        chosen = {"method": "LSODA", "rtol": TOL_LADDER[-1], "atol_scale": TOL_LADDER[-1]}
    r = None

    def run():
        nonlocal r
        r = scipy_rollout(th, chosen)

    med, times = _median_time(run, 3 if quick else 7)
    np.savez(data / "scipy_single.npz", z=r["z"], p1=r["p1"])
    (data / "scipy_tol.json").write_text(json.dumps(chosen))
    return {
        "time_s": med,
        "times_s": times,
        "tolerance": chosen,
        "calibration": ladder,
        "n_events": r["n_events"],
        "rss_ready_MiB": rss0,
        "peak_rss_MiB": _rss_mib(),
    }


def worker_scipy_batch(data: Path, quick: bool, n: int, subset: int) -> dict:
    tol = json.loads((data / "scipy_tol.json").read_text())
    thetas = batch_thetas(n)[:subset]
    rss0 = _rss_mib()
    walls, zf = [], []
    for th in thetas:
        start = time.perf_counter()
        r = scipy_rollout(th, tol)
        walls.append(time.perf_counter() - start)
        zf.append(float(r["z"][-1]))
    np.savez(data / "scipy_batch.npz", z_final=np.array(zf))
    per = statistics.median(walls)
    return {
        "N": n,
        "subset": subset,
        "per_trajectory_s": per,
        "times_s": walls,
        "time_s": per * n,
        "scaled": True,
        "tolerance": tol,
        "rss_ready_MiB": rss0,
        "peak_rss_MiB": _rss_mib(),
    }


def worker_scipy_grad(data: Path, quick: bool) -> dict:
    tol = json.loads((data / "scipy_tol.json").read_text())
    tgt = _load(data, "target")
    th0 = theta_nominal()

    def loss(th):
        r = scipy_rollout(th, tol)
        return loss_np(r["z"], r["p1"], r["p2"], tgt)

    def grad():
        g = np.empty(len(THETA))
        for i in range(len(THETA)):
            h = FD_STEP * th0[i]
            e = np.zeros(len(THETA))
            e[i] = h
            g[i] = (loss(th0 + e) - loss(th0 - e)) / (2.0 * h)
        return g

    rss0 = _rss_mib()
    fwd_med, fwd_times = _median_time(lambda: loss(th0), 1 if quick else 3)
    g = None

    def run():
        nonlocal g
        g = grad()

    med, times = _median_time(run, 1 if quick else 3)
    return {
        "forward": {"time_s": fwd_med, "times_s": fwd_times, "value": loss(th0)},
        "fd_central": {
            "time_s": med,
            "times_s": times,
            "value": g.tolist(),
            "rollouts": 2 * len(THETA),
            "step_relative": FD_STEP,
        },
        "tolerance": tol,
        "rss_ready_MiB": rss0,
        "peak_rss_MiB": _rss_mib(),
    }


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


def _grad_rel_err(g, ref) -> float:
    g, ref = np.asarray(g), np.asarray(ref)
    return float(np.max(np.abs(g - ref)) / np.max(np.abs(ref)))


def summarize(r: dict) -> dict:
    """The rows of the table (seconds) and the ratios against JAX."""
    w = r["workers"]
    js, jb, jg = w["jax_single"], w["jax_batch"], w["jax_grad"]
    ss, sb, sg = w["scipy_single"], w["scipy_batch"], w["scipy_grad"]
    cs, cb, cg = w["casadi_single"], w["casadi_batch"], w["casadi_grad"]
    g_ref = jg["reverse"]["value"]
    rows = [
        # (task, contender, median s, compile s, peak MiB, note)
        ("single", "JAX jit", js["time_s"], js["compile_s"], js["peak_rss_MiB"], ""),
        (
            "single",
            "SciPy LSODA + events",
            ss["time_s"],
            None,
            ss["peak_rss_MiB"],
            f"rtol {ss['tolerance']['rtol']:g}",
        ),
        (
            "single",
            "JAX jit, smoothed model",
            js["smoothed"]["time_s"],
            js["smoothed"]["compile_s"],
            None,
            "CasADi's model",
        ),
        (
            "single",
            "CasADi VM mapaccum",
            cs["vm"]["time_s"],
            cs["build_functions_s"],
            cs["peak_rss_MiB"],
            "smoothed",
        ),
        (
            "single",
            "CasADi codegen mapaccum",
            cs["codegen"]["time_s"],
            cs["codegen"]["codegen_s"] + cs["codegen"]["gcc_s"],
            cs["peak_rss_MiB"],
            "smoothed",
        ),
        (
            "batch",
            f"JAX vmap ({jb['devices']} devices)",
            jb["time_s"],
            jb["first_call_incl_compile_s"] - jb["time_s"],
            jb["peak_rss_MiB"],
            f"N {jb['N']}",
        ),
        (
            "batch",
            f"JAX vmap ({jb['devices']} devices), smoothed model",
            jb["smoothed"]["time_s"],
            jb["smoothed"]["first_call_incl_compile_s"] - jb["smoothed"]["time_s"],
            None,
            "CasADi's model",
        ),
        (
            "batch",
            "SciPy loop (scaled)",
            sb["time_s"],
            None,
            sb["peak_rss_MiB"],
            f"{sb['subset']} timed",
        ),
        (
            "batch",
            f"CasADi VM map ({cb['threads']} threads)",
            cb["vm"]["time_s"],
            cb["build_functions_s"],
            cb["peak_rss_MiB"],
            "smoothed",
        ),
        (
            "batch",
            f"CasADi codegen map ({cb['threads']} threads)",
            cb["codegen"]["time_s"],
            cb["codegen"]["codegen_s"] + cb["codegen"]["gcc_s"],
            cb["peak_rss_MiB"],
            "smoothed",
        ),
        (
            "loss",
            "JAX forward loss",
            jg["forward"]["time_s"],
            jg["forward"]["compile_s"],
            None,
            "",
        ),
        ("loss", "SciPy loss", sg["forward"]["time_s"], None, sg["peak_rss_MiB"], ""),
        (
            "loss",
            "CasADi loss, VM",
            cg["forward_vm"]["time_s"],
            cg["build_functions_s"],
            cg["peak_rss_MiB"],
            "smoothed",
        ),
        (
            "loss",
            "CasADi loss, codegen",
            cg["forward_codegen"]["time_s"],
            cg["codegen"]["codegen_s"] + cg["codegen"]["gcc_s"],
            cg["peak_rss_MiB"],
            "smoothed",
        ),
        (
            "gradient",
            "JAX reverse (grad)",
            jg["reverse"]["time_s"],
            jg["reverse"]["compile_s"],
            jg["peak_rss_MiB"],
            "",
        ),
        (
            "gradient",
            "JAX forward (jacfwd)",
            jg["forward_mode"]["time_s"],
            jg["forward_mode"]["compile_s"],
            jg["peak_rss_MiB"],
            f"rel. diff {_grad_rel_err(jg['forward_mode']['value'], g_ref):.1e}",
        ),
        (
            "gradient",
            "SciPy central differences",
            sg["fd_central"]["time_s"],
            None,
            sg["peak_rss_MiB"],
            f"rel. diff {_grad_rel_err(sg['fd_central']['value'], g_ref):.1e}",
        ),
        (
            "gradient",
            "CasADi AD, VM",
            cg["reverse_vm"]["time_s"],
            cg["build_functions_s"],
            cg["peak_rss_MiB"],
            f"rel. diff {_grad_rel_err(cg['reverse_vm']['value'], g_ref):.1e} (smoothed)",
        ),
        (
            "gradient",
            "CasADi AD, codegen",
            cg["reverse_codegen"]["time_s"],
            cg["codegen"]["codegen_s"] + cg["codegen"]["gcc_s"],
            cg["peak_rss_MiB"],
            f"rel. diff {_grad_rel_err(cg['reverse_codegen']['value'], g_ref):.1e} (smoothed)",
        ),
    ]
    jax_time = {
        "single": js["time_s"],
        "batch": jb["time_s"],
        "loss": jg["forward"]["time_s"],
        "gradient": jg["reverse"]["time_s"],
    }
    table = [
        {
            "task": t,
            "contender": c,
            "median_s": m,
            "ratio_vs_jax": m / jax_time[t],
            "compile_s": comp,
            "peak_rss_MiB": mem,
            "note": note,
        }
        for t, c, m, comp, mem, note in rows
    ]
    jax_per = jb["per_trajectory_s"]
    casadi_best = min(cb["vm"]["per_trajectory_s"], cb["codegen"]["per_trajectory_s"])
    casadi_best_single = min(cs["vm"]["time_s"], cs["codegen"]["time_s"])
    goals = {
        "batched_jax_vs_scipy_loop_per_trajectory": {
            "measured": sb["per_trajectory_s"] / jax_per,
            "goal": 500.0,
        },
        "batched_jax_vs_casadi_best_per_trajectory": {
            "measured": min(casadi_best, casadi_best_single) / jax_per,
            "goal": 10.0,
        },
        "reverse_gradient_over_forward_rollout": {
            "measured": jg["reverse"]["time_s"] / jg["forward"]["time_s"],
            "goal": 3.0,
            "lower_is_better": True,
        },
    }
    goals["same_model_batched_jax_smoothed_vs_casadi_best_per_trajectory"] = {
        "measured": min(casadi_best, casadi_best_single) / jb["smoothed"]["per_trajectory_s"],
        "goal": 10.0,
        "note": "not the issue's goal: JAX on CasADi's smoothed model, to separate tool from model",
    }
    for g in goals.values():
        low = g.get("lower_is_better", False)
        g["met"] = g["measured"] <= g["goal"] if low else g["measured"] >= g["goal"]
    return {"table": table, "goals": goals}


def _cpu_hz() -> float:
    """The cores' clock [Hz] from /proc/cpuinfo (2 GHz if unknown)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("cpu MHz"):
                return float(line.split(":")[1]) * 1e6
    except (OSError, ValueError):
        pass
    return 2.0e9


def _fmt_s(x) -> str:
    if x is None:
        return "-"
    if x >= 1.0:
        return f"{x:.2f} s"
    if x >= 1e-3:
        return f"{x * 1e3:.2f} ms"
    return f"{x * 1e6:.0f} us"


def markdown(r: dict) -> str:
    m, s, w = r["machine"], r["summary"], r["workers"]
    v = m["versions"]
    lines = [
        "# JAX against SciPy and CasADi (issue 7)",
        "",
        f"`{r['command']}` on {m['cpu']}, {m['cores']} cores ({m['cores_usable']} usable by the"
        f" run), load average {m['load_average_start'][0]:.2f} at the start and"
        f" {m['load_average_end'][0]:.2f} at the end; XLA_FLAGS `{m['xla_flags'] or '(none)'}`."
        f" Python {v['python']}, jax {v['jax']}, jaxlib {v['jaxlib']}, numpy {v['numpy']},"
        f" scipy {v['scipy']}, casadi {v['casadi']}, {v['gcc']}. Total"
        f" {r['total_wall_s']:.0f} s.",
        "",
        "One 1 s closed-loop rollout of the paper's scenario (1000 controller periods); a batch of"
        f" N = {w['jax_batch']['N']} rollouts with Fs Fc Bv tau_v Cd uniform within +-20 %; the"
        " gradient of a trajectory loss with respect to Fs Fc Bv tau_v Cd. Medians of repeated"
        " runs after compilation; ratio = time / JAX's time for the same task (above 1: JAX is"
        " faster); compile: JAX's first call (tracing and XLA), CasADi VM building its"
        " functions, CasADi codegen generating C and gcc -O2; peak RSS of the contender's own"
        " process (JAX's includes its compilations; '-': in the process of the task's other"
        " JAX row).",
        "",
        "| task | contender | median | ratio vs JAX | compile | peak RSS | note |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for row in s["table"]:
        mem = "-" if row["peak_rss_MiB"] is None else f"{row['peak_rss_MiB']:.0f} MiB"
        lines.append(
            f"| {row['task']} | {row['contender']} | {_fmt_s(row['median_s'])} |"
            f" {row['ratio_vs_jax']:.2f} | {_fmt_s(row['compile_s'])} | {mem} | {row['note']} |"
        )
    a = r["accuracy"]
    lines += [
        "",
        f"Accuracy of the single rollout against the fine reference (SciPy Radau, rtol 1e-10,"
        f" exact events; final z = {r['setup']['fine_final_z_mm']:.6f} mm):",
        "",
        "| contender | final z - reference | max abs z error | max abs p1 error |",
        "| --- | --- | --- | --- |",
    ]
    for name, label in (("jax", "JAX"), ("scipy", "SciPy"), ("casadi", "CasADi (smoothed)")):
        lines.append(
            f"| {label} | {a[name]['final_dz_mm']:.2e} mm | {a[name]['max_abs_dz_mm']:.2e} mm |"
            f" {a[name]['max_abs_dp1_kPa']:.2f} kPa |"
        )
    ba = r["batch_agreement"]
    lines += [
        "",
        f"Batch final positions against JAX's: SciPy subset within"
        f" {ba['scipy_vs_jax_max_dz_final_mm']:.1e} mm, CasADi (smoothed) within"
        f" {ba['casadi_vs_jax_max_dz_final_mm']:.1e} mm; CasADi against JAX on the same smoothed"
        f" model within {ba['casadi_vs_jax_smoothed_max_dz_final_mm']:.1e} mm.",
        "",
        "| goal (issue 7) | measured | goal | met |",
        "| --- | --- | --- | --- |",
    ]
    labels = {
        "batched_jax_vs_scipy_loop_per_trajectory": "batched JAX vs SciPy loop, per trajectory",
        "batched_jax_vs_casadi_best_per_trajectory": "batched JAX vs CasADi's best, per trajectory",
        "reverse_gradient_over_forward_rollout": "reverse gradient / forward rollout",
        "same_model_batched_jax_smoothed_vs_casadi_best_per_trajectory": "(same model)"
        " batched JAX on the smoothed model vs CasADi's best",
    }
    for k, g in s["goals"].items():
        sign = "<=" if g.get("lower_is_better") else ">="
        lines.append(
            f"| {labels[k]} | {g['measured']:.1f}x | {sign} {g['goal']:g}x |"
            f" {'yes' if g['met'] else 'no'} |"
        )
    prof = w["jax_single"]["profile"]
    body = max(prof["while_bodies"], key=lambda b: b["kernels"], default=None)
    if body is not None:
        per_period_us = w["jax_single"]["time_s"] / N_PERIODS * 1e6
        lines += [
            "",
            f"Profile of the JAX rollout: the scan body (one controller period) compiles to"
            f" {body['kernels']} XLA:CPU kernels ({body['fusions']} fusions,"
            f" {body['custom_calls']} custom calls); XLA's cost analysis of one period"
            f" {prof['one_period']['flops']:.0f} flops and"
            f" {prof['one_period']['transcendentals']:.0f} transcendentals;"
            f" {per_period_us:.1f} us per period, i.e."
            f" {per_period_us * 1e3 / max(body['kernels'], 1):.0f} ns per kernel. CasADi's period"
            f" is {w['casadi_single']['period_sx_ops']} SX nodes, run as one straight-line"
            " function.",
        ]
    rprof = w["jax_grad"]["reverse"].get("profile", {})
    rk = [b["kernels"] for b in rprof.get("while_bodies", [])]
    if body is not None and rk:
        g = s["goals"]["reverse_gradient_over_forward_rollout"]["measured"]
        lines += [
            "",
            f"Profile of the JAX reverse gradient: its loops compile to {' + '.join(map(str, rk))}"
            f" kernels per period (the per-period Jacobians on the way forward, their transposes"
            f" on the way back) against {body['kernels']} for the rollout:"
            f" {sum(rk) / body['kernels']:.1f}x the kernels, {g:.1f}x the time.",
        ]
    if body is not None:
        jb, cs = w["jax_batch"], w["casadi_single"]
        flops = prof["one_period"]["flops"]
        gflops = flops * N_PERIODS * jb["N"] / jb["time_s"] / 1e9
        peak = m["cores_usable"] * _cpu_hz() * 32 / 1e9
        sm_ratio = s["goals"]["same_model_batched_jax_smoothed_vs_casadi_best_per_trajectory"]
        lines += [
            "",
            "Why the goals are missed, and what would close them:",
            "",
            f"- Batched JAX runs {flops * N_PERIODS * jb['N'] / 1e9:.1f} Gflop in"
            f" {jb['time_s']:.2f} s ({gflops:.1f} GFLOP/s, {gflops / peak * 100:.0f} % of the"
            f" float64 peak of the {m['cores_usable']} usable core(s) at"
            f" {_cpu_hz() / 1e9:.1f} GHz x 32 flop/cycle). Its {jb['N']}-wide kernels are not"
            f" dispatch-bound ({body['kernels']} kernels per period against"
            f" {jb['time_s'] / N_PERIODS * 1e3:.2f} ms per batch period); this bench does not"
            " split the rest (float64 exp and log, memory traffic between the kernels;"
            " `bench/montecarlo_bench.py` times them). 500x over SciPy's loop would need the"
            " batch several times closer to the peak, or fewer operations per period.",
            f"- CasADi's best runs a cheaper and less accurate model (a fixed-step smoothed"
            f" plant: {cs['period_sx_ops']} SX nodes per period against {flops:.0f} flops"
            f" and {prof['one_period']['transcendentals']:.0f} transcendentals for the exact"
            " events and the exponential integrator) as straight-line scalar C. On the same"
            f" smoothed model batched JAX is {sm_ratio['measured']:.1f}x CasADi's best, so the"
            " model accounts for part of the gap and XLA:CPU's low vector efficiency (above)"
            " for the rest; closing it means the batch nearer the peak (or float32, a GPU).",
            "- The single rollout is dispatch-bound, and the gradient largely: XLA:CPU runs"
            " each kernel of the scan body as a separate call (the kernel counts above). Tried"
            " by hand once, not part of this run: `lax.scan(..., unroll=4)` gave 4x the kernels"
            " per loop body and no speed-up, and jaxlib 0.10.2 ignores"
            " `--xla_cpu_use_thunk_runtime=false`. A period compiled as one function, as"
            " CasADi's code generation does, is what would close it.",
        ]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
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
    res = run(args.quick)
    Path(args.out).write_text(json.dumps(res, indent=2) + "\n")
    md = markdown(res)
    Path(args.md).write_text(md)
    print(md)
    print(f"-> {args.out}, {args.md}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
