"""Speed of the hopping rollout beside the servo rollout, on this machine's CPU (float64).

- one 2 s rollout after compilation (median of repeats): the hopping rig under the hop
  controller (default hop, 5 cm drop) and the servo's ``closed_loop`` (the paper's scenario);
- batched rollouts per second: ``vmap`` over ``BATCH`` samples of the Coulomb friction and the
  supply pressure (+-20 %), hopping and servo alike.

Writes ``bench/hop_results.json``. ``python -m bench.hop_bench [--repeats N] [--batch B]``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from pneuleg_jax.hop_params import Body, hop_from_dict  # noqa: E402
from pneuleg_jax.hopping import hop_rollout  # noqa: E402
from pneuleg_jax.params import PAPER_GAINS, PAPER_SCENARIO, Params  # noqa: E402
from pneuleg_jax.rollout import closed_loop  # noqa: E402

N = 2000  # 2 s at Tc = 1 ms
OUT = Path(__file__).with_name("hop_results.json")


def _median_time(f, repeats: int) -> float:
    f()  # compile
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        f()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--batch", type=int, default=64)
    args = ap.parse_args(argv)
    p, body, g, sc = Params(), Body(), PAPER_GAINS, PAPER_SCENARIO
    hop, shape = hop_from_dict({}, p)

    def hop_one():
        hop_rollout(p, body, g, hop, shape, N, whole_periods=True).z.block_until_ready()

    def servo_one():
        closed_loop(p, g, sc, N).z.block_until_ready()

    rng = np.random.default_rng(0)
    fc = jnp.asarray(p.Fc * rng.uniform(0.8, 1.2, args.batch))
    ps = jnp.asarray(p.ps * rng.uniform(0.8, 1.2, args.batch))

    @jax.jit
    def hop_batch(fc, ps):
        def one(fc, ps):
            pp = p._replace(Fc=fc, ps=ps)
            h = hop._replace(p2f=hop.p1f + fc / p.A)
            return hop_rollout(pp, body, g, h, shape, N, whole_periods=True).h_f

        return jax.vmap(one)(fc, ps)

    @jax.jit
    def servo_batch(fc, ps):
        return jax.vmap(lambda fc, ps: closed_loop(p._replace(Fc=fc, ps=ps), g, sc, N).z)(fc, ps)

    t_hop = _median_time(hop_one, args.repeats)
    t_servo = _median_time(servo_one, args.repeats)
    reps = max(1, args.repeats // 3)
    tb_hop = _median_time(lambda: hop_batch(fc, ps).block_until_ready(), reps)
    tb_servo = _median_time(lambda: servo_batch(fc, ps).block_until_ready(), reps)
    result = {
        "machine": f"{platform.machine()} {platform.processor() or ''}".strip(),
        "cpus": os.cpu_count(),
        "note": "CPU, float64; medians after compilation; other processes may share the CPUs",
        "periods": N,
        "one_2s_rollout_s": {"hopping": t_hop, "servo": t_servo},
        "batch": args.batch,
        "batched_rollouts_per_s": {
            "hopping": args.batch / tb_hop,
            "servo": args.batch / tb_servo,
        },
    }
    OUT.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    main()
