"""Where an identification's time goes: every call of the segments' batched programs, timed.

Run ``.venv/bin/python -m bench.identify_profile [--runs 2]``. Identifies the bundled logs as
``bench.identify_bench`` does (the defaults, the held-out log), ``--runs`` times in one process
(the first compiles), with each batched program of :mod:`identify.jacobian` (the residuals, the
forward-difference Jacobians, the locals' Jacobians, the forward-mode Jacobian) wrapped so that
its calls are counted and timed to their results (``block_until_ready``). Prints, per run, the
stages' times and per program its calls, total time, time a call, and the calls per batch size.
The rest of a stage's time is NumPy, SciPy and the small jitted steps around these programs.
"""

from __future__ import annotations

import argparse
import collections
import os
import time
import types

os.environ.setdefault("JAX_PLATFORMS", "cpu")

from bench.identify_bench import bundled_as_the_console_script  # noqa: E402

PROGRAMS = ("residuals_b", "jacobian_b", "local_jacobian_b", "jacobian_ad_b")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=2)
    args = parser.parse_args(argv)
    logs, held = bundled_as_the_console_script()
    import jax

    import identify
    import identify.jacobian as J
    from identify.fit import identify as run_identify
    from pneuleg_jax import Params

    calls: dict = collections.defaultdict(lambda: [0, 0.0, collections.Counter()])

    def timed(name, fn):
        def call(w, *rest, **kw):
            t = time.perf_counter()
            out = jax.block_until_ready(fn(w, *rest, **kw))
            c = calls[name]
            c[0] += 1
            c[1] += time.perf_counter() - t
            c[2][int(w.shape[0])] += 1
            return out

        return call

    # The programs are imported by name into the stages' modules: wrap them everywhere.
    modules = [m for m in vars(identify).values() if isinstance(m, types.ModuleType)]
    for name in PROGRAMS:
        program = getattr(J, name)
        wrapped = timed(name, program)
        for m in [J, *modules]:
            if getattr(m, name, None) is program:
                setattr(m, name, wrapped)

    for k in range(args.runs):
        calls.clear()
        t = time.perf_counter()
        res = run_identify(logs, Params(), heldout=held, stream=None)
        wall = time.perf_counter() - t
        stages = {n: round(v, 2) for n, v in res.report.timing_s.items()}
        print(f"run {k + 1} ({'with' if k == 0 else 'after'} compilation): {wall:.1f} s,"
              f" status {res.report.status}, stages [s] {stages}")  # fmt: skip
        for name in PROGRAMS:
            n, total, sizes = calls.get(name, (0, 0.0, {}))
            per = f"{total / n * 1e3:.1f} ms a call" if n else "-"
            print(f"  {name}: {n} calls, {total:.1f} s, {per}, calls by starts {dict(sizes)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
