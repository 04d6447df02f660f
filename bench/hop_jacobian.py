"""The robust hop tuning's Jacobian, two ways, on this machine's CPU (float64):
``jax.jacfwd`` of a ``vmap`` of the hybrid rollout over the plants (the first design) against
each plant's ``jacfwd`` under ``lax.map`` (:func:`tune.hop.tune_hop`'s). Both give
d (mean apex, mean air) / d (a_T, p1f / 1e5 Pa, ln T_T) of :func:`tune.hop.cycle_measure`'s
hop at the default hop, 0.20 m target, over ``--plants`` samples of :func:`tune.hop.plant_samples`;
reports compilation and the median evaluation, and the largest difference between the two.

``python -m bench.hop_jacobian [--plants N] [--repeats R] [--skip-vmap]``; writes
``bench/hop_jacobian.json``. The ``vmap`` way takes minutes to compile.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("JAX_NUM_CPU_DEVICES", "1")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from pneuleg_jax.hop_params import Body, hop_from_dict  # noqa: E402
from pneuleg_jax.params import PAPER_GAINS, Params  # noqa: E402
from tune import hop as th  # noqa: E402

OUT = Path(__file__).with_name("hop_jacobian.json")
TARGET = 0.20
FREE = ("a_T", "p1f")


def jacobians(n: int):
    """``{"vmap": f, "lax.map": f}``, each ``x -> (d means / dx, means)``, and the point ``x``."""
    p = Params()
    hop0, shape = hop_from_dict({}, p)
    measure = th.cycle_measure(Body(), PAPER_GAINS, shape, TARGET)
    samples = th.plant_samples(p, n, 0)
    scale = np.array([th.SCALES[f] for f in FREE])

    def one(x, q):
        m = measure(th.with_values(hop0, p, FREE, x[:-1] * scale, jnp.exp(x[-1])), q)
        v = jnp.stack([m.apex, m.air])
        return v, v

    def vmapped(x):
        v = jnp.mean(jax.vmap(lambda q: one(x, q)[0])(samples), 0)
        return v, v

    def mapped(x):
        d, v = jax.lax.map(lambda q: jax.jacfwd(one, has_aux=True)(x, q), samples)
        return jnp.mean(d, 0), jnp.mean(v, 0)

    x = jnp.asarray(np.append(np.array([1.0, 0.25e6]) / scale, np.log(0.025)))
    return {"vmap": jax.jit(jax.jacfwd(vmapped, has_aux=True)), "lax.map": jax.jit(mapped)}, x


def measure_one(f, x, repeats: int) -> tuple[dict, np.ndarray]:
    t = time.perf_counter()
    c = f.lower(x).compile()
    compile_s = time.perf_counter() - t
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        d, _ = jax.block_until_ready(c(x))
        times.append(time.perf_counter() - t)
    return {"compile_s": compile_s, "evaluation_s_median": float(np.median(times))}, np.asarray(d)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plants", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--skip-vmap", action="store_true", help="only the lax.map way")
    args = ap.parse_args(argv)
    fs, x = jacobians(args.plants)
    out: dict = {"command": "python -m bench.hop_jacobian " + " ".join(argv or []),
                 "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cpus",
                 "plants": args.plants, "repeats": args.repeats}  # fmt: skip
    ds = {}
    for name, f in fs.items():
        if name == "vmap" and args.skip_vmap:
            continue
        out[name], ds[name] = measure_one(f, x, args.repeats)
        print(name, out[name], flush=True)
    if len(ds) == 2:
        a, b = ds.values()
        out["largest_relative_difference"] = float(np.max(np.abs(a - b) / np.abs(b)))
    OUT.write_text(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()
