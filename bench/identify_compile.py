"""The identification's segment programs compiled with and without XLA's instruction fusion,
on this machine's CPU (float64, one device).

For each program of :mod:`identify.jacobian` (the residuals, the forward-difference Jacobian,
the locals' Jacobian, the forward-mode AD Jacobian) on an open-loop PRBS of the bundled logs'
plant (:mod:`data.generate_logs`, without its leak, with its sensors) cut into the segments:
the time to trace and compile, the median of ``--repeats`` later calls, the largest relative
difference of the two programs' outputs. :data:`identify.jacobian.UNFUSED` is chosen from these
figures.

``python -m bench.identify_compile [--seconds 0.6 4.8] [--free Fc Bv] [--programs ...]
[--repeats 7]``; writes ``bench/identify_compile.json``. Here about 45 s for the AD Jacobian
and 15 s for each other program, per log length.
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

from data import make_log  # noqa: E402
from data.generate_logs import EXPERIMENTS, TRUTH, simulate_experiment  # noqa: E402
from identify import core  # noqa: E402
from identify import jacobian as J  # noqa: E402
from identify.coords import initial_values, w_of  # noqa: E402
from identify.fit import SEGMENT, SEGMENT_PAD  # noqa: E402
from identify.model import _arrays  # noqa: E402
from identify.segments import N_LOCAL  # noqa: E402

OUT = Path(__file__).with_name("identify_compile.json")
PROGRAMS = {"residuals": J._residuals, "fd_jacobian": J._jacobian,
            "local_jacobian": J._local_jacobian, "ad_jacobian": J._jacobian_ad}  # fmt: skip
SPOOLS = ("fd_jacobian", "local_jacobian")  # these take the logs' first segments (firsts)


def problem(seconds: float, free: tuple[str, ...]):
    """The one-start arguments of a batched program, and the config, for ``seconds`` of the
    bundled plant's open-loop PRBS."""
    ex = next(e for e in EXPERIMENTS if e.kind == "open")._replace(duration=seconds)
    cols = simulate_experiment(ex, TRUTH, 0.0, np.random.default_rng(1))
    log = make_log(*(cols[k] for k in ("t", "z", "p1", "p2", "u1", "u2")), source="prbs")
    cfg = core.Config(free=free, Tc=log.Tc)
    segs = core.make_segments([log], SEGMENT, None, pad_to=SEGMENT_PAD)
    w = jnp.asarray(w_of(initial_values(TRUTH, free), free))[None]
    d = jnp.zeros((1, segs.z.shape[0], N_LOCAL))
    rest = jnp.asarray(segs.rest)[None]
    return (w, d, rest, _arrays(segs)), cfg


def measure(fn, args, cfg, options: dict | None, repeats: int, spools: bool):
    """Compilation time, median later call and the outputs of ``fn`` batched over one start
    (``spools``: ``fn`` takes the logs' first segments, on one device as ``identify.jacobian``
    gives them)."""
    firsts = (jnp.asarray(J._firsts(np.asarray(args[3].first), 1)),) if spools else ()

    def batch(w, deltas, rest, segs):
        one = lambda w, d, m: fn(w, d, segs._replace(rest=m), TRUTH, cfg, *firsts)  # noqa: E731
        return jax.vmap(one)(w, deltas, rest)

    t = time.perf_counter()
    c = jax.jit(batch, compiler_options=options).lower(*args).compile()
    compile_s = time.perf_counter() - t
    out = jax.block_until_ready(c(*args))
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(c(*args))
        times.append(time.perf_counter() - t)
    return {"compile_s": compile_s, "call_s_median": float(np.median(times))}, out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, nargs="+", default=[0.6, 4.8])
    ap.add_argument("--free", nargs="+", default=["Fc", "Bv"])
    ap.add_argument("--programs", nargs="+", choices=sorted(PROGRAMS), default=list(PROGRAMS))
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args(argv)
    out: dict = {"command": "python -m bench.identify_compile " + " ".join(argv or []),
                 "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cpus",
                 "jax": jax.__version__, "repeats": args.repeats, "free": args.free,
                 "unfused_options": J.UNFUSED, "runs": []}  # fmt: skip
    for seconds in args.seconds:
        xs, cfg = problem(seconds, tuple(args.free))
        for name in args.programs:
            sp = name in SPOOLS
            fused, a = measure(PROGRAMS[name], xs, cfg, None, args.repeats, sp)
            unfused, b = measure(PROGRAMS[name], xs, cfg, J.UNFUSED, args.repeats, sp)
            pairs = zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True)
            diff = max(float(np.max(np.abs(x - y)) / max(float(np.max(np.abs(x))), 1e-300))
                       for x, y in pairs)  # fmt: skip
            row = {"seconds": seconds, "segments": int(xs[1].shape[1]), "program": name,
                   "fused": fused, "unfused": unfused,
                   "largest_relative_difference": diff}  # fmt: skip
            out["runs"].append(row)
            print(json.dumps(row), flush=True)
    OUT.write_text(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()
