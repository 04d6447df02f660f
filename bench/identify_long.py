"""Long logs: ``pneuleg identify`` on the bundled PRBS log repeated to a given length.

    .venv/bin/python -m bench.identify_long [--minutes 1] [--devices 2] [--timeout-s 1800]

Writes a log of ``--minutes`` at the bundled log's 1 kHz (the 3 s open-loop PRBS log repeated,
time running on), runs the console script on it in a subprocess (``--devices`` CPU devices,
the console script's other defaults) under a wall-clock limit, samples the child's CPU time
every 10 s (a run that stops using CPU without finishing is the hang of issue 13), and writes
``bench/identify_long_results.json``: wall time, exit status, peak memory, the CPU samples.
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
    ap.add_argument("--out", default=str(RESULTS))
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / "long.csv"
        rows = long_log(args.minutes, log)
        env = dict(os.environ, JAX_PLATFORMS="cpu", JAX_NUM_CPU_DEVICES=str(args.devices))
        cmd = [str(PNEULEG), "identify", str(log), "--out", str(Path(tmp) / "out")]
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        samples = []
        while proc.poll() is None and time.perf_counter() - t0 < args.timeout_s:
            time.sleep(10.0)
            samples.append((round(time.perf_counter() - t0, 1), _cpu_s(proc.pid)))
        timed_out = proc.poll() is None
        if timed_out:
            proc.kill()
        err = proc.communicate()[1].decode(errors="replace")
        wall = time.perf_counter() - t0
        report = Path(tmp) / "out" / "identification.json"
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
