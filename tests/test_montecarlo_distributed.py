"""`pneuleg montecarlo --processes 2`: two local CPU processes under jax.distributed (gloo
collectives), each with one device, give the one-process study sample for sample.

Bit for bit where each device runs the same lanes: the one process here has two CPU devices,
as the console script gives it on this 2-core machine. A batch laid out otherwise (one device
running all four lanes of a chunk) agrees to about 1e-13 relative: XLA:CPU compiles a batch of
another width to other vector code."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pneuleg.cli import main

ROOT = Path(__file__).resolve().parents[1]
STUDY = ["--samples", "10", "--spread", "0.2", "--seed", "3", "--chunk", "4"]
STUDY += ["--t-final", "0.2", "--n-sub", "1", "--worst", "1", "--quiet"]
# What may differ between the two runs: where and how fast they ran.
LAYOUT = {"devices", "n_devices", "n_processes", "wall_s_including_compile"}


def _run(out: Path, *extra: str, devices: int) -> None:
    env = dict(os.environ, JAX_PLATFORMS="cpu", JAX_NUM_CPU_DEVICES=str(devices))
    proc = subprocess.run(
        [sys.executable, "-m", "pneuleg.cli", "montecarlo", *STUDY, *extra, "--out", str(out)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=400,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]


def _samples(out: Path) -> np.ndarray:
    return np.loadtxt(out / "samples.csv", delimiter=",", skiprows=1)


def test_two_processes_equal_one_process(tmp_path, capsys):
    one, two = tmp_path / "one", tmp_path / "two"
    _run(one, devices=2)
    _run(two, "--processes", "2", devices=1)
    a = json.loads((one / "montecarlo.json").read_text())
    b = json.loads((two / "montecarlo.json").read_text())
    assert b["n_processes"] == 2 and b["n_devices"] == 2 and a["n_processes"] == 1
    assert {k: v for k, v in a.items() if k not in LAYOUT} == {
        k: v for k, v in b.items() if k not in LAYOUT
    }
    # every sample's values and summaries, to the last bit (samples.csv writes repr(float))
    assert (one / "samples.csv").read_text() == (two / "samples.csv").read_text()
    assert sorted(os.listdir(two)) == sorted(os.listdir(one))  # no worker or chunk leftovers

    # one device running whole chunks (the in-process default of the tests): the same study
    single = tmp_path / "single"
    assert main(["montecarlo", *STUDY, "--out", str(single)]) == 0
    capsys.readouterr()
    np.testing.assert_allclose(_samples(single), _samples(two), rtol=1e-11, atol=1e-14)


@pytest.mark.parametrize(
    ("argv", "match"),
    [
        (["--processes", "0"], "--processes 0: must be >= 1"),
        (["--coordinator", "localhost:1234"], "go together"),
        (
            ["--coordinator", "h:1", "--num-processes", "2", "--process-id", "2"],
            "--process-id 2: must be in 0..1",
        ),
        (["--coordinator", "nohost", "--num-processes", "2", "--process-id", "0"], "HOST:PORT"),
    ],
)
def test_bad_process_options_are_refused(argv, match, tmp_path, capsys):
    out = tmp_path / "mc"
    assert main(["montecarlo", *STUDY, *argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert match in err and len(err.strip().splitlines()) == 1
    assert not out.exists()
