"""Long logs: ``pneuleg identify`` on a log of a given length.

    .venv/bin/python -m bench.identify_long [--minutes 1] [--devices 2] [--timeout-s 1800]
        [--rig SEED | --model] [--max-fit-s S] [--n-sub N] [--out F]

Writes a log of ``--minutes`` at 1 kHz, runs the console script on it in a subprocess
(``--devices`` CPU devices, the console script's other defaults but no compilation cache, so
that every run pays its compilations as a first run does; ``--max-fit-s`` and ``--n-sub``
passed on when given) under a wall-clock limit, samples the child's CPU time every 10 s (a run
that stops using CPU without finishing is the hang of issue 13), and writes
``bench/identify_long_results.json``: wall time, exit status, peak memory, the CPU samples, the
stretches fitted, the leak test and the second attempt (``identify.leak``, ``identify.fit``).

The log is the bundled open-loop PRBS log repeated (time running on; the piston jumps where the
copies meet, which no model explains), or with ``--rig SEED`` an open-loop PRBS of that length
recorded on a random rig of :mod:`bench.random_rig` (its truth in the results; the valve nulls
then fitted too), or with ``--model`` an open-loop PRBS of the bundled logs' plant without its
leak (:mod:`data.generate_logs`: the model's equations, integrated finer, its ``SETTINGS``).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
RESULTS = HERE / "identify_long_results.json"
PNEULEG = Path(sys.executable).with_name("pneuleg")


def long_log(minutes: float, path: Path) -> int:
    """The bundled PRBS log repeated to ``minutes``, written to ``path``; its row count."""
    from data import make_log, read_log, write_log

    src = read_log(str(ROOT / "data" / "logs" / "prbs_open_loop.csv"))
    n_src = len(src.t)
    n = int(round(minutes * 60.0 / src.Tc))
    idx = np.arange(n) % n_src
    t = np.arange(n) * src.Tc
    cols = [np.asarray(getattr(src, f))[idx] for f in ("z", "p1", "p2", "u1", "u2")]
    write_log(path, make_log(t, *cols, meta={"Tc_s": src.Tc, "source": "bench.identify_long"}))
    return n


def rig_log(minutes: float, seed: int, path: Path) -> tuple[int, dict]:
    """An open-loop PRBS of ``minutes`` on the random rig ``seed`` (:mod:`bench.random_rig`),
    written to ``path``; its row count and the rig's truth."""
    import jax

    jax.config.update("jax_enable_x64", True)
    from bench import random_rig
    from data import write_log

    rng = np.random.default_rng(seed)
    rig = random_rig.draw_rig(rng, None)
    log = random_rig.simulate(rig, random_rig.draw_run(rng, rig.p, minutes * 60.0, "prbs"), rng)
    write_log(path, log)
    truth = {k: float(getattr(rig.p, k)) for k in ("Fs", "Fc", "Bv", "tau_v", "Cd")}
    return len(log.t), truth | {"u0_1": float(rig.u0_1), "u0_2": float(rig.u0_2)}


def model_log(minutes: float, path: Path) -> tuple[int, dict]:
    """An open-loop PRBS of ``minutes`` of the bundled plant without its leak
    (:mod:`data.generate_logs`), written to ``path``; its row count and the truth."""
    from data import generate_logs as gen
    from data import read_log
    from pneuleg_jax import Scenario

    exp = gen.Experiment(path.stem, "open", minutes * 60.0, Scenario(z0=0.12, p10=0.28e6,
                         p20=0.29366e6), "long PRBS", prbs_amplitude=0.25)  # fmt: skip
    gen.generate(path.parent, leak=False, experiments=(exp,))  # writes path (and truth.json)
    truth = {k: float(getattr(gen.TRUTH, k)) for k in ("Fs", "Fc", "Bv", "tau_v", "Cd")}
    return len(read_log(str(path)).t), truth


def _cpu_s(pid: int) -> float | None:
    """User + system CPU seconds of process ``pid`` so far (Linux /proc), None if gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=1.0)
    ap.add_argument("--devices", type=int, default=2)
    ap.add_argument("--timeout-s", type=float, default=1800.0)
    src = ap.add_mutually_exclusive_group()
    src.add_argument("--rig", type=int, default=None, metavar="SEED")
    src.add_argument("--model", action="store_true")
    ap.add_argument("--max-fit-s", type=float, default=None, metavar="S")
    ap.add_argument("--n-sub", type=int, default=None, metavar="N")
    ap.add_argument("--out", default=str(RESULTS))
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / "long.csv"
        truth = None
        if args.rig is not None:
            rows, truth = rig_log(args.minutes, args.rig, log)
        elif args.model:
            rows, truth = model_log(args.minutes, log)
        else:
            rows = long_log(args.minutes, log)
        env = dict(os.environ, JAX_PLATFORMS="cpu", JAX_NUM_CPU_DEVICES=str(args.devices))
        out_dir = Path(tmp) / "out"
        # No compilation cache: every run pays its compilations, as a first run does.
        cmd = [str(PNEULEG), "identify", str(log), "--out", str(out_dir), "--cache-dir", ""]
        if args.rig is not None:
            cmd += ["--free", " ".join(truth or {})]
        if args.max_fit_s is not None:
            cmd += ["--max-fit-s", f"{args.max_fit_s:g}"]
        if args.n_sub is not None:
            cmd += ["--n-sub", str(args.n_sub)]
        # The child's progress goes to a file, not a pipe: a pipe nobody reads while it runs
        # blocks the child once its buffer (64 KiB) is full.
        err_path = Path(tmp) / "stderr.txt"
        err_file = err_path.open("wb")
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=err_file)
        samples = []
        while proc.poll() is None and time.perf_counter() - t0 < args.timeout_s:
            try:  # the wall time to the child's exit, not to the next sample
                proc.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                samples.append((round(time.perf_counter() - t0, 1), _cpu_s(proc.pid)))
        wall = time.perf_counter() - t0
        timed_out = proc.poll() is None
        if timed_out:
            proc.kill()
        proc.wait()
        err_file.close()
        err = err_path.read_bytes().decode(errors="replace")
        report = out_dir / "identification.json"
        result = json.loads(report.read_text()) if report.exists() else {}
    rss = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    out = {
        "command": "python -m bench.identify_long " + " ".join(argv or sys.argv[1:]),
        "minutes": args.minutes,
        "rows": rows,
        "devices": args.devices,
        "wall_s": wall,
        "timed_out": timed_out,
        "returncode": proc.returncode,
        "peak_rss_MiB": rss,
        "cpu_s_samples": samples,
        "status": result.get("status"),
        "problems": result.get("problems"),
        "truth": truth,
        "parameters": {
            n: {k: q.get(k) for k in ("value", "ci95", "determined")}
            for n, q in result.get("parameters", {}).items()
        },
        "stretches": result.get("stretches"),
        "leak": result.get("adequacy", {}).get("leak"),  # identify.leak's test
        "retry": result.get("optimizer", {}).get("retry"),
        "timing_s": result.get("timing_s"),
        "stderr_tail": err[-1500:],
        "load_average_end": os.getloadavg(),
    }
    Path(args.out).write_text(json.dumps(out, indent=2) + "\n")
    print(
        f"{args.minutes} min ({rows} rows), {args.devices} devices: exit {proc.returncode}"
        f"{' (killed at the limit)' if timed_out else ''} after {wall:.0f} s,"
        f" peak {rss:.0f} MiB -> {args.out}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
