"""The free-run test's calibration: ``python -m bench.identify_random --calibrate``.

:mod:`identify.freerun`'s statistic ``T`` on the TRUE model of fresh random rigs of
:mod:`bench.random_rig` without an unmodelled effect, so its distribution under a correct model
and the false-alarm rate at ``identify.freerun.T_MAX`` are measured, not assumed.
"""

from __future__ import annotations

import sys

import numpy as np

PAD_ROWS = 1800  # every calibration run is simulated this long, then cut: one compilation


def calibrate(args, st) -> dict:
    """The free-run statistic of :mod:`identify.freerun` on the TRUE model of fresh rigs without
    an unmodelled effect (seeds ``[args.seed, i]``, pass a seed the benchmark does not use): its
    distribution under a correct model, the false-alarm rate at ``freerun.T_MAX``."""
    from bench import random_rig
    from identify import core, freerun, noise

    assumed = {"z": core.SIGMA_Z, "p1": core.SIGMA_P, "p2": core.SIGMA_P}
    rows = []
    for i in range(args.plants):
        rng = np.random.default_rng([args.seed, i])
        n_logs = int(rng.integers(1, args.max_logs + 1))
        durations = rng.uniform(args.min_s, args.max_s, n_logs)
        rig, runs, held_run = random_rig.draw_case(rng, None, n_logs, durations)
        logs = [random_rig.simulate(rig, r, rng, PAD_ROWS) for r in runs]
        logs.append(random_rig.simulate(rig, held_run, rng, PAD_ROWS))
        kinds = [r.kind for r in runs] + ["heldout"]
        du1, du2 = rig.u0_1 - rig.p.u0, rig.u0_2 - rig.p.u0
        per = []
        for log, kind in zip(logs, kinds, strict=True):
            sig = {c: q["sigma"] for c, q in noise.estimate(log, assumed).items()}
            n_max = -(-len(log) // 1000) * 1000
            q = freerun.check_log(log, rig.p, du1, du2, st, n_max, sig)
            q.pop("free", None)
            per.append(q | {"kind": kind, "rows": len(log)})
        t_max = [max(q["T"].values()) for q in per if q["tested"]]
        rows.append({"plant": i, "logs": per, "max_T": max(t_max) if t_max else None})
        print(f"calibration plant {i}: max T {rows[-1]['max_T']}", file=sys.stderr, flush=True)
    tested = [r for r in rows if r["max_T"] is not None]
    ts = np.array([r["max_T"] for r in tested])
    per_log = np.array([max(q["T"].values()) for r in rows for q in r["logs"] if q["tested"]])
    return {
        "command": f"python -m bench.identify_random --calibrate --plants {args.plants}"
        f" --seed {args.seed}",
        "what": "identify.freerun's T (max over channels) of the TRUE parameters' free run on"
        " fresh random rigs without unmodelled effect, every log (the design's and the"
        " held-out step) that starts at rest",
        "plants": len(rows),
        "plants_tested": len(tested),
        "logs_tested": int(per_log.size),
        "max_T_by_plant_sorted": sorted(float(x) for x in ts),
        "per_plant": rows,
    } | alarms({"per_plant": rows}, freerun.T_MAX)


def alarms(cal: dict, t_max: float) -> dict:
    """A calibration's false alarms (plants, logs whose largest T exceeds the threshold), at
    ``t_max`` and at 3, 5 and 12."""
    by_plant = [r["max_T"] for r in cal["per_plant"] if r["max_T"] is not None]
    by_log = [max(q["T"].values()) for r in cal["per_plant"] for q in r["logs"] if q["tested"]]
    return {
        "T_MAX": t_max,
        "plants_false_alarm": sum(t > t_max for t in by_plant),
        "logs_false_alarm": sum(t > t_max for t in by_log),
        "plants_false_alarm_at": {f"{t:g}": sum(x > t for x in by_plant) for t in (3, 5, 12)},
    }
