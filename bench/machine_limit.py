"""The machine's limit for the plant's rollouts: XLA's operation counts against the cores' peak.

:func:`cost_estimate` counts the operations of one plant period (XLA's cost analysis) and what
the cores' peak double-precision rate makes of them; :func:`elementwise_costs` times single
elementwise operations, which shows which of them XLA:CPU vectorises; :func:`fast_log` and
:func:`install_fast_pow` are the what-if of a vectorised ``log``. Used by
``python -m bench.montecarlo_bench`` and ``python -m bench.compare``'s report.
"""

from __future__ import annotations

import os
import time
from pathlib import Path


def flop_per_cycle_f64(cpuinfo: str | None = None) -> int:
    """Peak double-precision flops per core and cycle of this machine's cores, from
    /proc/cpuinfo (an estimate, for the peak figures only): two FMA units x the vector width
    in doubles x 2. Intel with AVX-512: 32; AMD family 25 (Zen 3 and 4: Zen 4's AVX-512 runs
    on 256-bit units): 16; a later AMD with AVX-512 (Zen 5): 32; AVX2 and FMA: 16; else 8.
    The project's machine was a Xeon (32) until 2026-12-21, an EPYC of family 25 (16) until
    2026-12-24, an EPYC of family 26 (Zen 5, 32) since."""
    if cpuinfo is None:
        try:
            cpuinfo = Path("/proc/cpuinfo").read_text()
        except OSError:
            cpuinfo = ""
    first = cpuinfo.split("\n\n", 1)[0]
    fields = dict(
        (k.strip(), v.strip()) for k, _, v in (line.partition(":") for line in first.splitlines())
    )
    flags = set(fields.get("flags", "").split())
    amd = fields.get("vendor_id") == "AuthenticAMD"
    family = int(fields.get("cpu family", "0") or 0)
    if "avx512f" in flags and not (amd and family <= 25):
        return 32
    if {"avx2", "fma"} <= flags or "avx512f" in flags:
        return 16
    return 8


FLOP_PER_CYCLE_F64 = flop_per_cycle_f64()
# A vectorised exp/log/pow/sqrt/divide costs far more than one flop; XLA counts them apart as
# "transcendentals". This weight (flop-equivalents each, typical of polynomial SIMD kernels) is
# a rough figure for the second estimate, stated as such.
TRANSCENDENTAL_FLOPS = 20


def fast_log(x):
    """``log(x)`` for positive normal float64 ``x`` from ``frexp`` and the atanh series (11
    terms, relative error ~5e-16), written in elementwise operations XLA vectorises; XLA's CPU
    ``log`` and ``pow`` in float64 are scalar library calls."""
    import jax.numpy as jnp
    import numpy as np

    m, e = jnp.frexp(x)  # x = m 2^e, m in [0.5, 1)
    low = m < np.sqrt(0.5)
    m = jnp.where(low, 2.0 * m, m)  # m in [sqrt(1/2), sqrt(2)): |s| <= 0.172
    e = jnp.where(low, e - 1, e)
    s = (m - 1.0) / (m + 1.0)
    s2 = s * s
    poly = jnp.full_like(s, 1.0 / 23.0)
    for k in range(21, 0, -2):
        poly = poly * s2 + 1.0 / k
    return e * np.log(2.0) + 2.0 * s * poly


def install_fast_pow() -> None:
    """What-if: ``chamber.sqrt_temperature`` with ``exp(c * fast_log(ratio))`` in place of
    ``ratio ** c`` (the plant's only float64 ``pow``, twice per right-hand side). A benchmark
    experiment, not the library's code."""
    import jax.numpy as jnp

    from pneuleg_jax import chamber
    from pneuleg_jax.constants import P_ATM

    def sqrt_temperature(p_i, p):
        ratio = jnp.maximum(p_i, 1.0) / (p.ps + P_ATM)
        return jnp.sqrt(p.Ts) * jnp.exp((p.k - 1.0) / (2.0 * p.k) * fast_log(ratio))

    chamber.sqrt_temperature = sqrt_temperature


