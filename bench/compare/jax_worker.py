"""The JAX contender's workers: one rollout, a batch, the gradient."""

from __future__ import annotations

import statistics
import time
from pathlib import Path

import numpy as np

from bench.compare.shared import (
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
    trajectory: the compiled rollout's own analysis counts its ``while`` body once. The period
    is the closed loop's (:func:`pneuleg_jax.loop.run`'s body): the clamped rig's reading, the
    energy-PD's step, the rig's period."""
    from pneuleg_jax import plant
    from pneuleg_jax.controller import energy_pd

    G, SC, p = pj.PAPER_GAINS, pj.PAPER_SCENARIO, pj.Params()

    def one_period(y, c, p):
        rig = plant.clamped_rig(y, G.Tc, p, st)
        u, c = energy_pd(p, G, SC).step(c, *rig.observe(y))
        return rig.period(y, *u), c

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
