"""Identification over two CPU devices holds no cross-device collective.

XLA:CPU runs an all-reduce between the devices of one process as a rendezvous of their
threads. A 1-minute log's identification with two devices stopped using CPU and never returned
on a loaded machine, 3 runs of 3 (issue 13), with the main thread waiting inside JAX: those
rendezvous are the suspect (not reproduced here). The segments' rollouts are spread over the
devices and their results gathered onto the first (identify.jacobian), so no compiled program
of an identification should need one; this test compiles every stage of a short identification
on two devices and reads XLA's optimised programs for any collective.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

from data import read_log

ROOT = Path(__file__).resolve().parents[1]
COLLECTIVE = re.compile(r"\b(all-reduce|all-gather|reduce-scatter|collective-permute|all-to-all)\(")


def _cut(src: Path, dst: Path, rows: int) -> str:
    """The log's comment lines, header and first ``rows`` rows."""
    lines = src.read_text().splitlines(keepends=True)
    head = next(i for i, line in enumerate(lines) if not line.startswith("#")) + 1
    dst.write_text("".join(lines[: head + rows]))
    read_log(str(dst))  # still a valid log
    return str(dst)


def test_no_compiled_program_of_an_identification_on_two_devices_holds_a_collective(tmp_path):
    logs = [
        _cut(ROOT / "data/logs/step_up_large.csv", tmp_path / "step.csv", 350),
        _cut(ROOT / "data/logs/prbs_open_loop.csv", tmp_path / "prbs.csv", 350),
    ]
    dump = tmp_path / "xla"
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAX_NUM_CPU_DEVICES")}
    env.update(JAX_PLATFORMS="cpu", JAX_NUM_CPU_DEVICES="2", XLA_FLAGS=f"--xla_dump_to={dump}")
    cmd = [sys.executable, "-m", "pneuleg.cli", "identify", *logs, "--starts", "2"]
    cmd += ["--search-iters", "2", "--iters", "3", "--quiet", "--cache-dir", ""]
    cmd += ["--out", str(tmp_path / "out")]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT, timeout=900)
    assert proc.returncode in (0, 3), proc.stderr  # 3: a fit cut short may be refused
    assert (tmp_path / "out" / "identification.json").exists()  # every stage ran
    programs = {p.name: p.read_text() for p in sorted(dump.glob("*after_optimizations.txt"))}
    assert len(programs) > 20, "XLA wrote no programs: the dump flag was not honoured"
    sharded = [name for name, text in programs.items() if "sharding={devices=[2" in text]
    assert sharded, "no program ran over both devices: the test would not see a collective"
    found = [name for name, text in programs.items() if COLLECTIVE.search(text)]
    assert not found, f"cross-device collectives in {found}"