def cost_estimate(batch: int = 1024) -> dict:
    """Operations per plant period and per rollout from XLA's cost analysis (this process, one
    device), and what the cores' peak makes of them."""
    import jax
    import jax.numpy as jnp

    jax.config.update("jax_enable_x64", True)
    from pneuleg_jax import PAPER_GAINS, PAPER_SCENARIO, Params, Settings, plant
    from pneuleg_jax.controller import energy_pd
    from pneuleg_jax.flow import flow_law

    p, g, sc, st = Params(), PAPER_GAINS, PAPER_SCENARIO, Settings()
    ones = jnp.ones(batch)
    pb = Params(*(ones * v for v in p))
    law = flow_law(p, st.flow, st.pr_lam)
    y = plant.initial_state(sc.z0 * ones, sc.p10 * ones, sc.p20 * ones, 0 * ones, 0 * ones, p)
    u = 5.5 * ones

    def costs(f, *args) -> dict:
        ca = jax.jit(f).lower(*args).compile().cost_analysis()
        ca = ca[0] if isinstance(ca, list) else ca
        return {k: float(ca.get(k, 0.0)) / batch for k in ("flops", "transcendentals")}

    period = costs(
        jax.vmap(lambda y, u1, u2, p: plant.period(y, u1, u2, g.Tc, p, st, law)), y, u, u, pb
    )
    x = y.x
    rhs = costs(
        jax.vmap(lambda x, s, d, u1, u2, p: plant.rhs(x, s, d, u1, u2, p, law, st)),
        x,
        y.stuck,
        y.d,
        u,
        u,
        pb,
    )

    def ctrl_step(z, p1, p2):
        c = energy_pd(p, g, sc)
        return c.step(c.init(), z, p1, p2)

    ctrl = costs(jax.vmap(ctrl_step), x.z, x.p1, x.p2)
    n_periods = round(1.0 / g.Tc)
    per_rollout = {k: n_periods * (period[k] + ctrl[k]) for k in period}
    freq_hz = cpu_hz()
    cores = os.cpu_count() or 1
    peak = cores * freq_hz * FLOP_PER_CYCLE_F64
    weighted = per_rollout["flops"] + TRANSCENDENTAL_FLOPS * per_rollout["transcendentals"]
    return {
        "per_period": period,
        "per_rhs_evaluation": rhs,
        "rhs_evaluations_per_period_equivalent": period["flops"] / rhs["flops"],
        "controller_step": ctrl,
        "per_rollout_1s": per_rollout,
        "cores": cores,
        "cpu_hz": freq_hz,
        "peak_flops_f64": peak,
        "limit_rollouts_per_s_flops_only": peak / per_rollout["flops"],
        "limit_rollouts_per_s_with_transcendentals": peak / weighted,
        "transcendental_weight_flops": TRANSCENDENTAL_FLOPS,
        "batch_for_analysis": batch,
    }


def elementwise_costs(size: int = 1 << 20) -> dict[str, float]:
    """Nanoseconds per float64 element of single elementwise operations on this CPU (best of 5,
    arrays of ``size``): XLA vectorises ``*``, ``/``, ``sqrt``, ``exp``; ``log`` and ``pow`` are
    scalar calls."""
    import jax
    import jax.numpy as jnp

    jax.config.update("jax_enable_x64", True)
    x = jnp.linspace(0.2, 1.5, size)
    ops = {
        "multiply-add": lambda x: x * 1.3 + 0.7,
        "divide": lambda x: 1.0 / x,
        "sqrt": jnp.sqrt,
        "exp": jnp.exp,
        "log": jnp.log,
        "pow": lambda x: x**0.142857,
        "fast_log": fast_log,
        "exp(c*fast_log)": lambda x: jnp.exp(0.142857 * fast_log(x)),
    }
    out = {}
    for name, f in ops.items():
        g = jax.jit(f)
        g(x).block_until_ready()
        best = float("inf")
        for _ in range(5):
            t0 = time.perf_counter()
            g(x).block_until_ready()
            best = min(best, time.perf_counter() - t0)
        out[name] = best / size * 1e9
    return out


def cpu_hz() -> float:
    """The cores' clock [Hz] from /proc/cpuinfo (2 GHz if unknown)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("cpu MHz"):
                return float(line.split(":")[1]) * 1e6
    except (OSError, ValueError):
        pass
    return 2.0e9
