"""The plant at 1, 2, 3 and 6 substeps a period against 24, on a random rig's open-loop PRBS.

    .venv/bin/python -m bench.substep_convergence [--seed 5] [--seconds 20]

The rig and the PRBS of :mod:`bench.random_rig` (seed ``--seed``), its sensors made exact (no
noise, no converter, no encoder counts), simulated at each substep count with the same commands;
prints the position's RMS and largest difference from the 24-substep run and the upper
chamber's pressure's. The identifier integrates at one substep, the random rigs at six: this is
how far apart the two are. Measured 2026-12-22 (seed 5, 20 s): with the break-away predicted
from a linear extrapolation of the applied force, 1 substep 20.6 um RMS / 406 um max / 144 Pa
RMS, 2 substeps 17.1 / 389 um; with the second-order prediction 10 / 18.5 um / 7.7 Pa and
2.0 / 3.7 um.
"""

from __future__ import annotations

import argparse
import os

import numpy as np


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--seconds", type=float, default=20.0)
    args = ap.parse_args(argv)
    os.environ.setdefault("JAX_NUM_CPU_DEVICES", "1")
    import jax

    jax.config.update("jax_enable_x64", True)
    from bench import random_rig
    from pneuleg_jax import Settings

    rng = np.random.default_rng(args.seed)
    rig = random_rig.draw_rig(rng, None)
    run = random_rig.draw_run(rng, rig.p, args.seconds, "prbs")
    rig = rig._replace(sigma_p=0.0, lsb_p=1e-3, count_z=1e-12)
    logs = {}
    for n in (1, 2, 3, 6, 24):
        random_rig.SETTINGS = Settings(n_sub=n)  # read when _scan is traced
        random_rig._scan.clear_cache()
        logs[n] = random_rig.simulate(rig, run, np.random.default_rng(0))
    ref = logs[24]
    for n, log in logs.items():
        dz = np.asarray(log.z) - np.asarray(ref.z)
        dp = np.asarray(log.p1) - np.asarray(ref.p1)
        print(
            f"{n:2d} substeps: z {np.sqrt(np.mean(dz**2)) * 1e6:.3g} um RMS,"
            f" {np.abs(dz).max() * 1e6:.3g} um max; p1 {np.sqrt(np.mean(dp**2)):.3g} Pa RMS"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
