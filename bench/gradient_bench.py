"""The gradient's cost: ``value_and_grad`` of a trajectory loss over the forward loss, for each
way the plant's period is differentiated.

    .venv/bin/python -m bench.gradient_bench [--repeats 9]   # writes bench/gradient_results.json

The loss is core_bench's: the paper's scenario, 1 s closed loop (1000 periods, default
settings otherwise), mean squared position and lower-pressure errors, differentiated with
respect to every plant parameter and gain. Variants: ``ad="jacobian"`` (the default: each
period's Jacobian in forward mode, stored and transposed), ``ad="native"`` with and without
``checkpoint``. All are compiled first, then timed interleaved (forward, then each gradient,
``--repeats`` rounds) in this one process, and the medians reported: on the shared machine the
ratio to the forward run of the same round is the figure to trust, not the absolute time.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402

import pneuleg_jax as pj  # noqa: E402

RESULTS = Path(__file__).with_name("gradient_results.json")
P, G, SC = pj.Params(), pj.PAPER_GAINS, pj.PAPER_SCENARIO
VARIANTS = {
    "jacobian": pj.Settings(ad="jacobian"),
    "native_checkpoint": pj.Settings(ad="native", checkpoint=True),
    "native_no_checkpoint": pj.Settings(ad="native", checkpoint=False),
}


def loss_fn(st: pj.Settings):
    def loss(p, g):
        tr = pj.closed_loop(p, g, SC, 1000, st)
        return jnp.mean((tr.z - SC.zd) ** 2) * 1e6 + jnp.mean((tr.p2 - SC.p2d) ** 2) * 1e-10

    return loss


def _time(f) -> float:
    t0 = time.perf_counter()
    jax.block_until_ready(f(P, G))
    return time.perf_counter() - t0


def run(repeats: int) -> dict:
    fwd = jax.jit(loss_fn(pj.Settings()))
    grads = {
        k: jax.jit(jax.value_and_grad(loss_fn(st), argnums=(0, 1))) for k, st in VARIANTS.items()
    }
    compile_s = {"forward": _time(fwd)}
    values = {}
    for k, f in grads.items():
        compile_s[k] = _time(f)
        v, gr = f(P, G)
        values[k] = (float(v), jax.tree.leaves(gr))
    ref = values["jacobian"][1]
    scale = max(float(jnp.max(jnp.abs(b))) for b in ref)  # the largest gradient component
    agree = {
        k: max(float(jnp.max(jnp.abs(a - b))) for a, b in zip(v[1], ref, strict=True)) / scale
        for k, v in values.items()
    }
    times: dict[str, list[float]] = {"forward": [], **{k: [] for k in grads}}
    ratios: dict[str, list[float]] = {k: [] for k in grads}
    for _ in range(repeats):
        t_f = _time(fwd)
        times["forward"].append(t_f)
        for k, f in grads.items():
            t = _time(f)
            times[k].append(t)
            ratios[k].append(t / t_f)
    med = {k: statistics.median(v) for k, v in times.items()}
    return {
        "machine": {"cores": os.cpu_count(), "load_average": os.getloadavg(),
                    "python": platform.python_version(), "jax": jax.__version__},
        "repeats": repeats,
        "median_ms": {k: v * 1e3 for k, v in med.items()},
        "value_and_grad_over_forward": {k: med[k] / med["forward"] for k in grads},
        "median_of_per_round_ratios": {k: statistics.median(v) for k, v in ratios.items()},
        "compile_s": compile_s,
        # max |component difference| over the largest |component| of the jacobian gradient
        "max_rel_difference_to_jacobian_gradient": agree,
        "times_s": times,
    }  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=9)
    ap.add_argument("--out", default=str(RESULTS))
    args = ap.parse_args(argv)
    r = run(args.repeats)
    print("| variant | median [ms] | value_and_grad / forward | rel. diff to jacobian |")
    print("| --- | --- | --- | --- |")
    print(f"| forward loss | {r['median_ms']['forward']:.1f} | 1 | - |")
    for k in VARIANTS:
        print(
            f"| {k} | {r['median_ms'][k]:.1f} | {r['median_of_per_round_ratios'][k]:.2f}x |"
            f" {r['max_rel_difference_to_jacobian_gradient'][k]:.1e} |"
        )
    Path(args.out).write_text(json.dumps(r, indent=2) + "\n")
    print(f"-> {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
