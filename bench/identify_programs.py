"""The segments' forward-difference Jacobians alone, timed on the bundled logs' segments.

Run ``.venv/bin/python -m bench.identify_programs`` (20 s on the Zen 5 machine, 2026-12-24;
about 1.5 min on the family-25 EPYC). Cuts the bundled fit logs into the identification's
segments (``identify.fit.SEGMENT`` periods, 128 segments), and times
``identify.core.local_jacobian_b`` and ``jacobian_b`` at the MODEL.md defaults for a batch of
9 starts (the scans' batch) and of 1 (the Levenberg-Marquardt fit's): the median of 15 calls
after the first (which compiles), in ms. Every device JAX sees is used, as by the console
script. For A/B comparisons of two commits run it alternately from each tree
(``PYTHONPATH=TREE``): this machine's speed drifts by 20-30 % within an hour.
"""

from __future__ import annotations

import os
import sys
import time

os.environ.setdefault("JAX_PLATFORMS", "cpu")


def main() -> int:
    import jax

    from pneuleg.cli import use_every_core

    jax.config.update("jax_enable_x64", True)  # the application edge, as the CLI's main
    use_every_core()
    import numpy as np

    from data.logs import read_log
    from identify import core
    from identify.fit import SEGMENT
    from identify.report import bundled_logs
    from pneuleg_jax import Params

    logs = [read_log(p) for p in bundled_logs()[0]]
    segs = core.make_segments(logs, SEGMENT)
    free = core.DEFAULT_FREE
    cfg = core.Config(free=free, Tc=logs[0].Tc)
    w = core.w_of(core.initial_values(Params(), free), free)
    arrs = core._arrays(segs)
    out = {}
    for B in (9, 1):
        ws = np.stack([w + 0.001 * k for k in range(B)])
        deltas = np.zeros((B, segs.z.shape[0], core.N_LOCAL))
        rest = np.repeat(np.asarray(segs.rest)[None], B, 0)
        for name, f in (("local", core.local_jacobian_b), ("full", core.jacobian_b)):
            jax.block_until_ready(f(ws, deltas, rest, arrs, Params(), cfg))
            ts = []
            for _ in range(15):
                t = time.perf_counter()
                jax.block_until_ready(f(ws, deltas, rest, arrs, Params(), cfg))
                ts.append(time.perf_counter() - t)
            out[f"{name}_jacobian_{B}_starts_ms"] = round(float(np.median(ts)) * 1e3, 1)
    print(out, f"({segs.z.shape[0]} segments, {len(jax.devices())} devices)", file=sys.stdout)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
